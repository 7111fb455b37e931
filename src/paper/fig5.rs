//! Fig. 5 (and the machinery of Fig. 6): local contraction rates on a trot tracking problem (Sec. IV-C).
//!
//! The tracking problem: a window of [`TrackingOptions::stages`] stages of the optimised trot (dt of
//! the trot, starting at the first swing, [`trot::STAND_TIME`]), cost
//! L_n = dt/2 (|x - x*_n|²_Q + |u - u*_n|²_R) with the trot's running weights and
//! Φ = 1/2 |x - x*_N|²_{Q dt·10}, so the optimised trot itself is its exact, dynamically consistent
//! solution. Every algorithm starts from that solution (with the stand's joint PD law as the
//! guess's feedback) and a perturbed initial state, and iterates with full Gauss-Newton steps until
//! its updates reach round-off ([`perturbed_run`]); U* is the run's own last iterate, the distance
//! e_k = |U^k - U*|_2 / |U^0 - U*|_2, and the rate of eq. (16) the geometric mean of the last three
//! ratios e_{k+1}/e_k above 1e-9 e_1 ([`contraction_rate`]). Every experiment runs with each
//! sensitivity setting of [`SETTINGS`].
//!
//! Perturbation model (the paper sampled hardware logs we do not have): independent Gaussians on the
//! initial state, σ = [`SIGMA_ORIENT`] rad on the trunk orientation, [`SIGMA_POS`] m on its position,
//! [`SIGMA_JOINT`] rad on the joints, [`SIGMA_BASE_VEL`] rad/s and m/s on the trunk velocities and
//! [`SIGMA_JOINT_VEL`] rad/s on the joint velocities; sample i uses the stream `Normal::new(seed, i)`.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use gnms_solver::{
    ContinuousModel, InitialGuess, IterationOutcome, LineSearch, Problem, QuadraticTrackingCost,
    Sensitivity, Settings, Solver, SolverError, Status, Variant,
};
use nalgebra::{SMatrix, SVector};
use plotters::prelude::*;
use rayon::prelude::*;
use serde::Serialize;

use super::common::{progress, write_file, write_json, Normal, COLORS};
use super::common::{PaperError, PaperResult};
use super::trot::{self, Trot, TrotConfig, TrotProblem, NU, NX, OMEGA, Q, QD};
use gnms_codegen::rbd::Robot;

pub const SIGMA_ORIENT: f64 = 0.02;
pub const SIGMA_POS: f64 = 0.01;
pub const SIGMA_JOINT: f64 = 0.03;
pub const SIGMA_BASE_VEL: f64 = 0.05;
pub const SIGMA_JOINT_VEL: f64 = 0.2;

/// Iteration limit of every perturbed run.
pub const MAX_ITERATIONS: usize = 40;
/// A run stops when its update norm falls below this fraction of its largest (round-off is at
/// 1e-16..1e-14 here): for C <= 0.5 the last iterate is then within 1e-13 |U^0 - U*| of the limit,
/// an error of a few 1e-3 or less on the distances that enter the rate (floor 1e-9 e_1,
/// e_1 >= 0.03 e_0 measured),
/// so the rates are those of runs continued to round-off.
pub const ROUNDOFF: f64 = 1e-13;
/// A run is stable when its last update is below this fraction of its largest (after stopping at
/// [`ROUNDOFF`], at a round-off plateau, or at [`MAX_ITERATIONS`]).
pub const SETTLED: f64 = 1e-8;
/// The iteration of the paper's "after 4 iterations" comparison.
pub const EARLY_ITERATION: usize = 4;

/// The algorithms of Fig. 5: iLQR, GNMS, GNMS(M) and iLQR-GNMS(M), M = [`TrackingOptions::intervals`]
/// (the paper's 50).
pub fn algorithms(m: usize) -> [Variant; 4] {
    [
        Variant::ilqr(),
        Variant::gnms(),
        Variant::gnms_m(m),
        Variant::ilqr_gnms(m),
    ]
}

/// Options shared by Fig. 5 and Fig. 6.
#[derive(Debug, Clone)]
pub struct TrackingOptions {
    /// The trot that is optimised first and then tracked.
    pub trot: TrotConfig,
    /// Length of the tracking window in stages.
    pub stages: usize,
    /// M of Fig. 5's GNMS(M) and iLQR-GNMS(M) (at most `stages`).
    pub intervals: usize,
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
            intervals: 50,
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

/// Iteration limit of [`optimise_trot`].
pub const TROT_ITERATIONS: usize = 100;

/// Optimises the trot (iLQR with the merit line search, the run that converges in Fig. 4) to tight
/// tolerances, at most [`TROT_ITERATIONS`] iterations.
pub fn optimise_trot<M: ContinuousModel<NX, NU> + Clone>(
    robot: &Robot,
    model: M,
    trot_cfg: TrotConfig,
) -> PaperResult<Reference> {
    optimise_trot_for(robot, model, trot_cfg, TROT_ITERATIONS)
}

/// [`optimise_trot`] with another iteration limit. Every iLQR iterate is a closed-loop rollout,
/// so the result is dynamically consistent and hence the exact solution of its tracking problem
/// however far the optimisation went; a few iterations give a cheap trot for tests.
pub fn optimise_trot_for<M: ContinuousModel<NX, NU> + Clone>(
    robot: &Robot,
    model: M,
    trot_cfg: TrotConfig,
    max_iterations: usize,
) -> PaperResult<Reference> {
    let t: Trot<M> = trot::trot(robot, model, trot_cfg)?;
    let settings = Settings {
        variant: Variant::ilqr(),
        max_iterations,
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
    /// e_k = |U^k - U*| / |U^0 - U*| for k = 0, 1, ..., K (so e_0 = 1 and e_K = 0, U* = U^K).
    pub distances: Vec<f64>,
    /// Full steps taken (K).
    pub iterations: usize,
    /// None when unstable (diverged, or updates not below [`SETTLED`] after [`MAX_ITERATIONS`]).
    pub rate: Option<f64>,
}

/// Solver errors that mean the iteration left the finite numbers (a divergence of this run, not a
/// fault of the experiment).
fn is_blow_up(e: &SolverError) -> bool {
    matches!(
        e,
        SolverError::NonFiniteRollout { .. }
            | SolverError::NonFiniteCost { .. }
            | SolverError::RNotPositiveDefinite { .. }
    )
}

/// Runs `variant` on `problem` from `guess` with full steps and measures the distances to its own
/// limit. The run stops when the last update is below [`ROUNDOFF`] times the largest (U^K is then
/// U* to far better than the distances used by the rate), when the updates have stopped shrinking
/// below [`SETTLED`] (round-off), or after [`MAX_ITERATIONS`].
pub fn perturbed_run<M: ContinuousModel<NX, NU> + Clone>(
    problem: &TrotProblem<M>,
    guess: &InitialGuess<NX, NU>,
    variant: Variant,
) -> PaperResult<RunOutcome> {
    // Zero tolerances: the solver's own stopping test never fires; the loop below decides.
    let settings = Settings {
        variant,
        max_iterations: MAX_ITERATIONS,
        j_rel_min: 0.0,
        d_max: 0.0,
        line_search: LineSearch::FullStep,
        threads: 1,
        store_iterates: false,
        ..Settings::default()
    };
    let unstable = |iterations| RunOutcome {
        distances: Vec::new(),
        iterations,
        rate: None,
    };
    let mut solver = Solver::new(problem.clone(), settings)?;
    match solver.initialize(guess) {
        Ok(_) => {}
        Err(e) if is_blow_up(&e) => return Ok(unstable(0)),
        Err(e) => return Err(e.into()),
    }
    let mut us: Vec<Vec<SVector<f64, NU>>> = vec![solver.u().to_vec()];
    let mut du: Vec<f64> = Vec::new();
    let mut largest = 0.0f64;
    while du.len() < MAX_ITERATIONS {
        let record = match solver.iterate() {
            Ok(IterationOutcome::Continue(r) | IterationOutcome::Converged(r)) => r,
            Ok(IterationOutcome::Stopped(_)) => return Ok(unstable(du.len())),
            Err(e) if is_blow_up(&e) => return Ok(unstable(du.len())),
            Err(e) => return Err(e.into()),
        };
        if !record.du_norm.is_finite() {
            return Ok(unstable(du.len()));
        }
        us.push(solver.u().to_vec());
        du.push(record.du_norm);
        largest = largest.max(record.du_norm);
        let last = record.du_norm;
        let k = du.len();
        let stalled = k >= 3 && last >= du[k - 2] && du[k - 2] >= du[k - 3];
        if last <= ROUNDOFF * largest || (last <= SETTLED * largest && stalled) {
            break;
        }
    }
    let iterations = du.len();
    let last = du.last().copied().unwrap_or(0.0);
    if last > SETTLED * largest {
        return Ok(unstable(iterations));
    }
    let u_star = &us[iterations];
    let dist = |u: &[SVector<f64, NU>]| -> f64 {
        u.iter()
            .zip(u_star)
            .map(|(a, b)| (a - b).norm_squared())
            .sum::<f64>()
            .sqrt()
    };
    let e: Vec<f64> = us.iter().map(|u| dist(u)).collect();
    let e0 = e[0];
    let distances: Vec<f64> = if e0 > 0.0 {
        e.iter().map(|v| v / e0).collect()
    } else {
        e.clone()
    };
    // U* is off the true limit by about the remaining updates, last * C / (1 - C) (<= 9 last for
    // C <= 0.9): distances below 100 times the last update are not trusted. This only bites for runs
    // stopped by the iteration limit; after a stop at ROUNDOFF the floor 1e-9 e_1 is the higher one.
    let rate = contraction_rate(&e, 1e2 * last);
    Ok(RunOutcome {
        distances,
        iterations,
        rate,
    })
}

/// Eq. (16) from the distances e_0, e_1, ... to the limit: the geometric mean of the last (up to)
/// three ratios e_{k+1}/e_k among the iterates k >= 1 whose distance is above 1e-9 e_1 and above
/// `floor` (the accuracy of U*); None without two such iterates. The same estimate as
/// `SolveResult::contraction_rate_to`, with the floor raised to what the limit is known to.
pub fn contraction_rate(e: &[f64], floor: f64) -> Option<f64> {
    let tail = e.get(1..)?;
    let floor = floor.max(1e-9 * tail.first().copied()?);
    let above: Vec<f64> = tail.iter().copied().take_while(|&v| v > floor).collect();
    if above.len() < 2 {
        return None;
    }
    let ratios: Vec<f64> = above.windows(2).map(|w| w[1] / w[0]).collect();
    let last3 = &ratios[ratios.len().saturating_sub(3)..];
    Some((last3.iter().map(|r| r.ln()).sum::<f64>() / last3.len() as f64).exp())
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

/// A first-order regression ln ē_k = intercept + slope k of the mean distance over the iterations
/// `from..=to`: the straight line of the paper's Fig. 5, whose factor per iteration exp(slope)
/// approximates the local contraction rate.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Regression {
    pub intercept: f64,
    pub slope: f64,
    pub from: usize,
    pub to: usize,
    /// exp(slope).
    pub rate: f64,
}

/// First iteration of the regression: e_1 still reflects the perturbation more than the local rate.
pub const REGRESSION_FROM: usize = 2;

/// Least squares on ln(mean e_k) for k from [`REGRESSION_FROM`] to the last iteration whose mean is
/// above 1e-9 of the mean e_1 (the floor of the rate estimate); None with fewer than two points.
pub fn regression(distance: &[Stat]) -> Option<Regression> {
    let floor = 1e-9 * distance.get(1)?.mean;
    let pts: Vec<(f64, f64)> = distance
        .iter()
        .enumerate()
        .skip(REGRESSION_FROM)
        .take_while(|(_, d)| d.mean > floor)
        .map(|(k, d)| (k as f64, d.mean.ln()))
        .collect();
    if pts.len() < 2 {
        return None;
    }
    let n = pts.len() as f64;
    let (mx, my) = pts
        .iter()
        .fold((0.0, 0.0), |(a, b), &(x, y)| (a + x / n, b + y / n));
    let sxy: f64 = pts.iter().map(|&(x, y)| (x - mx) * (y - my)).sum();
    let sxx: f64 = pts.iter().map(|&(x, _)| (x - mx).powi(2)).sum();
    let slope = sxy / sxx;
    Some(Regression {
        intercept: my - slope * mx,
        slope,
        from: REGRESSION_FROM,
        to: REGRESSION_FROM + pts.len() - 1,
        rate: slope.exp(),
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
    /// Mean and std of e_k over the stable samples, k = 0 up to the longest run; a run stopped
    /// before k counts with e_k = 0 (it is at its limit to round-off, [`ROUNDOFF`]).
    pub distance: Vec<Stat>,
    /// The regression line of `distance`.
    pub regression: Option<Regression>,
    /// Mean number of iterations over all samples.
    pub mean_iterations: f64,
}

impl AlgorithmStats {
    fn from_runs(runs: &[&RunOutcome]) -> Self {
        let stable: Vec<&RunOutcome> = runs.iter().copied().filter(|r| r.rate.is_some()).collect();
        let rates: Vec<f64> = stable.iter().filter_map(|r| r.rate).collect();
        let e = |r: &RunOutcome, k: usize| r.distances.get(k).copied().unwrap_or(0.0);
        let early: Vec<f64> = stable.iter().map(|r| e(r, EARLY_ITERATION)).collect();
        let kmax = stable.iter().map(|r| r.iterations).max().unwrap_or(0);
        let distance: Vec<Stat> = (0..=kmax)
            .filter_map(|k| stat(&stable.iter().map(|r| e(r, k)).collect::<Vec<_>>()))
            .collect();
        let enough = 2 * stable.len() >= runs.len().max(1);
        let iterations: Vec<f64> = runs.iter().map(|r| r.iterations as f64).collect();
        AlgorithmStats {
            rate: if enough { stat(&rates) } else { None },
            after_4: if enough { stat(&early) } else { None },
            unstable_samples: runs.len() - stable.len(),
            regression: if enough { regression(&distance) } else { None },
            distance,
            mean_iterations: stat(&iterations).map_or(0.0, |s| s.mean),
        }
    }
}

/// The sensitivity settings every tracking experiment runs, with their names in the JSON and tables:
/// exact (the default, `rates` of the schema), the toolbox's FORWARD_EULER and its default
/// BACKWARD_EULER approximation (ct-notes).
pub const SETTINGS: [(Sensitivity, &str); 3] = [
    (Sensitivity::Exact, "exact"),
    (Sensitivity::ForwardEulerApprox, "euler_approx"),
    (Sensitivity::BackwardEulerApprox, "backward_euler"),
];

/// The statistics of one sensitivity setting and the wall time they took.
pub struct SettingRun {
    pub stats: Vec<AlgorithmStats>,
    pub seconds: f64,
}

/// Runs every variant on every sample (samples in parallel, each thread keeping one perturbed copy
/// of the problem) and collects the statistics.
pub fn sample_rates<M: ContinuousModel<NX, NU> + Clone + Send>(
    problem: &TrotProblem<M>,
    guess: &InitialGuess<NX, NU>,
    variants: &[Variant],
    opts: &TrackingOptions,
    what: &str,
) -> PaperResult<SettingRun> {
    let start = Instant::now();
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
            .map_init(
                || problem.clone(),
                |p, i| {
                    p.x0 = problem.x0 + perturbation(opts.seed, i as u64);
                    let out = variants
                        .iter()
                        .map(|&v| perturbed_run(p, guess, v))
                        .collect::<PaperResult<Vec<_>>>();
                    bar.inc(1);
                    out
                },
            )
            .collect()
    });
    bar.finish_and_clear();
    let outcomes = outcomes.into_iter().collect::<PaperResult<Vec<_>>>()?;
    let stats = (0..variants.len())
        .map(|a| AlgorithmStats::from_runs(&outcomes.iter().map(|o| &o[a]).collect::<Vec<_>>()))
        .collect();
    Ok(SettingRun {
        stats,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// One sensitivity setting of summary.json, per algorithm.
#[derive(Debug, Clone, Serialize)]
pub struct SettingSummary {
    pub rates: BTreeMap<String, Option<Stat>>,
    pub after_4_iterations: BTreeMap<String, Option<Stat>>,
    pub unstable_samples: BTreeMap<String, usize>,
    /// The rate of the regression line of the mean distance (the slope lines of the plot).
    pub regression_rates: BTreeMap<String, Option<f64>>,
    pub mean_iterations: BTreeMap<String, f64>,
    /// Wall time of this setting's samples.
    pub seconds: f64,
}

impl SettingSummary {
    fn new(names: &[String], run: &SettingRun) -> Self {
        let by = |f: &dyn Fn(&AlgorithmStats) -> _| {
            names.iter().cloned().zip(run.stats.iter().map(f)).collect()
        };
        SettingSummary {
            rates: by(&|s| s.rate),
            after_4_iterations: by(&|s| s.after_4),
            unstable_samples: names
                .iter()
                .cloned()
                .zip(run.stats.iter().map(|s| s.unstable_samples))
                .collect(),
            regression_rates: names
                .iter()
                .cloned()
                .zip(run.stats.iter().map(|s| s.regression.map(|r| r.rate)))
                .collect(),
            mean_iterations: names
                .iter()
                .cloned()
                .zip(run.stats.iter().map(|s| s.mean_iterations))
                .collect(),
            seconds: run.seconds,
        }
    }
}

/// summary.json of Fig. 5: the exact setting at the top level (`rates` of the schema, and
/// the same fields as the other settings), then the forward- and backward-Euler settings.
#[derive(Debug, Clone, Serialize)]
pub struct Fig5Summary {
    pub experiment: &'static str,
    #[serde(flatten)]
    pub exact: SettingSummary,
    pub euler_approx: SettingSummary,
    pub backward_euler: SettingSummary,
    pub samples: usize,
    pub seed: u64,
    pub stages: usize,
    pub dt: f64,
    pub threads: usize,
    pub trot_cost: f64,
}

/// Fig. 5: optimises the trot (unless given), runs the four algorithms on `opts.samples`
/// perturbations with every setting of [`SETTINGS`], writes `fig5.svg` (exact), `fig5_{setting}.svg`
/// for the others, `fig5_distances.csv` and `summary.json`. Errors for a window shorter than
/// `opts.intervals`.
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
    let variants = algorithms(opts.intervals);
    let names: Vec<String> = variants.iter().map(|v| v.to_string()).collect();
    let mut summaries = Vec::new();
    let mut csv = String::from("sensitivity,algorithm,iteration,mean,std\n");
    for (sens, tag) in SETTINGS {
        let (p, g) = tracking_problem(model.clone(), reference, opts.trot, opts.stages, sens)?;
        let run = sample_rates(&p, &g, &variants, opts, &format!("fig5 {tag}"))?;
        for (n, s) in names.iter().zip(&run.stats) {
            for (k, d) in s.distance.iter().enumerate() {
                csv += &format!("{tag},{n},{k},{:e},{:e}\n", d.mean, d.std);
            }
        }
        let file = if tag == "exact" {
            "fig5.svg".to_string()
        } else {
            format!("fig5_{tag}.svg")
        };
        plot_distances(&opts.out.join(file), &names, &run.stats, tag)?;
        summaries.push(SettingSummary::new(&names, &run));
    }
    write_file(&opts.out.join("fig5_distances.csv"), &csv)?;
    let mut it = summaries.into_iter();
    let (Some(exact), Some(euler_approx), Some(backward_euler)) = (it.next(), it.next(), it.next())
    else {
        unreachable!("one summary per entry of SETTINGS")
    };
    let summary = Fig5Summary {
        experiment: "fig5",
        exact,
        euler_approx,
        backward_euler,
        samples: opts.samples,
        seed: opts.seed,
        stages: opts.stages,
        dt: opts.trot.dt,
        threads: opts.threads,
        trot_cost: reference.trot_cost,
    };
    write_json(&opts.out.join("summary.json"), &summary)?;
    Ok(summary)
}

/// The Fig. 5 plot: per algorithm the mean distance (markers) with a band of one standard deviation
/// (its lower edge clipped at a tenth of the mean on the log axis, where the std exceeds the mean),
/// and its regression line dashed in the same colour.
fn plot_distances(
    path: &std::path::Path,
    names: &[String],
    stats: &[AlgorithmStats],
    tag: &str,
) -> PaperResult<()> {
    let err = |e: &dyn std::fmt::Display| PaperError::Plot {
        path: path.display().to_string(),
        msg: e.to_string(),
    };
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| err(&e))?;
    }
    let lo = |d: &Stat| (d.mean - d.std).max(d.mean * 0.1);
    // Below 1e-12 the distances measure how well U* itself is converged, not the iteration.
    let shown = |s: &AlgorithmStats| -> Vec<(usize, Stat)> {
        s.distance
            .iter()
            .copied()
            .enumerate()
            .take_while(|(_, d)| d.mean > 1e-12)
            .collect()
    };
    let kmax = stats
        .iter()
        .map(|s| shown(s).len())
        .max()
        .unwrap_or(0)
        .max(2)
        - 1;
    let ymin = stats
        .iter()
        .flat_map(|s| shown(s).into_iter().map(|(_, d)| lo(&d)))
        .fold(1.0f64, f64::min);
    let draw = || -> Result<(), Box<dyn std::error::Error>> {
        let root = SVGBackend::new(path, (900, 600)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!("|U[k] - U*| / |U[0] - U*|: mean, +- std (low edge >= mean/10), regression ({tag})"),
                ("sans-serif", 18),
            )
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..kmax as f64, (ymin * 0.5..2.0).log_scale())?;
        chart
            .configure_mesh()
            .x_desc("iteration k")
            .y_desc("normalised distance")
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .draw()?;
        for (i, (n, s)) in names.iter().zip(stats).enumerate() {
            let color = COLORS[i % COLORS.len()];
            let pts = shown(s);
            let band: Vec<(f64, f64)> = pts
                .iter()
                .map(|&(k, d)| (k as f64, d.mean + d.std))
                .chain(pts.iter().rev().map(|&(k, d)| (k as f64, lo(&d))))
                .collect();
            chart.draw_series(std::iter::once(Polygon::new(
                band,
                color.mix(0.12).filled(),
            )))?;
            let mean: Vec<(f64, f64)> = pts.iter().map(|&(k, d)| (k as f64, d.mean)).collect();
            let label = match (s.rate, s.regression) {
                (Some(c), Some(r)) => format!("{n}: C = {:.3}, regression {:.3}", c.mean, r.rate),
                (Some(c), None) => format!("{n}: C = {:.3}", c.mean),
                _ => format!("{n}: unstable ({} samples)", s.unstable_samples),
            };
            let style = color.stroke_width(2);
            chart
                .draw_series(LineSeries::new(mean.clone(), style))?
                .label(label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
            chart.draw_series(mean.iter().map(|&q| Circle::new(q, 3, color.filled())))?;
            if let Some(r) = s.regression {
                let line = |k: f64| (k, (r.intercept + r.slope * k).exp());
                chart.draw_series(DashedLineSeries::new(
                    [line(r.from as f64 - 1.0), line(r.to as f64 + 1.0)],
                    8,
                    5,
                    color.stroke_width(1),
                ))?;
            }
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
        root.present()?;
        Ok(())
    };
    draw().map_err(|e| err(&e))
}

fn fmt(s: &Option<Stat>) -> String {
    s.map_or("unstable".into(), |s| {
        format!("{:.4} +- {:.4}", s.mean, s.std)
    })
}

fn fmt_pct(s: &Option<Stat>) -> String {
    s.map_or("-".into(), |s| format!("{:.3}%", 100.0 * s.mean))
}

/// Prints the table of Fig. 5: per setting, C (eq. 16) mean +- std over the stable samples, the
/// regression line's rate, e_4 and the unstable count.
pub fn print_table(w: &mut dyn Write, s: &Fig5Summary) -> std::io::Result<()> {
    writeln!(
        w,
        "fig5: trot tracking, N = {}, dt = {} s, {} samples (seed {}); rate C of eq. (16), distance after {} iterations",
        s.stages, s.dt, s.samples, s.seed, EARLY_ITERATION
    )?;
    for (tag, set) in [
        ("exact", &s.exact),
        ("euler_approx", &s.euler_approx),
        ("backward_euler", &s.backward_euler),
    ] {
        writeln!(
            w,
            "{tag} sensitivities ({:.1} s wall, {} threads)",
            set.seconds, s.threads
        )?;
        writeln!(
            w,
            "  {:<14} {:>20} {:>10} {:>10} {:>9} {:>7}",
            "algorithm", "C", "regression", "e_4", "unstable", "iters"
        )?;
        for (name, rate) in &set.rates {
            writeln!(
                w,
                "  {:<14} {:>20} {:>10} {:>10} {:>9} {:>7.1}",
                name,
                fmt(rate),
                set.regression_rates[name].map_or("-".into(), |r| format!("{r:.4}")),
                fmt_pct(&set.after_4_iterations[name]),
                set.unstable_samples[name],
                set.mean_iterations[name],
            )?;
        }
    }
    Ok(())
}
