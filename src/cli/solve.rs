//! `gnms solve`: run members of the Gauss-Newton shooting family on a model and report how they converge
//! (a table on the terminal, optionally JSON and an SVG plot in the style of the paper's Fig. 2).

use std::io::Write;
use std::path::PathBuf;

use clap::{Args, ValueEnum};
use gnms::handwritten::scalar;
use gnms::paper::fig2;
use gnms::solver::{
    IterationRecord, LineSearch, Sensitivity, Settings, SolveResult, Status, Variant,
};
use serde::Serialize;

use super::CliResult;

/// Solve an optimal control problem with one or several algorithms of the family.
///
/// With several algorithms the JSON's top level is the run of the first one (the schema of a single run)
/// and `runs` lists every run with the same schema.
#[derive(Args)]
pub struct SolveArgs {
    /// The problem: `scalar` is the 1-D system of the paper's Sec. IV-A.
    pub model: Model,
    /// Comma-separated algorithms: ss | ilqr | gnms | gnms:M | ilqr-gnms:M.
    #[arg(
        long,
        value_name = "LIST",
        default_value = "ilqr,gnms,gnms:5,ilqr-gnms:5"
    )]
    pub algorithm: String,
    #[arg(long, value_name = "K", default_value_t = 100)]
    pub max_iterations: usize,
    /// Take full Gauss-Newton steps instead of the merit line search.
    #[arg(long)]
    pub full_step: bool,
    /// Worker threads of the solver (results do not depend on it).
    #[arg(long, value_name = "T", default_value_t = 1)]
    pub threads: usize,
    /// Stopping test: relative cost change below this ...
    #[arg(long, default_value_t = 1e-12)]
    pub j_rel_min: f64,
    /// ... and sum of defect 1-norms below this.
    #[arg(long, default_value_t = 1e-10)]
    pub d_max: f64,
    /// Sensitivities of the discrete dynamics: exact (of the RK4 map) or the authors' toolbox default
    /// A = I + dt A_c, B = dt B_c.
    #[arg(long, value_enum, default_value_t = SensitivityArg::Exact)]
    pub sensitivity: SensitivityArg,
    /// Write the result as JSON to a file, or `-` for standard output (the table then goes to stderr).
    #[arg(long, value_name = "PATH|-")]
    pub json: Option<String>,
    /// Write an SVG plot of the first iteration, the initial guess and the solution.
    #[arg(long, value_name = "PATH.svg")]
    pub plot: Option<PathBuf>,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum Model {
    Scalar,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum SensitivityArg {
    Exact,
    EulerApprox,
}

#[derive(Serialize)]
struct AlgorithmJson {
    name: String,
    intervals: usize,
    closed_loop: bool,
}

#[derive(Serialize)]
struct IterationJson {
    iteration: usize,
    cost: f64,
    defect_sum: f64,
    du_norm: f64,
    step: f64,
    time_ms: f64,
    merit: f64,
    line_search_trials: usize,
    times: gnms::solver::PhaseTimes,
}

#[derive(Serialize)]
struct FinalJson {
    cost: f64,
    defect_sum: f64,
    /// |d_n|_2 for n = 0..N-1.
    defect_norms: Vec<f64>,
    x: Vec<Vec<f64>>,
    u: Vec<Vec<f64>>,
}

#[derive(Serialize)]
struct RunJson {
    model: &'static str,
    algorithm: AlgorithmJson,
    status: String,
    converged: bool,
    iterations: Vec<IterationJson>,
    #[serde(rename = "final")]
    final_: FinalJson,
    contraction_rate: Option<f64>,
    /// Eq. (16) against the same variant iterated to round-off (`SolveResult::contraction_rate_to`).
    contraction_rate_eq16: Option<f64>,
    sensitivity: &'static str,
    full_step: bool,
    threads: usize,
}

#[derive(Serialize)]
struct OutputJson<'a> {
    #[serde(flatten)]
    first: &'a RunJson,
    runs: &'a [RunJson],
}

fn status_name(s: &Status) -> String {
    match s {
        Status::Converged => "converged".into(),
        Status::MaxIterations => "max_iterations".into(),
        Status::Diverged { iteration, stage } => {
            format!("diverged (iteration {iteration}, stage {stage})")
        }
        Status::LineSearchFailed { iteration } => {
            format!("line_search_failed (iteration {iteration})")
        }
    }
}

fn to_rows<const R: usize>(v: &[nalgebra::SVector<f64, R>]) -> Vec<Vec<f64>> {
    v.iter().map(|x| x.iter().copied().collect()).collect()
}

fn run_json(
    args: &SolveArgs,
    variant: Variant,
    r: &SolveResult<1, 1>,
    eq16: Option<f64>,
) -> RunJson {
    let last = r.last();
    RunJson {
        model: "scalar",
        algorithm: AlgorithmJson {
            name: variant.to_string(),
            intervals: r.intervals,
            closed_loop: variant.closed_loop,
        },
        status: status_name(&r.status),
        converged: r.converged(),
        iterations: r
            .iterations
            .iter()
            .map(|i: &IterationRecord| IterationJson {
                iteration: i.iteration,
                cost: i.cost,
                defect_sum: i.defect_sum,
                du_norm: i.du_norm,
                step: i.step,
                time_ms: i.time_ms,
                merit: i.merit,
                line_search_trials: i.line_search_trials,
                times: i.times,
            })
            .collect(),
        final_: FinalJson {
            cost: last.cost,
            defect_sum: last.defect_sum,
            defect_norms: r.defects.iter().map(|d| d.norm()).collect(),
            x: to_rows(&r.x),
            u: to_rows(&r.u),
        },
        contraction_rate: r.contraction_rate(),
        contraction_rate_eq16: eq16,
        sensitivity: match args.sensitivity {
            SensitivityArg::Exact => "exact",
            SensitivityArg::EulerApprox => "euler_approx",
        },
        full_step: args.full_step,
        threads: args.threads,
    }
}

pub fn run(args: SolveArgs) -> CliResult {
    let variants = args
        .algorithm
        .split(',')
        .map(|s| s.parse::<Variant>())
        .collect::<Result<Vec<_>, _>>()?;
    if variants.is_empty() {
        return Err("no algorithm given".into());
    }
    let Model::Scalar = args.model;
    let sensitivity = match args.sensitivity {
        SensitivityArg::Exact => Sensitivity::Exact,
        SensitivityArg::EulerApprox => Sensitivity::ForwardEulerApprox,
    };
    let guess = scalar::initial_guess();
    let base = Settings {
        max_iterations: args.max_iterations,
        j_rel_min: args.j_rel_min,
        d_max: args.d_max,
        line_search: if args.full_step {
            LineSearch::FullStep
        } else {
            LineSearch::default()
        },
        threads: args.threads,
        ..Settings::default()
    };
    let fig2::ScalarRuns { results, eq16 } = fig2::solve_scalar(&variants, &base, sensitivity)?;

    // The table goes to stdout unless stdout carries the JSON.
    let json_to_stdout = args.json.as_deref() == Some("-");
    let mut table: Box<dyn Write> = if json_to_stdout {
        Box::new(std::io::stderr())
    } else {
        Box::new(std::io::stdout())
    };
    write_table(&mut table, &variants, &results, &eq16)?;

    if let Some(path) = &args.json {
        let runs: Vec<RunJson> = variants
            .iter()
            .zip(&results)
            .zip(&eq16)
            .map(|((&v, r), &c)| run_json(&args, v, r, c))
            .collect();
        let out = OutputJson {
            first: &runs[0],
            runs: &runs,
        };
        let text = serde_json::to_string_pretty(&out)?;
        if json_to_stdout {
            println!("{text}");
        } else {
            std::fs::write(path, text + "\n").map_err(|e| format!("cannot write {path}: {e}"))?;
        }
    }
    if let Some(path) = &args.plot {
        fig2::plot(path, &variants, &results, &guess)?;
    }
    Ok(())
}

fn write_table(
    w: &mut dyn Write,
    variants: &[Variant],
    results: &[SolveResult<1, 1>],
    eq16: &[Option<f64>],
) -> std::io::Result<()> {
    for (v, r) in variants.iter().zip(results) {
        writeln!(
            w,
            "{v} (M = {}, {} loop): {}",
            r.intervals,
            if v.closed_loop { "closed" } else { "open" },
            status_name(&r.status)
        )?;
        writeln!(
            w,
            "{:>5} {:>22} {:>11} {:>11} {:>8} {:>9}",
            "iter", "cost", "defect sum", "|du|", "step", "ms"
        )?;
        for i in &r.iterations {
            writeln!(
                w,
                "{:>5} {:>22.15e} {:>11.3e} {:>11.3e} {:>8.4} {:>9.3}",
                i.iteration, i.cost, i.defect_sum, i.du_norm, i.step, i.time_ms
            )?;
        }
        writeln!(w)?;
    }
    writeln!(
        w,
        "{:<14} {:>6} {:>22} {:>11} {:>12} {:>12} {:>10}",
        "algorithm", "iters", "final cost", "defect sum", "C (updates)", "C (eq. 16)", "total ms"
    )?;
    for (k, (v, r)) in variants.iter().zip(results).enumerate() {
        let total: f64 = r.iterations.iter().map(|i| i.time_ms).sum();
        let fmt = |c: Option<f64>| c.map_or("-".to_string(), |c| format!("{c:.4}"));
        let rate = fmt(r.contraction_rate());
        let rate_eq16 = fmt(eq16[k]);
        writeln!(
            w,
            "{:<14} {:>6} {:>22.15e} {:>11.3e} {:>12} {:>12} {:>10.3}",
            v.to_string(),
            r.iterations.len() - 1,
            r.last().cost,
            r.last().defect_sum,
            rate,
            rate_eq16,
            total
        )?;
    }
    Ok(())
}
