//! Generated code against the alternatives, for each shipped model: f, the continuous Jacobians, and the
//! discrete sensitivity step (one RK4 interval with exact A_n, B_n, dt = 0.01 s), each
//!
//! - `generated`: the emitted code (`gnms_generated`);
//! - `handwritten`: the model written by hand with hand-derived Jacobians (`gnms::handwritten`);
//! - `num_dual`: the generic model on num-dual at run time (`DualSVec64<NX + NU>` through
//!   `num_dual::jacobian`; for f, the generic code on `f64`);
//! - `finite_diff`: central differences of the generic `f64` model (2 (NX + NU) evaluations).
//!
//! `cargo bench --bench codegen`; the README's table is one run of this.

use criterion::{criterion_group, criterion_main, Criterion};
use gnms::codegen::models::{CartPole, ScalarSystem};
use gnms::codegen::GenericModel;
use gnms::generated::{cartpole, scalar};
use gnms::handwritten;
use gnms::solver::{ContinuousModel, DiscreteDynamics, Integrated, IntegratorSettings};
use nalgebra::{SMatrix, SVector};
use num_dual::{jacobian, DualSVec64};
use std::hint::black_box;
use std::time::Duration;

/// The generic model with run-time num-dual Jacobians (`N` = NX + NU).
struct RuntimeDual<M, const N: usize>(M);

impl<M: GenericModel + Sync, const NX: usize, const NU: usize, const N: usize>
    ContinuousModel<NX, NU> for RuntimeDual<M, N>
{
    fn f(&self, x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> SVector<f64, NX> {
        let mut xdot = SVector::<f64, NX>::zeros();
        self.0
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
        let z = SVector::<f64, N>::from_fn(|i, _| if i < NX { x[i] } else { u[i - NX] });
        let (f, j) = jacobian(
            |z: SVector<DualSVec64<N>, N>| {
                let mut xdot = SVector::<DualSVec64<N>, NX>::from_element(DualSVec64::from_re(0.0));
                self.0.eval(
                    &z.as_slice()[..NX],
                    &z.as_slice()[NX..],
                    xdot.as_mut_slice(),
                );
                xdot
            },
            &z,
        );
        a_c.copy_from(&j.fixed_columns::<NX>(0));
        b_c.copy_from(&j.fixed_columns::<NU>(NX));
        f
    }
}

/// The generic model with central-difference Jacobians, h = 1e-6 max(1, |z|).
struct FiniteDiff<M>(M);

impl<M: GenericModel + Sync, const NX: usize, const NU: usize> ContinuousModel<NX, NU>
    for FiniteDiff<M>
{
    fn f(&self, x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> SVector<f64, NX> {
        let mut xdot = SVector::<f64, NX>::zeros();
        self.0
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
        for j in 0..NX {
            let h = 1e-6 * x[j].abs().max(1.0);
            let (mut xp, mut xm) = (*x, *x);
            xp[j] += h;
            xm[j] -= h;
            let d = (self.f(&xp, u) - self.f(&xm, u)) / (2.0 * h);
            a_c.set_column(j, &d);
        }
        for j in 0..NU {
            let h = 1e-6 * u[j].abs().max(1.0);
            let (mut up, mut um) = (*u, *u);
            up[j] += h;
            um[j] -= h;
            let d = (self.f(x, &up) - self.f(x, &um)) / (2.0 * h);
            b_c.set_column(j, &d);
        }
        self.f(x, u)
    }
}

/// One criterion group per kind (f, jac, step) with one benchmark per implementation. A macro rather
/// than `dyn`, so that every implementation is called statically, as the solver calls it.
macro_rules! bench_model {
    ($c:expr, $name:expr, $x:expr, $u:expr, [$(($label:expr, $m:expr)),+ $(,)?]) => {{
        let (x, u) = ($x, $u);
        let mut g = $c.benchmark_group(format!("{}/f", $name));
        $(
            if $label != "finite_diff" {
                let label = if $label == "num_dual" { "generic_f64" } else { $label };
                g.bench_function(label, |b| b.iter(|| $m.f(black_box(&x), black_box(&u))));
            }
        )+
        g.finish();
        let mut g = $c.benchmark_group(format!("{}/jac", $name));
        $(
            let (mut a, mut bm) = (SMatrix::zeros(), SMatrix::zeros());
            g.bench_function($label, |b| {
                b.iter(|| $m.f_jac(black_box(&x), black_box(&u), &mut a, &mut bm))
            });
        )+
        g.finish();
        let mut g = $c.benchmark_group(format!("{}/step", $name));
        $(
            let step = Integrated::new($m, IntegratorSettings::rk4(0.01)).expect("dt > 0");
            let (mut a, mut bm) = (SMatrix::zeros(), SMatrix::zeros());
            g.bench_function($label, |b| {
                b.iter(|| step.step_with_sensitivities(0, black_box(&x), black_box(&u), &mut a, &mut bm))
            });
        )+
        g.finish();
    }};
}

fn benches(c: &mut Criterion) {
    bench_model!(
        c,
        "scalar",
        SVector::<f64, 1>::from([1.5]),
        SVector::<f64, 1>::from([-0.3]),
        [
            ("generated", scalar::ScalarModel),
            ("handwritten", handwritten::scalar::Scalar),
            ("num_dual", RuntimeDual::<_, 2>(ScalarSystem)),
            ("finite_diff", FiniteDiff(ScalarSystem)),
        ]
    );
    bench_model!(
        c,
        "cartpole",
        SVector::<f64, 4>::from([0.2, 2.5, -0.4, 1.1]),
        SVector::<f64, 1>::from([0.7]),
        [
            ("generated", cartpole::CartpoleModel),
            ("handwritten", handwritten::cartpole::CartPole::default()),
            ("num_dual", RuntimeDual::<_, 5>(CartPole::default())),
            ("finite_diff", FiniteDiff(CartPole::default())),
        ]
    );
}

criterion_group! {
    name = codegen;
    config = Criterion::default()
        .sample_size(30)
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(1));
    targets = benches
}
criterion_main!(codegen);
