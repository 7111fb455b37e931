//! Fig. 5 (and the machinery of Fig. 6): local contraction rates on a trot tracking problem (Sec. IV-C).
//!
//! The tracking problem: a window of [`TrackingOptions::stages`] stages of the optimised trot (dt of
//! the trot, starting at the first swing, [`trot::STAND_TIME`]), cost
//! L_n = dt/2 (|x - x*_n|²_Q + |u - u*_n|²_R) with the trot's running weights and
//! Φ = 1/2 |x - x*_N|²_{Q dt·10}, so the optimised trot itself is its exact, dynamically consistent
//! solution. Every algorithm starts from that solution (with the stand's joint PD law as the
//! guess's feedback) and a perturbed initial state, and iterates with full Gauss-Newton steps and zero
//! tolerances to round-off; U* is the run's own last iterate, the distance
//! e_k = |U^k - U*|_2 / |U^0 - U*|_2, and the rate of eq. (16) the geometric mean of the last three
//! ratios e_{k+1}/e_k above 1e-9 e_1 (`SolveResult::contraction_rate_to`).
//!
//! Perturbation model (the paper sampled hardware logs we do not have): independent Gaussians on the
//! initial state, σ = [`SIGMA_ORIENT`] rad on the trunk orientation, [`SIGMA_POS`] m on its position,
//! [`SIGMA_JOINT`] rad on the joints, [`SIGMA_BASE_VEL`] rad/s and m/s on the trunk velocities and
//! [`SIGMA_JOINT_VEL`] rad/s on the joint velocities; sample i uses the stream `Normal::new(seed, i)`.

use std::io::Write;
use std::path::PathBuf;

use gnms_solver::{
    ContinuousModel, InitialGuess, LineSearch, Problem, QuadraticTrackingCost, Sensitivity,
    Settings, SolveResult, Solver, Status, Variant,
};
use nalgebra::{SMatrix, SVector};
use rayon::prelude::*;
use serde::Serialize;

use super::common::{plot_panels, progress, write_file, write_json, Line, Normal, Panel};
use super::common::{PaperError, PaperResult};
use super::trot::{self, Trot, TrotConfig, TrotProblem, NU, NX, OMEGA, Q, QD};
use gnms_codegen::rbd::Robot;

pub const SIGMA_ORIENT: f64 = 0.02;
pub const SIGMA_POS: f64 = 0.01;
pub const SIGMA_JOINT: f64 = 0.03;
pub const SIGMA_BASE_VEL: f64 = 0.05;
pub const SIGMA_JOINT_VEL: f64 = 0.2;

/// Iterations of every perturbed run (zero tolerances; the run is cut at round-off by the stopping
/// test with [`J_REL_ROUNDOFF`]).
pub const MAX_ITERATIONS: usize = 40;
/// Relative cost change treated as round-off.
pub const J_REL_ROUNDOFF: f64 = 1e-15;
/// The iteration of the paper's "after 4 iterations" comparison.
pub const EARLY_ITERATION: usize = 4;

/// The algorithms of Fig. 5.
pub const ALGORITHMS: [&str; 4] = ["ilqr", "gnms", "gnms:50", "ilqr-gnms:50"];

/// Options shared by Fig. 5 and Fig. 6.
#[derive(Debug, Clone)]
pub struct TrackingOptions {
    /// The trot that is optimised first and then tracked.
    pub trot: TrotConfig,
    /// Length of the tracking window in stages.
    pub stages: usize,
    pub samples: usize,
    pub seed: u64,
    /// Threads over samples.
    pub threads: usize,
    pub out: PathBuf,
}

impl TrackingOptions {
    /// The default: the paper's trot (2.5 s, 1 ms), a 0.2 s window (N = 200), 1000 samples.
    pub fn paper(out: PathBuf) -> Self {
        Self {
            trot: TrotConfig::default(),
            stages: 200,
            samples: 1000,
            seed: 1,
            threads: 2,
            out,
        }
    }
}

/// The optimised trot: the tracked solution.
pub struct Reference {
    pub x: Vec<SVector<f64, NX>>,
    pub u: Vec<SVector<f64, NU>>,
    pub trot_cost: f64,
    pub trot_status: Status,
}

/// Optimises the trot (iLQR with the merit line search, the run that converges in Fig. 4) to tight
/// tolerances.
pub fn optimise_trot<M: ContinuousModel<NX, NU> + Clone>(
    robot: &Robot,
    model: M,
    trot_cfg: TrotConfig,
) -> PaperResult<Reference> {
    let t: Trot<M> = trot::trot(robot, model, trot_cfg)?;
    let settings = Settings {
        variant: Variant::ilqr(),
        max_iterations: 100,
        j_rel_min: 1e-10,
        d_max: 1e-9,
        threads: 2,
        ..Settings::default()
    };
    let r = Solver::new(t.problem, settings)?.solve(&t.guess)?;
    Ok(Reference {
        trot_cost: r.last().cost,
        trot_status: r.status,
        x: r.x,
        u: r.u,
    })
}

/// The tracking problem around `reference` over `stages` stages from the first swing, with the given
/// sensitivities, and its unperturbed guess.
pub fn tracking_problem<M: ContinuousModel<NX, NU> + Clone>(
    model: M,
    reference: &Reference,
    trot_cfg: TrotConfig,
    stages: usize,
    sensitivity: Sensitivity,
) -> PaperResult<(TrotProblem<M>, InitialGuess<NX, NU>)> {
    let start = (trot::STAND_TIME / trot_cfg.dt).round() as usize;
    if start + stages > reference.u.len() {
        return Err(PaperError::Option {
            name: "tracking stages",
            value: stages.to_string(),
            why: "the window must fit in the optimised trot (lengthen the trot or shorten the window)",
        });
    }
    let dt = trot_cfg.dt;
    let mut qd = SVector::<f64, NX>::zeros();
    for i in 0..3 {
        qd[i] = trot::W_ORIENT;
    }
    qd[3] = trot::W_POS_XY;
    qd[4] = trot::W_POS_XY;
    qd[5] = trot::W_POS_Z;
    for i in 0..12 {
        qd[Q + i] = trot::W_JOINT;
        qd[QD + i] = trot::W_JOINT_VEL;
    }
    for i in OMEGA..QD {
        qd[i] = trot::W_BASE_VEL;
    }
    let q = SMatrix::<f64, NX, NX>::from_diagonal(&(qd * dt));
    let r = SMatrix::<f64, NU, NU>::identity() * (trot::W_TORQUE * dt);
    let x_ref = reference.x[start..=start + stages].to_vec();
    let u_ref = reference.u[start..start + stages].to_vec();
    let cost = QuadraticTrackingCost::new(
        x_ref.clone(),
        u_ref.clone(),
        vec![q; stages],
        vec![r; stages],
        q * 10.0,
    )?;
    let cfg = TrotConfig {
        sensitivity,
        ..trot_cfg
    };
    let dynamics = gnms_solver::Integrated::new(
        model,
        gnms_solver::IntegratorSettings {
            scheme: gnms_solver::Scheme::Rk4,
            substeps: cfg.substeps,
            dt: cfg.dt,
            sensitivity,
        },
    )
    .map_err(|e| PaperError::Trot(e.into()))?;
    let guess = InitialGuess {
        x: x_ref.clone(),
        u: u_ref,
        // The PD law of the stand as the first rollout's feedback: the Riccati gains of the trot solve
        // are too stiff for RK4 at 1 ms once the state is off the trajectory (measured: NaN).
        feedback: Some(vec![trot::pd_gain(); stages]),
    };
    Ok((
        Problem {
            dynamics,
            cost,
            x0: x_ref[0],
            stages,
        },
        guess,
    ))
}

/// The perturbation of sample `index`.
pub fn perturbation(seed: u64, index: u64) -> SVector<f64, NX> {
    let mut g = Normal::new(seed, index);
    let mut d = SVector::<f64, NX>::zeros();
    for i in 0..NX {
        let sigma = match i {
            0..=2 => SIGMA_ORIENT,
            3..=5 => SIGMA_POS,
            6..=17 => SIGMA_JOINT,
            18..=23 => SIGMA_BASE_VEL,
            _ => SIGMA_JOINT_VEL,
        };
        d[i] = sigma * g.sample();
    }
    d
}

/// One perturbed run's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct RunOutcome {
    /// e_k for k = 0, 1, ... (normalised to e_0 = 1).
    pub distances: Vec<f64>,
    /// None when unstable (diverged, or not at round-off after [`MAX_ITERATIONS`]).
    pub rate: Option<f64>,
}

/// Runs `variant` on `problem` from `guess` and measures the distances to its own limit.
pub fn perturbed_run<M: ContinuousModel<NX, NU>>(
    problem: &TrotProblem<M>,
    guess: &InitialGuess<NX, NU>,
    variant: Variant,
) -> PaperResult<RunOutcome>
where
    M: Clone,
{
    let settings = Settings {
        variant,
        max_iterations: MAX_ITERATIONS,
        j_rel_min: J_REL_ROUNDOFF,
        d_max: 1e-10,
        line_search: LineSearch::FullStep,
        threads: 1,
        store_iterates: true,
        ..Settings::default()
    };
    let r: SolveResult<NX, NU> = Solver::new(problem.clone(), settings)?.solve(guess)?;
    let dist = |u: &[SVector<f64, NU>]| -> f64 {
        u.iter()
            .zip(&r.u)
            .map(|(a, b)| (a - b).norm_squared())
            .sum::<f64>()
            .sqrt()
    };
    let e: Vec<f64> = r.iterates.iter().map(|it| dist(&it.u)).collect();
    let e0 = e.first().copied().unwrap_or(0.0);
    let distances: Vec<f64> = if e0 > 0.0 {
        e.iter().map(|v| v / e0).collect()
    } else {
        e
    };
    let first = r.iterations.get(1).map_or(0.0, |i| i.du_norm);
    let settled = r.last().du_norm <= 1e-8 * first.max(f64::MIN_POSITIVE);
    let stable = !matches!(r.status, Status::Diverged { .. }) && (r.converged() || settled);
    let rate = if stable {
        r.contraction_rate_to(&r.u)
    } else {
        None
    };
    Ok(RunOutcome { distances, rate })
}

/// Mean and standard deviation.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Stat {
    pub mean: f64,
    pub std: f64,
}

pub fn stat(v: &[f64]) -> Option<Stat> {
    if v.is_empty() {
        return None;
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    Some(Stat {
        mean,
        std: var.sqrt(),
    })
}

/// Per-algorithm statistics over samples.
#[derive(Debug, Clone, Serialize)]
pub struct AlgorithmStats {
    /// Rate over the stable samples (None if fewer than half are stable).
    pub rate: Option<Stat>,
    /// e_4 over the stable samples.
    pub after_4: Option<Stat>,
    pub unstable_samples: usize,
    /// Mean and std of e_k per iteration over the stable samples.
    pub distance: Vec<Stat>,
}

/// Runs every variant on every sample (samples in parallel) and collects the statistics.
pub fn sample_rates<M: ContinuousModel<NX, NU> + Clone + Send>(
    problem: &TrotProblem<M>,
    guess: &InitialGuess<NX, NU>,
    variants: &[Variant],
    opts: &TrackingOptions,
    what: &str,
) -> PaperResult<Vec<AlgorithmStats>> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(opts.threads.max(1))
        .stack_size(32 << 20)
        .build()
        .map_err(|e| PaperError::Option {
            name: "threads",
            value: e.to_string(),
            why: "cannot build the thread pool",
        })?;
    let bar = progress(opts.samples as u64, what);
    let outcomes: Vec<PaperResult<Vec<RunOutcome>>> = pool.install(|| {
        (0..opts.samples)
            .into_par_iter()
            .map(|i| {
                let mut p = problem.clone();
                p.x0 += perturbation(opts.seed, i as u64);
                let out = variants
                    .iter()
                    .map(|&v| perturbed_run(&p, guess, v))
                    .collect::<PaperResult<Vec<_>>>();
                bar.inc(1);
                out
            })
            .collect()
    });
    bar.finish_and_clear();
    let outcomes = outcomes.into_iter().collect::<PaperResult<Vec<_>>>()?;
    Ok((0..variants.len())
        .map(|a| {
            let runs: Vec<&RunOutcome> = outcomes.iter().map(|o| &o[a]).collect();
            let stable: Vec<&RunOutcome> =
                runs.iter().copied().filter(|r| r.rate.is_some()).collect();
            let unstable = runs.len() - stable.len();
            let rates: Vec<f64> = stable.iter().filter_map(|r| r.rate).collect();
            let early: Vec<f64> = stable
                .iter()
                .filter_map(|r| r.distances.get(EARLY_ITERATION).copied())
                .collect();
            let kmax = stable.iter().map(|r| r.distances.len()).max().unwrap_or(0);
            let distance = (0..kmax)
                .filter_map(|k| {
                    let v: Vec<f64> = stable
                        .iter()
                        .filter_map(|r| r.distances.get(k).copied())
                        .collect();
                    stat(&v)
                })
                .collect();
            let enough = 2 * stable.len() >= runs.len().max(1);
            AlgorithmStats {
                rate: if enough { stat(&rates) } else { None },
                after_4: if enough { stat(&early) } else { None },
                unstable_samples: unstable,
                distance,
            }
        })
        .collect())
}

/// summary.json of Fig. 5: `rates` with exact sensitivities (the schema of the issue) and the same
/// for the toolbox's forward-Euler approximation, with the early distances.
#[derive(Debug, Clone, Serialize)]
pub struct Fig5Summary {
    pub experiment: &'static str,
    pub rates: std::collections::BTreeMap<String, Option<Stat>>,
    pub after_4_iterations: std::collections::BTreeMap<String, Option<Stat>>,
    pub euler_approx: SettingSummary,
    pub unstable_samples: std::collections::BTreeMap<String, usize>,
    pub samples: usize,
    pub seed: u64,
    pub stages: usize,
    pub dt: f64,
    pub trot_cost: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct SettingSummary {
    pub rates: std::collections::BTreeMap<String, Option<Stat>>,
    pub after_4_iterations: std::collections::BTreeMap<String, Option<Stat>>,
    pub unstable_samples: std::collections::BTreeMap<String, usize>,
}

fn setting_summary(names: &[String], stats: &[AlgorithmStats]) -> SettingSummary {
    SettingSummary {
        rates: names
            .iter()
            .cloned()
            .zip(stats.iter().map(|s| s.rate))
            .collect(),
        after_4_iterations: names
            .iter()
            .cloned()
            .zip(stats.iter().map(|s| s.after_4))
            .collect(),
        unstable_samples: names
            .iter()
            .cloned()
            .zip(stats.iter().map(|s| s.unstable_samples))
            .collect(),
    }
}

/// Fig. 5: optimises the trot, runs the four algorithms on `opts.samples` perturbations with both
/// sensitivity settings, writes `fig5.svg` (exact), `fig5_euler_approx.svg`, `fig5_distances.csv`,
/// `summary.json`.
pub fn run<M: ContinuousModel<NX, NU> + Clone + Send>(
    robot: &Robot,
    model: M,
    opts: &TrackingOptions,
    reference: Option<&Reference>,
) -> PaperResult<Fig5Summary> {
    let own;
    let reference = match reference {
        Some(r) => r,
        None => {
            own = optimise_trot(robot, model.clone(), opts.trot)?;
            &own
        }
    };
    let variants: Vec<Variant> = ALGORITHMS.iter().filter_map(|s| s.parse().ok()).collect();
    let names: Vec<String> = variants.iter().map(|v| v.to_string()).collect();
    let mut per_setting = Vec::new();
    let mut csv = String::from("sensitivity,algorithm,iteration,mean,std\n");
    for (sens, tag) in [
        (Sensitivity::Exact, "exact"),
        (Sensitivity::ForwardEulerApprox, "euler_approx"),
    ] {
        let (p, g) = tracking_problem(model.clone(), reference, opts.trot, opts.stages, sens)?;
        let stats = sample_rates(&p, &g, &variants, opts, &format!("fig5 {tag}"))?;
        for (n, s) in names.iter().zip(&stats) {
            for (k, d) in s.distance.iter().enumerate() {
                csv += &format!("{tag},{n},{k},{:e},{:e}\n", d.mean, d.std);
            }
        }
        let file = if tag == "exact" {
            "fig5.svg".to_string()
        } else {
            format!("fig5_{tag}.svg")
        };
        plot_distances(&opts.out.join(file), &names, &stats, tag)?;
        per_setting.push(stats);
    }
    write_file(&opts.out.join("fig5_distances.csv"), &csv)?;
    let exact = setting_summary(&names, &per_setting[0]);
    let summary = Fig5Summary {
        experiment: "fig5",
        rates: exact.rates,
        after_4_iterations: exact.after_4_iterations,
        unstable_samples: exact.unstable_samples,
        euler_approx: setting_summary(&names, &per_setting[1]),
        samples: opts.samples,
        seed: opts.seed,
        stages: opts.stages,
        dt: opts.trot.dt,
        trot_cost: reference.trot_cost,
    };
    write_json(&opts.out.join("summary.json"), &summary)?;
    Ok(summary)
}

fn plot_distances(
    path: &std::path::Path,
    names: &[String],
    stats: &[AlgorithmStats],
    tag: &str,
) -> PaperResult<()> {
    let lines = names
        .iter()
        .zip(stats)
        .map(|(n, s)| Line {
            label: match s.rate {
                Some(r) => format!("{n} (C = {:.3})", r.mean),
                None => format!("{n} (unstable)"),
            },
            points: s
                .distance
                .iter()
                .enumerate()
                .map(|(k, d)| (k as f64, d.mean))
                .collect(),
            bars: s
                .distance
                .iter()
                .enumerate()
                .map(|(k, d)| {
                    (
                        k as f64,
                        (d.mean - d.std).max(d.mean * 1e-3),
                        d.mean + d.std,
                    )
                })
                .collect(),
            dashed: false,
        })
        .collect();
    plot_panels(
        path,
        &[Panel {
            title: format!("|U[k] - U*| / |U[0] - U*|, mean +- std ({tag} sensitivities)"),
            x_label: "iteration k".into(),
            y_label: "normalised distance".into(),
            log_y: true,
            lines,
        }],
        (900, 600),
    )
}

fn fmt(s: &Option<Stat>) -> String {
    s.map_or("unstable".into(), |s| {
        format!("{:.4} +- {:.4}", s.mean, s.std)
    })
}

fn fmt_pct(s: &Option<Stat>) -> String {
    s.map_or("-".into(), |s| format!("{:.3}%", 100.0 * s.mean))
}

/// Prints the table of Fig. 5.
pub fn print_table(w: &mut dyn Write, s: &Fig5Summary) -> std::io::Result<()> {
    writeln!(
        w,
        "fig5: trot tracking, N = {}, dt = {} s, {} samples (seed {}); rate C of eq. (16), distance after {} iterations",
        s.stages, s.dt, s.samples, s.seed, EARLY_ITERATION
    )?;
    writeln!(
        w,
        "{:<14} {:>20} {:>10} {:>9} | {:>20} {:>10} {:>9}",
        "algorithm", "C exact", "e_4", "unstable", "C euler-approx", "e_4", "unstable"
    )?;
    for (name, rate) in &s.rates {
        writeln!(
            w,
            "{:<14} {:>20} {:>10} {:>9} | {:>20} {:>10} {:>9}",
            name,
            fmt(rate),
            fmt_pct(&s.after_4_iterations[name]),
            s.unstable_samples[name],
            fmt(&s.euler_approx.rates[name]),
            fmt_pct(&s.euler_approx.after_4_iterations[name]),
            s.euler_approx.unstable_samples[name],
        )?;
    }
    Ok(())
}
