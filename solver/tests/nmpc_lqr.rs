//! On a linear-quadratic problem the NMPC feedback is the LQR policy: the gains of the textbook
//! Riccati recursion (computed here independently with dense inverses), the feedforward of the
//! optimal trajectory from the measured state, for any measurement and after shifts.

use gnms_solver::{
    DiscreteDynamics, InitialGuess, Nmpc, NmpcSettings, Problem, QuadraticTrackingCost, Stationary,
    Variant,
};
use nalgebra::{SMatrix, SVector};

const N: usize = 20;
type A = SMatrix<f64, 3, 3>;
type B = SMatrix<f64, 3, 2>;

/// x+ = A x + B u, exactly.
struct Linear {
    a: A,
    b: B,
}

impl DiscreteDynamics<3, 2> for Linear {
    fn step(&self, _n: usize, x: &SVector<f64, 3>, u: &SVector<f64, 2>) -> SVector<f64, 3> {
        self.a * x + self.b * u
    }
    fn step_with_sensitivities(
        &self,
        n: usize,
        x: &SVector<f64, 3>,
        u: &SVector<f64, 2>,
        a: &mut A,
        b: &mut B,
    ) -> SVector<f64, 3> {
        *a = self.a;
        *b = self.b;
        self.step(n, x, u)
    }
}

fn system() -> (A, B, A, SMatrix<f64, 2, 2>, A) {
    // An unstable system (eigenvalue 1.2) so that the gains matter.
    let a = A::new(1.2, 0.1, 0.0, 0.0, 0.9, 0.3, 0.1, 0.0, 1.0);
    let b = B::new(1.0, 0.0, 0.2, 1.0, 0.0, 0.5);
    let q = A::from_diagonal(&SVector::from([2.0, 1.0, 0.5]));
    let r = SMatrix::<f64, 2, 2>::new(0.3, 0.05, 0.05, 0.2);
    let qf = A::identity() * 10.0;
    (a, b, q, r, qf)
}

/// Finite-horizon LQR: P_N = Q_N, K_n = (R + B'P B)^{-1} B'P A, P = Q + A'P (A - B K); u = -K x.
fn lqr_gains() -> Vec<SMatrix<f64, 2, 3>> {
    let (a, b, q, r, qf) = system();
    let mut p = qf;
    let mut k = vec![SMatrix::<f64, 2, 3>::zeros(); N];
    for n in (0..N).rev() {
        let h = r + b.transpose() * p * b;
        let kn = h.try_inverse().unwrap() * b.transpose() * p * a;
        p = q + a.transpose() * p * (a - b * kn);
        k[n] = kn;
    }
    k
}

#[test]
fn nmpc_feedback_equals_the_lqr_policy() {
    let (a, b, q, r, qf) = system();
    let cost = QuadraticTrackingCost::time_invariant(
        N,
        1.0,
        SVector::zeros(),
        SVector::zeros(),
        q,
        r,
        SVector::zeros(),
        qf,
    )
    .unwrap();
    let k = lqr_gains();
    for variant in [
        Variant::ilqr(),
        Variant::gnms(),
        Variant::gnms_m(4),
        Variant::ilqr_gnms(4),
    ] {
        for threads in [1, 2] {
            let problem = Problem {
                dynamics: Linear { a, b },
                cost: Stationary(cost.clone()),
                x0: SVector::zeros(),
                stages: N,
            };
            let mut mpc = Nmpc::new(
                problem,
                NmpcSettings {
                    variant,
                    iterations_per_cycle: 1,
                    step: 1.0,
                    threads,
                },
            )
            .unwrap();
            // A guess far from the optimum, not dynamically consistent.
            mpc.warm_start(&InitialGuess {
                x: (0..=N)
                    .map(|i| SVector::from([1.0, -2.0, 0.5 * i as f64]))
                    .collect(),
                u: vec![SVector::from([3.0, -1.0]); N],
                feedback: None,
            })
            .unwrap();
            let measurements = [[1.0, -0.5, 0.3], [0.4, 0.8, -1.1], [-2.0, 0.1, 0.7]];
            for (cycle, xm) in measurements.iter().enumerate() {
                let xm = SVector::from(*xm);
                mpc.shift(if cycle == 0 { 0 } else { 3 }).unwrap();
                mpc.prepare().unwrap();
                let p = mpc.feedback(&xm).unwrap();
                let what = format!("{variant} threads={threads} cycle {cycle}");
                // The optimal trajectory from xm under u = -K x.
                let mut x = xm;
                for (n, kn) in k.iter().enumerate() {
                    let scale = kn.norm().max(1.0);
                    assert!(
                        (p.gain[n] + kn).norm() < 1e-9 * scale,
                        "{what}: gain {n}: {} vs {}",
                        p.gain[n],
                        -kn
                    );
                    let u = -kn * x;
                    assert!(
                        (p.x_ref[n] - x).norm() < 1e-9 * (1.0 + x.norm()),
                        "{what}: x_ref {n}"
                    );
                    assert!(
                        (p.u_ff[n] - u).norm() < 1e-9 * (1.0 + u.norm()),
                        "{what}: u_ff {n}"
                    );
                    // The policy applied to the optimal state gives the optimal control.
                    assert!((p.control(n, &x) - u).norm() < 1e-9 * (1.0 + u.norm()));
                    x = a * x + b * u;
                }
                assert!((p.x_ref[N] - x).norm() < 1e-9 * (1.0 + x.norm()));
            }
        }
    }
}
