//! `gnms paper NAME --out DIR`: the paper's experiments (Sec. IV), each writing SVG figures, the data
//! behind them and `DIR/summary.json`, and printing a table.

use std::path::PathBuf;

use clap::{Args, ValueEnum};
use gnms::paper::{self, fig2, fig4, fig5, fig6};
use gnms::solver::{Scheme, Sensitivity, Variant};

use super::CliResult;

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Experiment {
    /// The 1-D system of Sec. IV-A (Fig. 2).
    Fig2,
    /// HyQ trot optimisation with the whole family (Fig. 4).
    Fig4,
    /// Local contraction rates on a trot tracking problem, four algorithms (Fig. 5).
    Fig5,
    /// Contraction rate vs the number of shooting intervals M (Fig. 6).
    Fig6,
    /// HyQ trotting under NMPC in closed loop (Fig. 7).
    Fig7,
    /// Every experiment, each into its own subdirectory of --out.
    All,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum SensitivityArg {
    Exact,
    EulerApprox,
    /// A = (I - dt A_c)^-1, B = A dt B_c: one Jacobian per stage (fig7's default).
    BackwardEulerApprox,
}

impl SensitivityArg {
    fn sensitivity(self) -> Sensitivity {
        match self {
            SensitivityArg::Exact => Sensitivity::Exact,
            SensitivityArg::EulerApprox => Sensitivity::ForwardEulerApprox,
            SensitivityArg::BackwardEulerApprox => Sensitivity::BackwardEulerApprox,
        }
    }
}

/// The scheme of each sub-step.
#[derive(Clone, Copy, ValueEnum)]
pub enum SchemeArg {
    Rk4,
    Euler,
    /// Linearly implicit Euler, x + h (I - h A_c)^-1 f: stable for the stiff contact dampers, one
    /// step per stage keeps the trot (with backward-Euler sensitivities, which it then yields).
    ImplicitEuler,
}

impl SchemeArg {
    fn scheme(self) -> Scheme {
        match self {
            SchemeArg::Rk4 => Scheme::Rk4,
            SchemeArg::Euler => Scheme::Euler,
            SchemeArg::ImplicitEuler => Scheme::LinearImplicitEuler,
        }
    }
}

/// Run an experiment of the paper.
#[derive(Args)]
pub struct PaperArgs {
    pub experiment: Experiment,
    /// Output directory (created).
    #[arg(long, value_name = "DIR", default_value = "paper-out")]
    pub out: PathBuf,
    /// Shorter horizons and fewer samples: every experiment in a few minutes on 2 cores.
    #[arg(long)]
    pub quick: bool,
    /// fig4 (and fig7): horizon in seconds (fig4 default 2.5, --quick 0.85: one swing of each pair).
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// fig4: comma-separated algorithms (default: ilqr, gnms, ilqr-gnms:25/50/100, ss, gnms:50).
    #[arg(long, value_name = "LIST")]
    pub algorithm: Option<String>,
    /// RK4 sub-steps per control interval (default: fig4/5/6 two per 1 ms, fig7 its own).
    #[arg(long, value_name = "K")]
    pub substeps: Option<usize>,
    /// Sensitivities of the discrete dynamics (default: fig4 exact, fig7 its own).
    #[arg(long, value_enum)]
    pub sensitivity: Option<SensitivityArg>,
    /// fig7: the scheme of the controller model's sub-steps (default: fig7 its own).
    #[arg(long, value_enum)]
    pub scheme: Option<SchemeArg>,
    /// fig4: the merit line search instead of full Gauss-Newton steps (the lifted methods stall with
    /// it on the trot, see the README).
    #[arg(long)]
    pub line_search: bool,
    #[arg(long, value_name = "K", default_value_t = 100)]
    pub max_iterations: usize,
    /// fig7: fraction of the Gauss-Newton step per NMPC iteration (1: the paper's full step).
    #[arg(long, default_value_t = 1.0)]
    pub step: f64,
    /// fig7: hold the stand (balance) instead of trotting, same weights.
    #[arg(long)]
    pub stand: bool,
    /// fig7: the trot's time-varying joint references with the fig4 weights instead of tracking the
    /// optimised trot (with full steps the multiple-shooting variants diverge on it, see the README).
    #[arg(long)]
    pub joint_reference: bool,
    /// fig7: model mismatch, the plant's trunk mass and inertia times F (the controller keeps the
    /// nominal model).
    #[arg(long, value_name = "F", default_value_t = 1.0)]
    pub trunk_mass_scale: f64,
    /// Solver threads (fig4) or sample threads (fig5/fig6).
    #[arg(long, value_name = "T", default_value_t = 2)]
    pub threads: usize,
    /// fig5/fig6: perturbed samples (default 1000 as in the paper, --quick 4).
    #[arg(long, value_name = "S")]
    pub samples: Option<usize>,
    /// fig5/fig6: seed of the perturbations.
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub seed: u64,
    /// fig5/fig6: length of the tracking window in 1 ms stages (default 200, --quick 100).
    #[arg(long, value_name = "N")]
    pub stages: Option<usize>,
    /// fig5/fig6: duration of the trot optimised first and then tracked (default 2.5 s, --quick 0.7 s).
    #[arg(long, value_name = "S")]
    pub trot_duration: Option<f64>,
}

pub fn run(args: PaperArgs) -> CliResult {
    let out = args.out.clone();
    match args.experiment {
        Experiment::Fig2 => run_fig2(out),
        Experiment::Fig4 => run_fig4(&args, out),
        Experiment::Fig5 => run_tracking(&args, Some(out), None),
        Experiment::Fig6 => run_tracking(&args, None, Some(out)),
        Experiment::Fig7 => run_fig7(&args, out),
        Experiment::All => {
            run_fig2(out.join("fig2"))?;
            run_fig4(&args, out.join("fig4"))?;
            run_tracking(&args, Some(out.join("fig5")), Some(out.join("fig6")))?;
            run_fig7(&args, out.join("fig7"))
        }
    }
}

fn run_fig2(out: PathBuf) -> CliResult {
    let s = fig2::run(&out)?;
    fig2::print_table(&mut std::io::stdout(), &s)?;
    println!("wrote {}", out.display());
    Ok(())
}

/// Fig. 5 and/or Fig. 6 on one optimised trot.
fn run_tracking(
    args: &PaperArgs,
    fig5_out: Option<PathBuf>,
    fig6_out: Option<PathBuf>,
) -> CliResult {
    let (robot, model) = paper::hyq()?;
    let mut opts = fig5::TrackingOptions::paper(PathBuf::new());
    opts.trot.duration = args
        .trot_duration
        .unwrap_or(if args.quick { 0.7 } else { 2.5 });
    opts.trot.substeps = args.substeps.unwrap_or(opts.trot.substeps);
    opts.samples = args.samples.unwrap_or(if args.quick { 4 } else { 1000 });
    opts.stages = args.stages.unwrap_or(if args.quick { 100 } else { 200 });
    opts.seed = args.seed;
    opts.threads = args.threads;
    let reference = fig5::optimise_trot(&robot, model, opts.trot)?;
    println!(
        "tracked trot: {} s, cost {:.6e} ({:?})",
        opts.trot.duration, reference.trot_cost, reference.trot_status
    );
    if let Some(out) = fig5_out {
        opts.out = out;
        let s = fig5::run(&robot, model, &opts, Some(&reference))?;
        fig5::print_table(&mut std::io::stdout(), &s)?;
        println!("wrote {}", opts.out.display());
    }
    if let Some(out) = fig6_out {
        opts.out = out;
        let s = fig6::run(&robot, model, &opts, Some(&reference))?;
        fig6::print_table(&mut std::io::stdout(), &s)?;
        println!("wrote {}", opts.out.display());
    }
    Ok(())
}

fn run_fig4(args: &PaperArgs, out: PathBuf) -> CliResult {
    let mut opts = fig4::Fig4Options::paper(out);
    opts.trot.duration = args.duration.unwrap_or(if args.quick { 0.85 } else { 2.5 });
    opts.trot.substeps = args.substeps.unwrap_or(opts.trot.substeps);
    opts.trot.sensitivity = args
        .sensitivity
        .map_or(Sensitivity::Exact, SensitivityArg::sensitivity);
    opts.full_step = !args.line_search;
    opts.max_iterations = args.max_iterations;
    opts.threads = args.threads;
    if let Some(list) = &args.algorithm {
        opts.algorithms = list
            .split(',')
            .map(|s| s.parse::<Variant>())
            .collect::<Result<_, _>>()?;
    }
    let (robot, model) = paper::hyq()?;
    let (summary, _) = fig4::run(&robot, model, &opts)?;
    fig4::print_table(&mut std::io::stdout(), &summary)?;
    println!("wrote {}", opts.out.display());
    Ok(())
}

/// fig7: --duration is the simulated time (default 18 s, --quick 2 s), --algorithm the list,
/// --threads the controller's threads, --sensitivity the controller's sensitivities, --stand a
/// balance task instead of the trot, --trunk-mass-scale a plant heavier or lighter than the model.
fn run_fig7(args: &PaperArgs, out: PathBuf) -> CliResult {
    let defaults = paper::fig7::Fig7Config::default();
    let mut config = paper::fig7::Fig7Config {
        duration: args.duration.unwrap_or(if args.quick { 2.0 } else { 18.0 }),
        threads: args.threads,
        task: if args.stand {
            paper::fig7::Fig7Task::Stand
        } else if args.joint_reference {
            paper::fig7::Fig7Task::JointReference
        } else {
            paper::fig7::Fig7Task::Tracking
        },
        step: args.step,
        mass_scale: args.trunk_mass_scale,
        substeps: args.substeps.unwrap_or(defaults.substeps),
        scheme: args.scheme.map_or(defaults.scheme, SchemeArg::scheme),
        sensitivity: args
            .sensitivity
            .map_or(defaults.sensitivity, SensitivityArg::sensitivity),
        ..defaults
    };
    if let Some(list) = &args.algorithm {
        config.algorithms = list
            .split(',')
            .map(|s| s.parse::<Variant>())
            .collect::<Result<_, _>>()?;
    }
    paper::fig7::run(&config, &out)?;
    println!("wrote {}", out.display());
    Ok(())
}
