//! The Jacobians traced through num-dual duals over the tracer equal num-dual's run-time Jacobians,
//! for every seeding, on the shipped models and on a dense synthetic one.

use gnms_codegen::derive::{trace_f, trace_f_jac, Layout};
use gnms_codegen::models::{CartPole, ScalarSystem, Synthetic};
use gnms_codegen::{GenericModel, Seeding};

/// Run-time reference: f on `f64` and the columns of [A_c | B_c] from one `Dual64` pass per input
/// (num-dual's dynamic-size duals are not `Copy`, so not a `Scalar`).
fn runtime<M: GenericModel>(m: &M, z: &[f64]) -> (Vec<f64>, Vec<Vec<f64>>) {
    let nx = m.nx();
    let n = z.len();
    let mut fx = vec![0.0; nx];
    m.eval(&z[..nx], &z[nx..], &mut fx);
    let mut cols = Vec::with_capacity(n);
    for j in 0..n {
        let d: Vec<num_dual::Dual64> = z
            .iter()
            .enumerate()
            .map(|(i, &v)| num_dual::Dual64::new(v, if i == j { 1.0 } else { 0.0 }))
            .collect();
        let mut out = vec![num_dual::Dual64::from_re(0.0); nx];
        m.eval(&d[..nx], &d[nx..], &mut out);
        cols.push(out.iter().map(|o| o.eps).collect());
    }
    (fx, cols)
}

fn check<M: GenericModel>(m: &M, points: &[Vec<f64>]) {
    let layout = Layout {
        nx: m.nx(),
        nu: m.nu(),
    };
    let f_graph = trace_f(m, &m.trace_point()).unwrap();
    for seeding in [Seeding::Columns, Seeding::Chunks8, Seeding::Chunks16] {
        let g = trace_f_jac(m, &m.trace_point(), seeding).unwrap();
        assert_eq!(g.outputs().len(), layout.len());
        for z in points {
            let (f, cols) = runtime(m, z);
            let traced = g.eval(z).unwrap();
            assert_eq!(f_graph.eval(z).unwrap(), f, "f of {}", m.name());
            for (i, fi) in f.iter().enumerate() {
                assert!((traced[i] - fi).abs() <= 1e-12 * fi.abs().max(1.0));
            }
            for (j, col) in cols.iter().enumerate() {
                for (i, d) in col.iter().enumerate() {
                    let t = traced[layout.nx + j * layout.nx + i];
                    assert!(
                        (t - d).abs() <= 1e-12 * d.abs().max(1.0),
                        "{} {seeding:?}: d f_{i}/d z_{j}: traced {t}, run time {d}",
                        m.name()
                    );
                }
            }
        }
    }
}

fn points(n: usize, count: usize) -> Vec<Vec<f64>> {
    (0..count)
        .map(|k| {
            (0..n)
                .map(|i| ((k * 7 + i * 3) % 11) as f64 / 5.0 - 1.0)
                .collect()
        })
        .collect()
}

#[test]
fn scalar_system_jacobian_matches_run_time_duals() {
    check(&ScalarSystem, &points(2, 5));
}

#[test]
fn cartpole_jacobian_matches_run_time_duals() {
    check(&CartPole::default(), &points(5, 8));
}

#[test]
fn dense_synthetic_jacobian_matches_run_time_duals() {
    let m = Synthetic {
        nx: 6,
        nu: 3,
        layers: 2,
    };
    check(&m, &points(9, 3));
}

#[test]
fn cartpole_structural_zeros_are_constant_outputs() {
    let m = CartPole::default();
    let g = trace_f_jac(&m, &m.trace_point(), Seeding::Chunks8).unwrap();
    let layout = Layout { nx: 4, nu: 1 };
    // d p'/d theta, d p'/d p are structurally zero; d p'/d p' is the constant 1.
    assert!(!g.output_depends_on_input(layout.a().start + 4));
    assert!(!g.output_depends_on_input(layout.a().start));
    assert_eq!(g.eval(&[0.3; 5]).unwrap()[layout.a().start + 2 * 4], 1.0);
    // d theta''/d theta depends on the state.
    assert!(g.output_depends_on_input(layout.a().start + 4 + 3));
}

/// x' = x^2 u with its Jacobians supplied by the model: the generator traces them verbatim.
struct OwnJacobians;
impl GenericModel for OwnJacobians {
    fn name(&self) -> &str {
        "own"
    }
    fn nx(&self) -> usize {
        1
    }
    fn nu(&self) -> usize {
        1
    }
    fn eval<T: gnms_codegen::Scalar>(&self, x: &[T], u: &[T], xdot: &mut [T]) {
        xdot[0] = x[0] * x[0] * u[0];
    }
    fn eval_jacobians<T: gnms_codegen::Scalar>(
        &self,
        x: &[T],
        u: &[T],
        xdot: &mut [T],
        a_c: &mut [T],
        b_c: &mut [T],
    ) -> bool {
        let x2 = x[0] * x[0];
        xdot[0] = x2 * u[0];
        a_c[0] = x[0] * u[0] * 2.0;
        b_c[0] = x2;
        true
    }
}

#[test]
fn a_models_own_jacobian_route_is_traced_instead_of_duals() {
    check(&OwnJacobians, &points(2, 4));
    let g = trace_f_jac(&OwnJacobians, &[0.5, 0.5], Seeding::Chunks8).unwrap();
    let pruned = g.pruned(&[0, 1, 2]);
    // x*x, x2*u, x*u, *2: the supplied formulas, shared x*x, nothing from a dual pass.
    assert_eq!(pruned.op_count(), 4);
}
