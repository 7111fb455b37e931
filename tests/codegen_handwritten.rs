//! The hand-written cart-pole (the benchmark baseline) agrees with the generated one: the hand
//! derivation of its Jacobians is checked against code derived by the tracer.

use gnms::generated::cartpole::CartpoleModel;
use gnms::handwritten::cartpole::CartPole;
use gnms::solver::ContinuousModel;
use nalgebra::{SMatrix, SVector};

#[test]
fn handwritten_cartpole_matches_generated() {
    let hand = CartPole::default();
    for k in 0..30 {
        let t = k as f64;
        let x = SVector::from([
            (0.3 * t).sin() * 2.0,
            t * 0.21 - 3.0,
            (0.7 * t).cos() * 3.0,
            1.3 * (0.5 * t).sin(),
        ]);
        let u = SVector::from([(0.9 * t).cos() * 5.0]);
        let (mut a1, mut b1) = (SMatrix::<f64, 4, 4>::zeros(), SMatrix::<f64, 4, 1>::zeros());
        let (mut a2, mut b2) = (SMatrix::<f64, 4, 4>::zeros(), SMatrix::<f64, 4, 1>::zeros());
        let f1 = hand.f_jac(&x, &u, &mut a1, &mut b1);
        let f2 = CartpoleModel.f_jac(&x, &u, &mut a2, &mut b2);
        approx::assert_relative_eq!(f1, f2, epsilon = 1e-12, max_relative = 1e-12);
        approx::assert_relative_eq!(hand.f(&x, &u), f2, epsilon = 1e-12, max_relative = 1e-12);
        approx::assert_relative_eq!(a1, a2, epsilon = 1e-12, max_relative = 1e-12);
        approx::assert_relative_eq!(b1, b2, epsilon = 1e-12, max_relative = 1e-12);
    }
}
