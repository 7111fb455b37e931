//! HyQ (36 states, 12 torques, soft contacts) generated code against the alternatives, at the trot
//! problem's standing posture with the feet at the ground:
//!
//! - `hyq/f`: generated `f` (traced through the inverse-dynamics route) vs the generic f64 code
//!   (ABA);
//! - `hyq/jac`: f + A_c + B_c: generated (traced through the inverse-dynamics route) vs the same
//!   route at run time on `Dual<f64>` (`Robot::eval_jacobians_with`) vs central differences of the
//!   generic f64 model (2 (NX + NU) evaluations);
//! - in both, `generated_portable`: the generated code's instance without fused multiply-adds (what
//!   a CPU without FMA runs; `generated` picks the FMA instance at run time where it can);
//! - `hyq/step`: one interval of dt = 4 ms with exact A_n, B_n, RK4 and explicit Euler, on the
//!   generated model.
//!
//! The matching Pinocchio figure (`aba` + `computeABADerivatives`) is timed by
//! `tools/reference/pinocchio_timing.py`; run it right before or after this bench, as the README's
//! Performance section says. `cargo bench --bench hyq`.

use criterion::{criterion_group, criterion_main, Criterion};
use gnms::codegen::rbd::{JacobianWorkspace, Robot};
use gnms::codegen::GenericModel;
use gnms::generated::hyq;
use gnms::paper::trot::{foot_positions, FRONT_STAND, HIND_STAND, Q};
use gnms::solver::{
    ContinuousModel, DiscreteDynamics, Integrated, IntegratorSettings, Scheme, Sensitivity,
};
use nalgebra::{SMatrix, SVector};
use std::hint::black_box;
use std::path::Path;
use std::sync::Mutex;
use std::time::Duration;

const NX: usize = 36;
const NU: usize = 12;

/// The generic robot on f64 (f) and its inverse-dynamics Jacobian route on run-time duals.
struct RuntimeRnea {
    robot: Robot,
    ws: Mutex<JacobianWorkspace<f64>>,
}

impl ContinuousModel<NX, NU> for RuntimeRnea {
    fn f(&self, x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> SVector<f64, NX> {
        let mut xdot = SVector::<f64, NX>::zeros();
        self.robot
            .eval::<f64>(x.as_slice(), u.as_slice(), xdot.as_mut_slice());
        xdot
    }

    fn f_jac(
        &self,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        a_c: &mut SMatrix<f64, NX, NX>,
        b_c: &mut SMatrix<f64, NX, NU>,
    ) -> SVector<f64, NX> {
        let mut f = SVector::<f64, NX>::zeros();
        let mut ws = self.ws.lock().expect("bench workspace");
        self.robot
            .eval_jacobians_with(
                &mut ws,
                x.as_slice(),
                u.as_slice(),
                f.as_mut_slice(),
                a_c.as_mut_slice(),
                b_c.as_mut_slice(),
            )
            .expect("dimensions");
        f
    }
}

/// Central differences of the generic f64 model, h = 1e-6 max(1, |z|).
fn finite_diff(
    robot: &Robot,
    x: &SVector<f64, NX>,
    u: &SVector<f64, NU>,
    a_c: &mut SMatrix<f64, NX, NX>,
    b_c: &mut SMatrix<f64, NX, NU>,
) {
    let f = |x: &SVector<f64, NX>, u: &SVector<f64, NU>| {
        let mut xdot = SVector::<f64, NX>::zeros();
        robot.eval::<f64>(x.as_slice(), u.as_slice(), xdot.as_mut_slice());
        xdot
    };
    for j in 0..NX {
        let h = 1e-6 * x[j].abs().max(1.0);
        let (mut xp, mut xm) = (*x, *x);
        xp[j] += h;
        xm[j] -= h;
        a_c.set_column(j, &((f(&xp, u) - f(&xm, u)) / (2.0 * h)));
    }
    for j in 0..NU {
        let h = 1e-6 * u[j].abs().max(1.0);
        let (mut up, mut um) = (*u, *u);
        up[j] += h;
        um[j] -= h;
        b_c.set_column(j, &((f(x, &up) - f(x, &um)) / (2.0 * h)));
    }
}

/// The standing posture with the lowest foot at the ground, small velocities and torques.
fn stand_point(robot: &Robot) -> (SVector<f64, NX>, SVector<f64, NU>) {
    let mut x = SVector::<f64, NX>::zeros();
    for leg in 0..4 {
        let s = if leg < 2 { FRONT_STAND } else { HIND_STAND };
        for k in 0..3 {
            x[Q + 3 * leg + k] = s[k];
        }
    }
    let lowest = foot_positions(robot, &x)
        .expect("HyQ feet")
        .iter()
        .map(|p| p[2])
        .fold(f64::INFINITY, f64::min);
    x[5] = -lowest;
    for i in 18..NX {
        x[i] = 0.1 * ((i as f64) * 0.9).sin();
    }
    let u = SVector::<f64, NU>::from_fn(|i, _| 20.0 * ((i as f64) * 1.7).cos());
    (x, u)
}

fn benches(c: &mut Criterion) {
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let robot = gnms::codegen::shipped::robot(&models, "hyq").expect("models/hyq.toml");
    let (x, u) = stand_point(&robot);
    let runtime = RuntimeRnea {
        ws: Mutex::new(robot.jacobian_workspace::<f64>()),
        robot: robot.clone(),
    };
    let gen = hyq::HyqModel;

    let mut g = c.benchmark_group("hyq/f");
    g.bench_function("generated", |b| {
        b.iter(|| gen.f(black_box(&x), black_box(&u)))
    });
    g.bench_function("generated_portable", |b| {
        b.iter(|| {
            let mut xdot = [0.0; NX];
            hyq::f_plain(&black_box(x).data.0[0], &black_box(u).data.0[0], &mut xdot);
            xdot
        })
    });
    g.bench_function("generic_f64", |b| {
        b.iter(|| runtime.f(black_box(&x), black_box(&u)))
    });
    g.finish();

    let mut g = c.benchmark_group("hyq/jac");
    let (mut a, mut bm) = (SMatrix::zeros(), SMatrix::zeros());
    g.bench_function("generated", |b| {
        b.iter(|| gen.f_jac(black_box(&x), black_box(&u), &mut a, &mut bm))
    });
    g.bench_function("generated_portable", |b| {
        b.iter(|| {
            let mut xdot = [0.0; NX];
            hyq::f_jac_plain(
                &black_box(x).data.0[0],
                &black_box(u).data.0[0],
                &mut xdot,
                &mut a.data.0,
                &mut bm.data.0,
            );
            xdot
        })
    });
    // Four states per iteration (divide by 4): the solver's blocks of stages, in the lanes of the
    // emitted lane instance.
    let (xs, us) = ([x; 4], [u; 4]);
    let (mut a4, mut b4) = ([SMatrix::zeros(); 4], [SMatrix::zeros(); 4]);
    let mut f4 = [SVector::zeros(); 4];
    g.bench_function("generated_block_of_4", |b| {
        b.iter(|| gen.f_jac_block(black_box(&xs), black_box(&us), &mut f4, &mut a4, &mut b4))
    });
    g.bench_function("runtime_dual_rnea", |b| {
        b.iter(|| runtime.f_jac(black_box(&x), black_box(&u), &mut a, &mut bm))
    });
    g.bench_function("finite_diff", |b| {
        b.iter(|| finite_diff(&robot, black_box(&x), black_box(&u), &mut a, &mut bm))
    });
    g.finish();

    let mut g = c.benchmark_group("hyq/step");
    for (name, scheme) in [("rk4", Scheme::Rk4), ("euler", Scheme::Euler)] {
        let settings = IntegratorSettings {
            scheme,
            ..IntegratorSettings::rk4(0.004)
        };
        let step = Integrated::new(gen, settings).expect("dt > 0");
        let (mut a, mut bm) = (SMatrix::zeros(), SMatrix::zeros());
        g.bench_function(format!("{name}_sensitivities"), |b| {
            b.iter(|| {
                step.step_with_sensitivities(0, black_box(&x), black_box(&u), &mut a, &mut bm)
            })
        });
        g.bench_function(name, |b| {
            b.iter(|| step.step(0, black_box(&x), black_box(&u)))
        });
    }
    // Fig. 7's linearisation of one interval: one f_jac and the elimination of I - dt A_c.
    let settings = IntegratorSettings {
        sensitivity: Sensitivity::BackwardEulerApprox,
        ..IntegratorSettings::rk4(0.004)
    };
    let step = Integrated::new(gen, settings).expect("dt > 0");
    g.bench_function("backward_euler_sensitivities", |b| {
        b.iter(|| step.sensitivities(0, black_box(&x), black_box(&u), &mut a, &mut bm))
    });
    g.finish();
}

criterion_group! {
    name = hyq_benches;
    config = Criterion::default()
        .sample_size(30)
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(2));
    targets = benches
}
criterion_main!(hyq_benches);
