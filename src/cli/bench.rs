//! `gnms bench [--quick] [--json PATH|-]`: the performance measurements of issue 6 in one process, on
//! the generated HyQ model and the trot problem of `gnms::paper::trot` (dt = 4 ms):
//!
//! - `iteration_ms`: one iteration of iLQR-GNMS(M) (M = [`INTERVALS`]) at N = 125 on 2 threads, for
//!   RK4 and explicit Euler, each with the fewest sub-steps (1, 2, 4, ...) for which the trot
//!   problem's PD-rollout guess stays finite, exact sensitivities, backtracking line search; each sample re-initialises the solver from
//!   the PD-rollout guess and times the first iteration (median and 90th percentile);
//! - `per_stage_us`: the same iteration's time divided by N, for N from 100 to 10000 (linearity);
//! - `rollout_speedup_2t`: time of the sensitivity and rollout phases on 1 thread over 2 threads;
//! - `riccati_gflops`: the backward sweep's rate, counting [`riccati_stage_flops`] per stage, against
//!   `matmul_gflops`, the rate of a plain `SMatrix` 36x36 product;
//! - `generated_f_us`, `generated_jac_us`: the emitted `f` and `f_jac` (f + A_c + B_c).
//!
//! Times are wall clock on a possibly shared machine; the table prints the core count and load.

use super::CliResult;
use gnms::generated::hyq::{self, HyqModel};
use gnms::paper::trot::{self, pd_rollout, TrotConfig, NU, NX};
use gnms::solver::{
    Integrated, IntegratorSettings, LineSearch, Problem, Scheme, Sensitivity, Settings, Solver,
    Variant,
};
use nalgebra::SMatrix;
use std::collections::BTreeMap;
use std::hint::black_box;
use std::time::Instant;

/// Shooting intervals of the timed iLQR-GNMS(M) (N = 125: intervals of 25 stages).
const INTERVALS: usize = 5;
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
}

#[derive(Debug, serde::Serialize)]
struct Quantiles {
    median: f64,
    p90: f64,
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
    // Extra fields.
    cores: usize,
    /// Sub-steps per 4 ms interval of each mode (the fewest that keep the trot guess finite).
    substeps: BTreeMap<String, usize>,
    intervals: usize,
    dt: f64,
    riccati_stage_us: f64,
    rollout_sensitivity_ms_1t: f64,
    rollout_sensitivity_ms_2t: f64,
    /// The paper's best NMPC rate on HyQ (103 Hz) over 1 / the RK4 iteration time.
    paper_rate_hz: f64,
    rk4_iteration_rate_hz: f64,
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

fn quantile(v: &mut [f64], q: f64) -> f64 {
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

type HyqProblem =
    Problem<Integrated<HyqModel>, gnms::solver::QuadraticTrackingCost<NX, NU>, NX, NU>;

/// A discretisation of the 4 ms control interval.
#[derive(Debug, Clone, Copy)]
struct Mode {
    scheme: Scheme,
    substeps: usize,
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
    // The stand is settled with RK4 at the same sub-step (stable wherever the mode is).
    let config = TrotConfig {
        duration: stages as f64 * DT,
        dt: DT,
        substeps: mode.substeps,
        sensitivity: Sensitivity::Exact,
    };
    let t = trot::trot(&robot, HyqModel, config)?;
    let dynamics = Integrated::new(
        HyqModel,
        IntegratorSettings {
            scheme: mode.scheme,
            substeps: mode.substeps,
            dt: DT,
            sensitivity: Sensitivity::Exact,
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

/// Phase times (ms) of the first iteration from the guess, `samples` times.
fn iterations(
    stages: usize,
    mode: Mode,
    threads: usize,
    samples: usize,
) -> Result<Vec<gnms::solver::IterationRecord>, Box<dyn std::error::Error>> {
    let (p, guess) = problem(stages, mode)?;
    let settings = Settings {
        variant: Variant::ilqr_gnms(INTERVALS.min(stages)),
        max_iterations: 1,
        line_search: LineSearch::default(),
        threads,
        ..Settings::default()
    };
    let mut solver = Solver::new(p, settings)?;
    let mut out = Vec::with_capacity(samples);
    for _ in 0..samples + 1 {
        solver.initialize(&guess)?;
        match solver.iterate()? {
            gnms::solver::IterationOutcome::Continue(r)
            | gnms::solver::IterationOutcome::Converged(r) => out.push(r),
            gnms::solver::IterationOutcome::Stopped(s) => {
                return Err(format!("the timed iteration stopped: {s:?}").into())
            }
        }
    }
    // The first sample warms caches and the pool up.
    out.remove(0);
    Ok(out)
}

pub fn run(args: BenchArgs) -> CliResult {
    let quick = args.quick;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let samples = if quick { 15 } else { 60 };

    // Generated code.
    // The cheapest stable discretisation of each scheme over the timed horizon.
    let mut modes = Vec::new();
    for (name, scheme) in [("rk4", Scheme::Rk4), ("euler", Scheme::Euler)] {
        let mode = SUBSTEPS
            .iter()
            .map(|&substeps| Mode { scheme, substeps })
            .find(|&m| problem(125, m).is_ok())
            .ok_or_else(|| format!("{name}: the trot guess diverges even with 32 sub-steps"))?;
        modes.push((name, mode));
    }
    let rk4 = modes[0].1;

    // At the settled stand (the feet carry the weight), zero torques.
    let x = problem(2, rk4)?.0.x0;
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

    // Iterations at N = 125.
    let mut iteration_ms = BTreeMap::new();
    for &(name, mode) in &modes {
        let mut t: Vec<f64> = iterations(125, mode, 2, samples)?
            .iter()
            .map(|r| r.time_ms)
            .collect();
        iteration_ms.insert(
            name.to_string(),
            Quantiles {
                median: quantile(&mut t, 0.5),
                p90: quantile(&mut t, 0.9),
            },
        );
    }

    // Rollout and sensitivity phases, 1 vs 2 threads; backward sweep rate.
    let phase = |threads| -> Result<(f64, f64), Box<dyn std::error::Error>> {
        let recs = iterations(125, rk4, threads, samples)?;
        let mut roll: Vec<f64> = recs
            .iter()
            .map(|r| r.times.sensitivities_ms + r.times.rollout_ms)
            .collect();
        let mut back: Vec<f64> = recs.iter().map(|r| r.times.backward_ms).collect();
        Ok((quantile(&mut roll, 0.5), quantile(&mut back, 0.5)))
    };
    let (roll1, back1) = phase(1)?;
    let (roll2, _) = phase(2)?;
    let riccati_stage_us = back1 * 1e3 / 125.0;
    let riccati_gflops = riccati_stage_flops(NX, NU) / (riccati_stage_us * 1e3);

    // Plain SMatrix 36x36 product.
    let ma = SMatrix::<f64, NX, NX>::from_fn(|i, j| ((i * 7 + j * 3) % 11) as f64 * 0.1);
    let mb = SMatrix::<f64, NX, NX>::from_fn(|i, j| ((i * 5 + j) % 13) as f64 * 0.1);
    let mut mc = SMatrix::<f64, NX, NX>::zeros();
    let matmul_us = time_us(5, if quick { 2000 } else { 10000 }, || {
        mc = black_box(&ma) * black_box(&mb);
        black_box(&mc);
    });
    let matmul_gflops = 2.0 * (NX * NX * NX) as f64 / (matmul_us * 1e3);

    // Linearity in N.
    let horizons: &[usize] = if quick {
        &[100, 500, 2000]
    } else {
        &[100, 1000, 10000]
    };
    let mut per_stage_us = BTreeMap::new();
    for &n in horizons {
        let reps = if n >= 5000 {
            3
        } else if quick {
            5
        } else {
            10
        };
        let mut t: Vec<f64> = iterations(n, rk4, 2, reps)?
            .iter()
            .map(|r| r.time_ms * 1e3 / n as f64)
            .collect();
        per_stage_us.insert(n, quantile(&mut t, 0.5));
    }

    let rk4_ms = iteration_ms["rk4"].median;
    let report = Report {
        substeps: modes
            .iter()
            .map(|(n, m)| (n.to_string(), m.substeps))
            .collect(),
        iteration_ms,
        per_stage_us,
        rollout_speedup_2t: roll1 / roll2,
        riccati_gflops,
        matmul_gflops,
        generated_jac_us,
        generated_f_us,
        cores,
        intervals: INTERVALS,
        dt: DT,
        riccati_stage_us,
        rollout_sensitivity_ms_1t: roll1,
        rollout_sensitivity_ms_2t: roll2,
        paper_rate_hz: 103.0,
        rk4_iteration_rate_hz: 1e3 / rk4_ms,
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
    let mut s = format!(
        "gnms bench: HyQ 36x12, trot problem, dt = {} ms, iLQR-GNMS({}), {} cores\n",
        r.dt * 1e3,
        r.intervals,
        r.cores
    );
    for (mode, q) in &r.iteration_ms {
        s += &format!(
            "  iteration N=125, 2 threads, {mode:<5} x{:<2} median {:8.3} ms  p90 {:8.3} ms\n",
            r.substeps[mode], q.median, q.p90
        );
    }
    for (n, v) in &r.per_stage_us {
        s += &format!("  per stage, N = {n:<6}            {v:8.2} us\n");
    }
    s += &format!(
        "  rollout+sensitivities 1t / 2t     {:8.3} / {:.3} ms = {:.2}x\n",
        r.rollout_sensitivity_ms_1t, r.rollout_sensitivity_ms_2t, r.rollout_speedup_2t
    );
    s += &format!(
        "  Riccati stage                     {:8.2} us = {:.2} GFLOP/s (SMatrix 36x36 product {:.2} GFLOP/s)\n",
        r.riccati_stage_us, r.riccati_gflops, r.matmul_gflops
    );
    s += &format!(
        "  generated f / f+A_c+B_c           {:8.3} / {:.3} us\n",
        r.generated_f_us, r.generated_jac_us
    );
    s += &format!(
        "  RK4 iteration rate {:.0} Hz = {:.1}x the paper's {} Hz\n",
        r.rk4_iteration_rate_hz,
        r.rk4_iteration_rate_hz / r.paper_rate_hz,
        r.paper_rate_hz
    );
    s
}
