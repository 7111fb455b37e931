//! `gnms bench [--quick] [--json PATH|-]`: the performance measurements of issue 6 in one process, on
//! the generated HyQ model and the trot problem of `gnms::paper::trot` (dt = 4 ms):
//!
//! - `iteration_ms`: one iteration of iLQR-GNMS(M) (M = [`INTERVALS`]) at N = 125 on 2 threads, with
//!   for each discretisation [`Mode`]: RK4 and explicit Euler with exact sensitivities, each with the
//!   fewest sub-steps (1, 2, 4, ...) for which the trot problem's PD-rollout guess stays finite, and
//!   backtracking line search; the NMPC experiment's controller model, backward-Euler
//!   sensitivities A = (I - dt A_c)^-1, B = A dt B_c (one Jacobian per stage) with 7 Euler sub-steps
//!   for the state, full steps (the cheapest setting that keeps the closed-loop trot up under all
//!   four algorithms); the same sensitivities with 4 Euler sub-steps, the cheapest with which
//!   iLQR-GNMS(25) alone keeps it up with explicit steps; and one linearly implicit Euler step per
//!   stage, which keeps it up under all four and yields those sensitivities with the step (the
//!   rollout does the linearisation's f_jac and elimination, the next iteration models the cost
//!   alone). Each sample
//!   re-initialises the solver from the guess and times the second iteration (median and 90th
//!   percentile); `phases_ms` splits the median sample into the solver's phases;
//! - `per_stage_us`: the cheapest mode's iteration time divided by N, for N from 100 to 10000
//!   (linearity), with the workspace's memory per stage;
//! - `rollout_speedup_2t`: time of the sensitivity and rollout phases on 1 thread over 2 threads,
//!   next to `parallel_ceiling_2t`, what 2 threads give on this machine for work that shares nothing;
//! - `riccati_gflops`: the backward sweep's rate, counting [`riccati_stage_flops`] per stage, against
//!   `matmul_gflops`, the rate of a plain `SMatrix` 36x36 product;
//! - `generated_f_us`, `generated_jac_us`: the emitted `f` and `f_jac` (f + A_c + B_c);
//!   `generated_jac_block_us`: `f_jac` per state in the solver's blocks of four (`f_jac_block`).
//!
//! Times are wall clock on a possibly shared machine; the table prints the core count and load.
//! `--repeat MODE` only runs that mode's N = 125 iteration for `--seconds` (for `perf` or callgrind).

use super::CliResult;
use gnms::generated::hyq::{self, HyqModel};
use gnms::paper::fig7::Fig7Config;
use gnms::paper::trot::{self, pd_rollout, TrotConfig, NU, NX};
use gnms::solver::{
    Integrated, IntegratorSettings, IterationOutcome, IterationRecord, LineSearch, Problem, Scheme,
    Sensitivity, Settings, Solver, Variant,
};
use nalgebra::SMatrix;
use std::collections::BTreeMap;
use std::hint::black_box;
use std::time::Instant;

/// Shooting intervals of the timed iLQR-GNMS(M): 25 at N = 125 (intervals of 5 stages), the
/// iLQR-GNMS(25) of the NMPC experiment (`gnms paper fig7`).
const INTERVALS: usize = 25;
/// Control interval of issue 6.
const DT: f64 = 0.004;

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Fewer samples and horizons up to N = 2000 (under a minute).
    #[arg(long)]
    pub quick: bool,
    /// Write the results as JSON to PATH (`-`: standard output, the table then goes to stderr).
    #[arg(long)]
    pub json: Option<String>,
    /// Only run the iteration of this mode (`euler`, `rk4`, `backward-euler`: Fig. 7's model,
    /// `backward-euler-x4`: the cheapest explicit one for iLQR-GNMS(25), or `implicit-euler`: one
    /// linearly implicit Euler step per stage) for
    /// `--seconds`, then print its median phases: a steady load for `perf record` or callgrind.
    #[arg(long, value_name = "MODE")]
    pub repeat: Option<String>,
    /// Duration of `--repeat` in seconds.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Solver threads of `--repeat`.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Horizon N of `--repeat`.
    #[arg(long, default_value_t = 125)]
    pub stages: usize,
    /// `--repeat` with the sensitivities, cost models and backward sweep one after the other
    /// (`Settings::overlap_backward` off).
    #[arg(long)]
    pub sequential_phases: bool,
    /// With `--repeat`: an SVG of what each solver thread did in the fastest and in the median
    /// timed iteration (forward sweep, rollout tasks, the prepared sweep of each interval).
    #[arg(long, value_name = "PATH")]
    pub timeline: Option<std::path::PathBuf>,
    /// The algorithm of `--repeat` (`ilqr`, `gnms`, `gnms:M`, `ilqr-gnms:M`; default the timed
    /// iLQR-GNMS(25)).
    #[arg(long, value_name = "VARIANT")]
    pub variant: Option<Variant>,
}

#[derive(Debug, serde::Serialize)]
struct Quantiles {
    median: f64,
    p90: f64,
    /// The fastest sample: the least disturbed by other processes on a shared machine.
    min: f64,
}

/// The median of each phase over the samples of one mode (ms); `other` is the rest of the iteration
/// (merit weight, slope, bookkeeping).
#[derive(Debug, serde::Serialize)]
struct Phases {
    sensitivities: f64,
    quadratisation: f64,
    backward: f64,
    /// The three above when they overlap (2 threads); they are then zero.
    overlapped: f64,
    forward: f64,
    rollout: f64,
    line_search: f64,
    other: f64,
    /// Line-search trials (rollouts) of the median sample.
    trials: usize,
}

#[derive(Debug, serde::Serialize)]
struct Report {
    iteration_ms: BTreeMap<String, Quantiles>,
    per_stage_us: BTreeMap<usize, f64>,
    rollout_speedup_2t: f64,
    riccati_gflops: f64,
    matmul_gflops: f64,
    generated_jac_us: f64,
    generated_f_us: f64,
    /// `f_jac` per state when four are computed together (`hyq::f_jac_block`, as the solver does).
    generated_jac_block_us: f64,
    // Extra fields.
    cores: usize,
    /// 1-minute load average when the run started (Linux; `null` elsewhere).
    load_average: Option<f64>,
    /// Sub-steps per 4 ms interval of each mode (the fewest that keep the trot guess finite).
    substeps: BTreeMap<String, usize>,
    phases_ms: BTreeMap<String, Phases>,
    intervals: usize,
    dt: f64,
    /// The mode of `per_stage_us`, `rollout_speedup_2t` and `riccati_stage_us`.
    scaling_mode: String,
    /// Samples behind each `per_stage_us` median.
    per_stage_samples: BTreeMap<usize, usize>,
    /// Line-search trials of the median sample at each N.
    per_stage_trials: BTreeMap<usize, usize>,
    /// The fastest sample per stage at each N (2 threads).
    per_stage_min_us: BTreeMap<usize, f64>,
    /// CPU time per stage of the same iteration on one thread (Linux `schedstat`; empty elsewhere):
    /// unlike wall time, not stretched when other processes take the cores.
    per_stage_cpu_1t_us: BTreeMap<usize, f64>,
    /// Heap memory of the solver's workspace and the tracking cost, per stage (bytes).
    memory_per_stage_bytes: f64,
    riccati_stage_us: f64,
    /// The scaling mode's 2-thread iteration with the phases in sequence and with the backward
    /// sweep overlapped (A/B pair, medians).
    sequential_phases_ms_2t: f64,
    overlapped_ms_2t: f64,
    /// The same ratio of the fastest samples: what the machine gives when no other process takes a
    /// core (the median ratio falls towards 1 when one does).
    rollout_speedup_2t_min: f64,
    rollout_sensitivity_ms_1t: f64,
    rollout_sensitivity_ms_2t: f64,
    /// The machine's own 2-thread throughput on independent `f_jac` loops (median of rounds, and
    /// the range of the rounds): the ceiling of `rollout_speedup_2t`.
    parallel_ceiling_2t: f64,
    parallel_ceiling_2t_range: [f64; 2],
    /// The paper's best NMPC rate on HyQ (103 Hz).
    paper_rate_hz: f64,
    /// 1 / iteration time of each mode.
    iteration_rate_hz: BTreeMap<String, f64>,
}

/// Floating-point operations of one Gauss-Newton Riccati stage (eqs. 10-12) with dense n x n and
/// n x m blocks: S'A and A'(S'A) (2 * 2n^3), S'B, B'(S'B) and A'(S'B) (2n^2 m + 2n m^2 + 2n^2 m), the
/// Cholesky factor and the solves for l and L (m^3/3 + 2m^2 (n + 1)), and the update
/// L'HL + L'G + G'L (2m^2 n + 4 m n^2), plus the vector terms (lower order, left out).
pub fn riccati_stage_flops(n: usize, m: usize) -> f64 {
    let (n, m) = (n as f64, m as f64);
    4.0 * n * n * n
        + 4.0 * n * n * m
        + 2.0 * n * m * m
        + m * m * m / 3.0
        + 2.0 * m * m * (n + 1.0)
        + 2.0 * m * m * n
        + 4.0 * m * n * n
}

fn quantile(v: &[f64], q: f64) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Time per call in microseconds of `f`, the minimum over `rounds` of the mean over `calls`.
fn time_us(rounds: usize, calls: usize, mut f: impl FnMut()) -> f64 {
    (0..rounds)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..calls {
                f();
            }
            t.elapsed().as_secs_f64() * 1e6 / calls as f64
        })
        .fold(f64::INFINITY, f64::min)
}

/// What two threads give on this machine without anything shared: `calls` generated `f_jac` on
/// one thread against the same on each of two at once, throughput ratio (2 at best), in `rounds`
/// rounds; (median, [least, greatest]). It bounds `rollout_speedup_2t`: on a virtual machine whose
/// two cores share a physical one or compete with other guests, it stays well below 2. (A round
/// above 2 had its one-thread half slowed by something else.)
fn parallel_ceiling_2t(rounds: usize, calls: usize) -> (f64, [f64; 2]) {
    let work = || {
        let (x, u) = ([0.1; NX], [0.0; NU]);
        let (mut xdot, mut a, mut b) = ([0.0; NX], [[0.0; NX]; NX], [[0.0; NX]; NU]);
        for _ in 0..calls {
            hyq::f_jac(black_box(&x), black_box(&u), &mut xdot, &mut a, &mut b);
            black_box((&xdot, &a, &b));
        }
    };
    let ratios: Vec<f64> = (0..rounds)
        .map(|_| {
            let t = Instant::now();
            work();
            let one = t.elapsed().as_secs_f64();
            let t = Instant::now();
            std::thread::scope(|s| {
                s.spawn(work);
                work();
            });
            2.0 * one / t.elapsed().as_secs_f64()
        })
        .collect();
    (
        quantile(&ratios, 0.5),
        [quantile(&ratios, 0.0), quantile(&ratios, 1.0)],
    )
}

type HyqProblem =
    Problem<Integrated<HyqModel>, gnms::solver::QuadraticTrackingCost<NX, NU>, NX, NU>;

/// A discretisation of the 4 ms control interval: the state's scheme and sub-steps, and how the
/// sensitivities A_n, B_n are obtained.
#[derive(Debug, Clone, Copy)]
struct Mode {
    scheme: Scheme,
    substeps: usize,
    sensitivity: Sensitivity,
    /// Backtracking (Alg. 1) for the exact Jacobians; full steps, as in the NMPC loop (Alg. 2), for
    /// the approximations, whose LQ step need not be a descent direction of the merit (from the trot
    /// guess no backtracking trial is accepted).
    line_search: LineSearch,
}

impl Mode {
    /// The key of the mode in the table and JSON, e.g. `rk4 x2 exact`, `backward-euler rk4 x2`.
    fn name(&self) -> String {
        let scheme = match self.scheme {
            Scheme::Euler => "euler",
            Scheme::Rk4 => "rk4",
            Scheme::LinearImplicitEuler => "implicit-euler",
        };
        match self.sensitivity {
            Sensitivity::Exact => format!("{scheme} x{} exact", self.substeps),
            Sensitivity::BackwardEulerApprox => {
                format!("backward-euler {scheme} x{}", self.substeps)
            }
            Sensitivity::ForwardEulerApprox => format!("forward-euler {scheme} x{}", self.substeps),
        }
    }
}

/// Sub-step counts tried, cheapest first, for the cheapest stable discretisation of each scheme.
const SUBSTEPS: [usize; 6] = [1, 2, 4, 8, 16, 32];

/// The trot problem over N stages of 4 ms with the given discretisation, and its PD-rollout guess
/// (an error when that rollout leaves the finite numbers: the discretisation is unstable).
fn problem(
    stages: usize,
    mode: Mode,
) -> Result<(HyqProblem, gnms::solver::InitialGuess<NX, NU>), Box<dyn std::error::Error>> {
    let robot = trot::robot()?;
    // The stand is settled with RK4 at the same sub-step (stable wherever the mode is), or for the
    // implicit Euler at the explicit Euler's (one RK4 step of 4 ms is not stable).
    let settle = match mode.scheme {
        Scheme::LinearImplicitEuler => CHEAPEST_ILQR_GNMS_EULER_SUBSTEPS,
        _ => mode.substeps,
    };
    let config = TrotConfig {
        duration: stages as f64 * DT,
        dt: DT,
        substeps: settle,
        sensitivity: Sensitivity::Exact,
    };
    let t = trot::trot(&robot, HyqModel, config)?;
    let dynamics = Integrated::new(
        HyqModel,
        IntegratorSettings {
            scheme: mode.scheme,
            substeps: mode.substeps,
            dt: DT,
            sensitivity: mode.sensitivity,
        },
    )?;
    let guess = pd_rollout(&dynamics, &t.stand, t.problem.stages)?;
    let p = Problem {
        dynamics,
        cost: t.problem.cost,
        x0: t.problem.x0,
        stages: t.problem.stages,
    };
    Ok((p, guess))
}

/// A solver and its guess.
type Bench = (
    Solver<Integrated<HyqModel>, gnms::solver::QuadraticTrackingCost<NX, NU>, NX, NU>,
    gnms::solver::InitialGuess<NX, NU>,
);

/// The timed algorithm: iLQR-GNMS(25), with one stage per interval on horizons under 25 stages.
fn timed_variant(stages: usize) -> Variant {
    Variant::ilqr_gnms(INTERVALS.min(stages))
}

/// The solver of `mode` over N stages and its guess; `overlap`: [`Settings::overlap_backward`].
fn solver(
    stages: usize,
    mode: Mode,
    threads: usize,
    overlap: bool,
) -> Result<Bench, Box<dyn std::error::Error>> {
    solver_of(timed_variant(stages), stages, mode, threads, overlap)
}

/// [`solver`] with another variant.
fn solver_of(
    variant: Variant,
    stages: usize,
    mode: Mode,
    threads: usize,
    overlap: bool,
) -> Result<Bench, Box<dyn std::error::Error>> {
    let (p, guess) = problem(stages, mode)?;
    let settings = Settings {
        variant,
        max_iterations: 1,
        line_search: mode.line_search,
        threads,
        overlap_backward: overlap,
        ..Settings::default()
    };
    Ok((Solver::new(p, settings)?, guess))
}

/// Re-initialises from the guess, takes one iteration and returns the record of the second: with
/// full steps and the sensitivities from the steps each iteration also prepares the next one (the
/// first after the guess's rollout builds its own LQ solution too), so the second is the steady
/// state; the other modes do the same work in both.
fn steady_iteration(b: &mut Bench) -> Result<IterationRecord, Box<dyn std::error::Error>> {
    let (solver, guess) = b;
    solver.initialize(guess)?;
    let mut record = None;
    for _ in 0..2 {
        record = match solver.iterate()? {
            IterationOutcome::Continue(r) | IterationOutcome::Converged(r) => Some(r),
            IterationOutcome::Stopped(s) => {
                return Err(format!("a timed iteration stopped: {s:?}").into())
            }
        };
    }
    record.ok_or_else(|| "no iteration".into())
}

/// Records of the second iteration from the guess, `samples` times after one warm-up sample (caches,
/// page faults of a fresh workspace, the pool's threads).
fn iterations(
    stages: usize,
    mode: Mode,
    threads: usize,
    samples: usize,
) -> Result<Vec<IterationRecord>, Box<dyn std::error::Error>> {
    let mut b = solver(stages, mode, threads, true)?;
    steady_iteration(&mut b)?;
    (0..samples).map(|_| steady_iteration(&mut b)).collect()
}

/// The median sample's phase split.
fn phases(recs: &[IterationRecord]) -> Phases {
    phases_at(recs, 0.5)
}

/// The phase split of the sample at quantile `q` of the iteration time.
fn phases_at(recs: &[IterationRecord], q: f64) -> Phases {
    let mut order: Vec<usize> = (0..recs.len()).collect();
    order.sort_by(|&a, &b| recs[a].time_ms.total_cmp(&recs[b].time_ms));
    let r = &recs[order[((recs.len() - 1) as f64 * q).round() as usize]];
    let t = r.times;
    Phases {
        sensitivities: t.sensitivities_ms,
        quadratisation: t.quadratisation_ms,
        backward: t.backward_ms,
        overlapped: t.overlapped_ms,
        forward: t.forward_ms,
        rollout: t.rollout_ms,
        line_search: t.line_search_ms,
        other: r.time_ms
            - t.sensitivities_ms
            - t.quadratisation_ms
            - t.backward_ms
            - t.overlapped_ms
            - t.forward_ms
            - t.line_search_ms,
        trials: r.line_search_trials,
    }
}

/// CPU time of the calling thread in nanoseconds (`/proc/thread-self/schedstat`, Linux).
fn thread_cpu_ns() -> Option<u64> {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// The cheapest stable discretisation of each scheme with exact sensitivities over the timed
/// horizon, the NMPC experiment's controller model (`Fig7Config::default()`: backward-Euler
/// sensitivities with 7 Euler sub-steps, the cheapest setting with which the closed-loop trot stays
/// up under all four algorithms) and the cheapest with which it stays up under iLQR-GNMS(25) alone
/// ([`CHEAPEST_ILQR_GNMS_EULER_SUBSTEPS`] Euler sub-steps, iLQR diverging with it), and one
/// linearly implicit Euler step per stage (all four trot with it):
/// `[euler exact, rk4 exact, backward-euler euler x7, backward-euler euler x4, backward-euler
/// implicit-euler x1]`.
fn modes() -> Result<[Mode; 5], Box<dyn std::error::Error>> {
    let cheapest = |scheme| {
        SUBSTEPS
            .iter()
            .map(|&substeps| Mode {
                scheme,
                substeps,
                sensitivity: Sensitivity::Exact,
                line_search: LineSearch::default(),
            })
            .find(|&m| problem(125, m).is_ok())
            .ok_or_else(|| format!("{scheme:?}: the trot guess diverges even with 32 sub-steps"))
    };
    let euler = cheapest(Scheme::Euler)?;
    let rk4 = cheapest(Scheme::Rk4)?;
    let fig7 = Fig7Config::default();
    let backward = Mode {
        scheme: fig7.scheme,
        substeps: fig7.substeps,
        sensitivity: fig7.sensitivity,
        line_search: LineSearch::FullStep,
    };
    problem(125, backward)?;
    let cheapest_ms = Mode {
        scheme: Scheme::Euler,
        substeps: CHEAPEST_ILQR_GNMS_EULER_SUBSTEPS,
        ..backward
    };
    problem(125, cheapest_ms)?;
    let implicit = Mode {
        scheme: Scheme::LinearImplicitEuler,
        substeps: 1,
        ..backward
    };
    problem(125, implicit)?;
    Ok([euler, rk4, backward, cheapest_ms, implicit])
}

/// Euler sub-steps per 4 ms stage of the cheapest controller model (backward-Euler sensitivities)
/// with which `gnms paper fig7 --algorithm ilqr-gnms:25 --scheme euler --substeps K` trots for the
/// 18 s (README, "Performance"): with 3 it falls (at 0.5 s in session 3, at 2.7 s in session 4);
/// iLQR diverges at 4 to 6, and the four algorithms together need 7 (Fig. 7's default).
const CHEAPEST_ILQR_GNMS_EULER_SUBSTEPS: usize = 4;

fn repeat(
    mode: &str,
    stages: usize,
    seconds: f64,
    threads: usize,
    overlap: bool,
    timeline: Option<&std::path::Path>,
    variant: Option<Variant>,
) -> CliResult {
    let [euler, rk4, backward, cheapest_ms, implicit] = modes()?;
    let mode = match mode {
        "euler" => euler,
        "rk4" => rk4,
        "backward-euler" => backward,
        "backward-euler-x4" => cheapest_ms,
        "implicit-euler" => implicit,
        other => {
            return Err(format!(
            "unknown mode {other}: euler, rk4, backward-euler, backward-euler-x4 or implicit-euler"
        )
            .into())
        }
    };
    let variant = variant.unwrap_or_else(|| timed_variant(stages));
    let mut b = solver_of(variant, stages, mode, threads, overlap)?;
    b.0.record_timeline(timeline.is_some());
    steady_iteration(&mut b)?;
    let start = Instant::now();
    let mut recs = Vec::new();
    let mut spans = Vec::new();
    // At least one sample, however short the duration.
    loop {
        recs.push(steady_iteration(&mut b)?);
        if timeline.is_some() {
            spans.push(b.0.timeline().to_vec());
        }
        if start.elapsed().as_secs_f64() >= seconds {
            break;
        }
    }
    let times: Vec<f64> = recs.iter().map(|r| r.time_ms).collect();
    if let Some(path) = timeline {
        let mut order: Vec<usize> = (0..recs.len()).collect();
        order.sort_by(|&i, &j| times[i].total_cmp(&times[j]));
        let panel = |what: &str, i: usize| {
            super::timeline::Panel {
            title: format!(
                "{variant}, {}, N = {stages}, {threads} thread(s): {what} of {} iterations, {:.3} ms",
                mode.name(),
                recs.len(),
                times[i]
            ),
            spans: &spans[i],
        }
        };
        let mut panels = [
            panel("fastest", order[0]),
            panel("median", order[order.len() / 2]),
        ];
        panels[0].title +=
            " - stages; grey: forward sweep, green: linearisation, blue: rollouts, orange: Riccati sweep";
        super::timeline::write_svg(path, &panels)?;
        eprintln!("timeline: {}", path.display());
    }
    let p = phases(&recs);
    let fastest = phases_at(&recs, 0.0);
    println!(
        "{variant}, {}, N = {stages}, {threads} thread(s), {} iterations: min {:.3} ms, p10 {:.3} ms, median {:.3} ms, p90 {:.3} ms; median sample: {p:?}; fastest sample: {fastest:?}",
        mode.name(),
        recs.len(),
        quantile(&times, 0.0),
        quantile(&times, 0.1),
        quantile(&times, 0.5),
        quantile(&times, 0.9)
    );
    Ok(())
}

pub fn run(args: BenchArgs) -> CliResult {
    if let Some(mode) = &args.repeat {
        return repeat(
            mode,
            args.stages,
            args.seconds,
            args.threads,
            !args.sequential_phases,
            args.timeline.as_deref(),
            args.variant,
        );
    }
    if args.timeline.is_some() || args.variant.is_some() {
        return Err("--timeline and --variant need --repeat MODE".into());
    }
    let quick = args.quick;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let load = load_average();
    let samples = if quick { 15 } else { 60 };
    let modes = modes()?;
    // The cheapest mode (one Jacobian per stage) carries the scaling measurements.
    let scaling = modes[2];

    // Generated code, at the settled stand (the feet carry the weight), zero torques.
    let x = problem(2, modes[1])?.0.x0;
    let (mut xa, mut fa) = ([0.0; NX], [0.0; NX]);
    xa.copy_from_slice(x.as_slice());
    let ua = [0.0; NU];
    let mut a = [[0.0; NX]; NX];
    let mut b = [[0.0; NX]; NU];
    let calls = if quick { 2000 } else { 20000 };
    let generated_f_us = time_us(5, calls, || hyq::f(black_box(&xa), black_box(&ua), &mut fa));
    let generated_jac_us = time_us(5, calls / 4, || {
        hyq::f_jac(black_box(&xa), black_box(&ua), &mut fa, &mut a, &mut b)
    });
    let (mut f4, mut a4, mut b4) = ([[0.0; NX]; 4], [[[0.0; NX]; NX]; 4], [[[0.0; NX]; NU]; 4]);
    let (x4, u4) = ([xa; 4], [ua; 4]);
    let generated_jac_block_us = time_us(5, calls / 16, || {
        let (x, u) = (black_box(&x4), black_box(&u4));
        hyq::f_jac_block(
            x.each_ref(),
            u.each_ref(),
            f4.each_mut(),
            a4.each_mut(),
            b4.each_mut(),
        )
    }) / 4.0;

    // Iterations at N = 125.
    let mut iteration_ms = BTreeMap::new();
    let mut phases_ms = BTreeMap::new();
    for mode in modes {
        let recs = iterations(125, mode, 2, samples)?;
        let t: Vec<f64> = recs.iter().map(|r| r.time_ms).collect();
        iteration_ms.insert(
            mode.name(),
            Quantiles {
                median: quantile(&t, 0.5),
                p90: quantile(&t, 0.9),
                min: quantile(&t, 0.0),
            },
        );
        phases_ms.insert(mode.name(), phases(&recs));
    }

    // Rollout and sensitivity phases, 1 vs 2 threads (phases in sequence, so that they are timed
    // apart), and the 2-thread iteration with and without the overlapped backward sweep: samples
    // taken in alternating rounds, so that a change of the machine's load hits all three; backward
    // sweep rate.
    let mut one = solver(125, scaling, 1, false)?;
    let mut two = solver(125, scaling, 2, false)?;
    let mut two_overlap = solver(125, scaling, 2, true)?;
    for b in [&mut one, &mut two, &mut two_overlap] {
        steady_iteration(b)?;
    }
    let (mut roll1, mut roll2, mut back) = (Vec::new(), Vec::new(), Vec::new());
    let (mut sequential_2t, mut overlapped_2t) = (Vec::new(), Vec::new());
    let phase = |r: &IterationRecord| r.times.sensitivities_ms + r.times.rollout_ms;
    // In rounds of a few samples per solver, the first of each dropped: each solver has its own
    // pool, and the threads of the one used last keep spinning for a while, taking a core from the
    // next on this 2-core machine.
    const ROUND: usize = 5;
    for _ in 0..samples.div_ceil(ROUND - 1) {
        for i in 0..ROUND {
            let r = steady_iteration(&mut one)?;
            if i > 0 {
                roll1.push(phase(&r));
                back.push(r.times.backward_ms);
            }
        }
        for i in 0..ROUND {
            let r = steady_iteration(&mut two)?;
            if i > 0 {
                roll2.push(phase(&r));
                sequential_2t.push(r.time_ms);
            }
        }
        for i in 0..ROUND {
            let r = steady_iteration(&mut two_overlap)?;
            if i > 0 {
                overlapped_2t.push(r.time_ms);
            }
        }
    }
    drop((one, two, two_overlap));
    let (parallel_ceiling_2t, parallel_ceiling_2t_range) =
        parallel_ceiling_2t(if quick { 5 } else { 15 }, if quick { 2000 } else { 5000 });
    let speedup_min = quantile(&roll1, 0.0) / quantile(&roll2, 0.0);
    let (roll1, roll2) = (quantile(&roll1, 0.5), quantile(&roll2, 0.5));
    let riccati_stage_us = quantile(&back, 0.5) * 1e3 / 125.0;
    let riccati_gflops = riccati_stage_flops(NX, NU) / (riccati_stage_us * 1e3);
    let sequential_phases_ms = quantile(&sequential_2t, 0.5);
    let overlapped_ms = quantile(&overlapped_2t, 0.5);

    // Plain SMatrix 36x36 product.
    let ma = SMatrix::<f64, NX, NX>::from_fn(|i, j| ((i * 7 + j * 3) % 11) as f64 * 0.1);
    let mb = SMatrix::<f64, NX, NX>::from_fn(|i, j| ((i * 5 + j) % 13) as f64 * 0.1);
    let mut mc = SMatrix::<f64, NX, NX>::zeros();
    let matmul_us = time_us(5, if quick { 2000 } else { 10000 }, || {
        mc = black_box(&ma) * black_box(&mb);
        black_box(&mc);
    });
    let matmul_gflops = 2.0 * (NX * NX * NX) as f64 / (matmul_us * 1e3);

    // Linearity in N: the same work per stage, so a time per stage that grows with N would be
    // memory traffic or a non-linear step. Samples so that every N gets a few seconds at most.
    let horizons: &[usize] = if quick {
        &[100, 500, 2000]
    } else {
        &[100, 1000, 10000]
    };
    let mut per_stage_us = BTreeMap::new();
    let mut per_stage_samples = BTreeMap::new();
    let mut per_stage_trials = BTreeMap::new();
    let mut per_stage_min_us = BTreeMap::new();
    let mut per_stage_cpu_1t_us = BTreeMap::new();
    let mut memory_per_stage_bytes = 0.0;
    let reps = |n: usize| -> usize {
        match (n, quick) {
            (n, _) if n >= 5000 => 5,
            (n, true) if n >= 1000 => 5,
            (_, true) => 15,
            (n, false) if n >= 1000 => 15,
            (_, false) => 60,
        }
    };
    // The horizons take turns, a fifth of each one's samples per round, so that a drift of the
    // host's speed (20 % within half an hour here) reaches all of them alike instead of showing
    // as a spread. Each turn starts with an untimed iteration: the other horizons have just
    // evicted this one's data from the caches.
    const ROUNDS: usize = 5;
    let mut solvers = Vec::new();
    for &n in horizons {
        let b = solver(n, scaling, 2, true)?;
        memory_per_stage_bytes =
            (b.0.heap_bytes() + b.0.problem().cost.heap_bytes()) as f64 / n as f64;
        solvers.push(b);
    }
    let mut recs: Vec<Vec<IterationRecord>> = horizons.iter().map(|_| Vec::new()).collect();
    for _ in 0..ROUNDS {
        for ((&n, b), recs) in horizons.iter().zip(&mut solvers).zip(&mut recs) {
            steady_iteration(b)?;
            for _ in 0..reps(n).div_ceil(ROUNDS) {
                recs.push(steady_iteration(b)?);
            }
        }
    }
    drop(solvers);
    for (&n, recs) in horizons.iter().zip(&recs) {
        let t: Vec<f64> = recs.iter().map(|r| r.time_ms * 1e3 / n as f64).collect();
        per_stage_us.insert(n, quantile(&t, 0.5));
        per_stage_min_us.insert(n, quantile(&t, 0.0));
        per_stage_samples.insert(n, recs.len());
        per_stage_trials.insert(n, phases(recs).trials);
        // CPU time of the same iterations on one thread (no pool, so no idle spinning counted):
        // what the machine's load cannot stretch.
        let mut b = solver(n, scaling, 1, true)?;
        steady_iteration(&mut b)?;
        let mut cpu = 0u64;
        let reps = reps(n);
        for _ in 0..reps {
            b.0.initialize(&b.1)?;
            let c0 = thread_cpu_ns();
            b.0.iterate()?;
            cpu += thread_cpu_ns().zip(c0).map_or(0, |(c1, c0)| c1 - c0);
        }
        if cpu > 0 {
            per_stage_cpu_1t_us.insert(n, cpu as f64 * 1e-3 / (reps * n) as f64);
        }
    }

    let report = Report {
        substeps: modes.iter().map(|m| (m.name(), m.substeps)).collect(),
        iteration_rate_hz: iteration_ms
            .iter()
            .map(|(k, q)| (k.clone(), 1e3 / q.median))
            .collect(),
        iteration_ms,
        phases_ms,
        per_stage_us,
        rollout_speedup_2t: roll1 / roll2,
        rollout_speedup_2t_min: speedup_min,
        riccati_gflops,
        matmul_gflops,
        generated_jac_us,
        generated_f_us,
        generated_jac_block_us,
        cores,
        load_average: load,
        intervals: INTERVALS,
        dt: DT,
        scaling_mode: scaling.name(),
        per_stage_samples,
        per_stage_trials,
        per_stage_min_us,
        per_stage_cpu_1t_us,
        memory_per_stage_bytes,
        riccati_stage_us,
        sequential_phases_ms_2t: sequential_phases_ms,
        overlapped_ms_2t: overlapped_ms,
        rollout_sensitivity_ms_1t: roll1,
        rollout_sensitivity_ms_2t: roll2,
        parallel_ceiling_2t,
        parallel_ceiling_2t_range,
        paper_rate_hz: 103.0,
    };
    let table = table(&report);
    match args.json.as_deref() {
        Some("-") => {
            eprint!("{table}");
            println!("{}", serde_json::to_string_pretty(&report)?);
        }
        Some(path) => {
            print!("{table}");
            std::fs::write(path, serde_json::to_string_pretty(&report)? + "\n")
                .map_err(|e| format!("cannot write {path}: {e}"))?;
        }
        None => print!("{table}"),
    }
    Ok(())
}

fn table(r: &Report) -> String {
    let load = r
        .load_average
        .map_or_else(String::new, |l| format!(", load {l:.2}"));
    let mut s = format!(
        "gnms bench: HyQ 36x12, trot problem, dt = {} ms, iLQR-GNMS({}), {} cores{load}\n",
        r.dt * 1e3,
        r.intervals,
        r.cores
    );
    for (mode, q) in &r.iteration_ms {
        let p = &r.phases_ms[mode];
        s += &format!(
            "  iteration N=125, 2 threads, {mode:<22} median {:7.3} ms  p90 {:7.3} ms  min {:7.3} ms  ({:.0} Hz = {:.1}x the paper's {} Hz)\n",
            q.median, q.p90, q.min, r.iteration_rate_hz[mode], r.iteration_rate_hz[mode] / r.paper_rate_hz, r.paper_rate_hz
        );
        s += &format!(
            "      phases: sensitivities + cost models + backward {:.3} (overlapped) / {:.3} + {:.3} + {:.3}, forward {:.3}, line search {:.3} ({} trials, rollouts {:.3}), other {:.3} ms\n",
            p.overlapped, p.sensitivities, p.quadratisation, p.backward, p.forward, p.line_search, p.trials, p.rollout, p.other
        );
    }
    for (n, v) in &r.per_stage_us {
        let cpu = r
            .per_stage_cpu_1t_us
            .get(n)
            .map_or_else(String::new, |c| format!(", 1 thread CPU {c:.2} us"));
        s += &format!(
            "  per stage, N = {n:<6} ({}, {} samples, {} trials) median {v:8.2} us, min {:.2} us{cpu}\n",
            r.scaling_mode, r.per_stage_samples[n], r.per_stage_trials[n], r.per_stage_min_us[n]
        );
    }
    let spread = |m: &BTreeMap<usize, f64>| {
        let (lo, hi) = m.values().fold((f64::INFINITY, 0.0f64), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
        (hi / lo - 1.0) * 100.0
    };
    s += &format!(
        "  per-stage spread (max/min - 1)    median {:.1} %, min {:.1} %, 1 thread CPU {:.1} %; memory {:.1} kB per stage\n",
        spread(&r.per_stage_us),
        spread(&r.per_stage_min_us),
        spread(&r.per_stage_cpu_1t_us),
        r.memory_per_stage_bytes / 1e3
    );
    s += &format!(
        "  rollout+sensitivities 1t / 2t     {:8.3} / {:.3} ms = {:.2}x, fastest samples {:.2}x ({})\n",
        r.rollout_sensitivity_ms_1t,
        r.rollout_sensitivity_ms_2t,
        r.rollout_speedup_2t,
        r.rollout_speedup_2t_min,
        r.scaling_mode
    );
    s += &format!(
        "  machine: independent f_jac loops  2 threads give {:.2}x the throughput of 1 (median; rounds {:.2}-{:.2}x)\n",
        r.parallel_ceiling_2t, r.parallel_ceiling_2t_range[0], r.parallel_ceiling_2t_range[1]
    );
    s += &format!(
        "  2 threads, phases in sequence / backward sweep overlapped {:.3} / {:.3} ms = {:.2}x ({})\n",
        r.sequential_phases_ms_2t,
        r.overlapped_ms_2t,
        r.sequential_phases_ms_2t / r.overlapped_ms_2t,
        r.scaling_mode
    );
    s += &format!(
        "  Riccati stage                     {:8.2} us = {:.2} GFLOP/s (SMatrix 36x36 product {:.2} GFLOP/s)\n",
        r.riccati_stage_us, r.riccati_gflops, r.matmul_gflops
    );
    s += &format!(
        "  generated f / f+A_c+B_c           {:8.3} / {:.3} us ({:.3} us per state in blocks of 4)\n",
        r.generated_f_us, r.generated_jac_us, r.generated_jac_block_us
    );
    s
}
