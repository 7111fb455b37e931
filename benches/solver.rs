//! Criterion benchmarks of the solver.
//!
//! - `scalar_iteration/<variant>`: one full-step iteration of Alg. 1 from the shared initial guess of the
//!   paper's 1-D example (N = 300), per variant (iLQR, GNMS, GNMS(5), iLQR-GNMS(5)): sensitivities,
//!   quadratisation, backward and forward sweeps, rollout of the M intervals and cost. The initial
//!   rollout is not timed.
//! - `synthetic_36x12`: a linear system with NX = 36, NU = 12 (the size of HyQ), N = 125: the Riccati
//!   backward sweep alone, the forward sweep, and one full GNMS iteration (RK4 with exact sensitivities)
//!   with 1 and 2 threads; before it, the mean time of each phase of that iteration is printed.
//!
//! Run with `cargo bench --bench solver`.

use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use gnms::handwritten::scalar;
use gnms::solver::lq::{backward_sweep, forward_sweep, LqProblem, LqSolution};
use gnms::solver::{
    ContinuousModel, InitialGuess, Integrated, IntegratorSettings, LineSearch, Problem,
    QuadraticTrackingCost, Settings, Solver, StageHessian, StageQuadratic, Variant,
};
use nalgebra::{SMatrix, SVector};

fn time_iterations<D, C, const NX: usize, const NU: usize>(
    solver: &mut Solver<D, C, NX, NU>,
    guess: &InitialGuess<NX, NU>,
    iters: u64,
) -> Duration
where
    D: gnms::solver::DiscreteDynamics<NX, NU>,
    C: gnms::solver::Cost<NX, NU>,
{
    let mut total = Duration::ZERO;
    for _ in 0..iters {
        solver.initialize(guess).unwrap();
        let t = Instant::now();
        std::hint::black_box(solver.iterate().unwrap());
        total += t.elapsed();
    }
    total
}

fn scalar_iteration(c: &mut Criterion) {
    let mut g = c.benchmark_group("scalar_iteration");
    let guess = scalar::initial_guess();
    // Single shooting is left out: its first full step diverges on this unstable system (the rollout stops
    // at a NaN), so its time would not be that of an iteration.
    for v in [
        Variant::ilqr(),
        Variant::gnms(),
        Variant::gnms_m(5),
        Variant::ilqr_gnms(5),
    ] {
        let settings = Settings {
            variant: v,
            line_search: LineSearch::FullStep,
            ..Settings::default()
        };
        let mut solver = Solver::new(scalar::problem().unwrap(), settings).unwrap();
        g.bench_function(BenchmarkId::from_parameter(v), |b| {
            b.iter_custom(|iters| time_iterations(&mut solver, &guess, iters))
        });
    }
    g.finish();
}

const NX: usize = 36;
const NU: usize = 12;
const N: usize = 125;

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
    fn matrix<const R: usize, const C: usize>(&mut self, scale: f64) -> SMatrix<f64, R, C> {
        SMatrix::from_fn(|_, _| scale * self.next())
    }
}

fn random_lq(rng: &mut Rng) -> LqProblem<NX, NU> {
    let mut p = LqProblem::<NX, NU>::zeros(N);
    for k in 0..N {
        p.a[k] = SMatrix::identity() + rng.matrix(0.05);
        p.b[k] = rng.matrix(0.1);
        p.d[k] = rng.matrix(0.01);
        let q: SMatrix<f64, NX, NX> = rng.matrix(0.3);
        p.stage[k] = StageQuadratic {
            q: 0.0,
            q_x: rng.matrix(1.0),
            q_u: rng.matrix(1.0),
        };
        *p.hessian.at_mut(k) = StageHessian {
            hess_xx: q * q.transpose(),
            hess_uu: SMatrix::identity(),
            hess_ux: SMatrix::zeros(),
        };
    }
    p.terminal.hess_xx = SMatrix::identity() * 10.0;
    p
}

#[derive(Clone)]
struct Linear {
    a: SMatrix<f64, NX, NX>,
    b: SMatrix<f64, NX, NU>,
}

impl ContinuousModel<NX, NU> for Linear {
    fn f(&self, x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> SVector<f64, NX> {
        self.a * x + self.b * u
    }
    fn f_jac(
        &self,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        a_c: &mut SMatrix<f64, NX, NX>,
        b_c: &mut SMatrix<f64, NX, NU>,
    ) -> SVector<f64, NX> {
        *a_c = self.a;
        *b_c = self.b;
        self.f(x, u)
    }
}

fn synthetic(c: &mut Criterion) {
    let mut g = c.benchmark_group("synthetic_36x12");
    let mut rng = Rng(7);
    let p = random_lq(&mut rng);
    let mut sol = LqSolution::<NX, NU>::zeros(N);
    g.bench_function("backward_sweep_N125", |b| {
        b.iter(|| backward_sweep(&p, &mut sol).unwrap())
    });
    g.bench_function("forward_sweep_N125", |b| {
        b.iter(|| forward_sweep(&p, &mut sol))
    });

    let model = Linear {
        a: rng.matrix(0.5),
        b: rng.matrix(1.0),
    };
    let cost = QuadraticTrackingCost::time_invariant(
        N,
        0.004,
        SVector::zeros(),
        SVector::zeros(),
        SMatrix::identity(),
        SMatrix::identity() * 0.1,
        SVector::zeros(),
        SMatrix::identity() * 10.0,
    )
    .unwrap();
    let guess = InitialGuess {
        x: (0..=N).map(|_| rng.matrix(0.1)).collect(),
        u: vec![SVector::zeros(); N],
        feedback: None,
    };
    for threads in [1, 2] {
        let problem = Problem {
            dynamics: Integrated::new(model.clone(), IntegratorSettings::rk4(0.004)).unwrap(),
            cost: cost.clone(),
            x0: guess.x[0],
            stages: N,
        };
        let settings = Settings {
            variant: Variant::gnms(),
            line_search: LineSearch::FullStep,
            threads,
            ..Settings::default()
        };
        let mut solver = Solver::new(problem, settings).unwrap();
        print_phases(&mut solver, &guess, threads);
        g.bench_function(
            BenchmarkId::new("gnms_iteration_N125_threads", threads),
            |b| b.iter_custom(|iters| time_iterations(&mut solver, &guess, iters)),
        );
    }
    g.finish();
}

/// Mean per-phase times of 20 first iterations, from the solver's own records: where an iteration of the
/// 36x12 system spends its time.
fn print_phases<D, C>(
    solver: &mut Solver<D, C, NX, NU>,
    guess: &InitialGuess<NX, NU>,
    threads: usize,
) where
    D: gnms::solver::DiscreteDynamics<NX, NU>,
    C: gnms::solver::Cost<NX, NU>,
{
    let runs = 20;
    let mut sum = [0.0f64; 6];
    for _ in 0..runs {
        solver.initialize(guess).unwrap();
        if let gnms::solver::IterationOutcome::Continue(r)
        | gnms::solver::IterationOutcome::Converged(r) = solver.iterate().unwrap()
        {
            let t = r.times;
            for (s, v) in sum.iter_mut().zip([
                t.sensitivities_ms,
                t.quadratisation_ms,
                t.backward_ms,
                t.forward_ms,
                t.rollout_ms,
                r.time_ms,
            ]) {
                *s += v / runs as f64;
            }
        }
    }
    eprintln!(
        "36x12 N=125 GNMS iteration, {threads} thread(s), mean ms: sensitivities {:.3}, quadratisation {:.3}, \
         backward {:.3}, forward {:.3}, rollout {:.3}, total {:.3}",
        sum[0], sum[1], sum[2], sum[3], sum[4], sum[5]
    );
}

criterion_group!(benches, scalar_iteration, synthetic);
criterion_main!(benches);
