//! The shipped robots are solver models of the paper's sizes, and their two entry points agree.
//! (Their values are checked against the generic rigid-body code by `gnms check-derivatives`, see
//! `tests/codegen_robots_check_derivatives.rs`: this crate cannot depend on the generator.)

use gnms_generated::{arm6, double_pendulum, hyq};
use gnms_solver::{ContinuousModel, DiscreteDynamics, RateRows};

/// Compiles only if `M` is a continuous model with these dimensions.
fn continuous<M: ContinuousModel<NX, NU>, const NX: usize, const NU: usize>(_: &M) {}

#[test]
fn robots_implement_the_solver_interfaces_with_their_dimensions() {
    const _: () = assert!(hyq::NX == 36 && hyq::NU == 12);
    const _: () = assert!(arm6::NX == 12 && arm6::NU == 6);
    const _: () = assert!(double_pendulum::NX == 4 && double_pendulum::NU == 2);
    continuous::<_, 36, 12>(&hyq::HyqModel);
    continuous::<_, 12, 6>(&arm6::Arm6Model);
    continuous::<_, 4, 2>(&double_pendulum::DoublePendulumModel);
    let step: &dyn DiscreteDynamics<36, 12> = &hyq::discrete(0.004).unwrap();
    // Trunk 0.75 m up, feet at the ground. (At x = 0 they are 0.6 m under it, the accelerations
    // reach 1e35 and whether an RK4 step overflows there is down to the last bits.)
    let mut x = nalgebra::SVector::<f64, 36>::zeros();
    x[5] = 0.75;
    let u = nalgebra::SVector::<f64, 12>::zeros();
    assert!(step.step(0, &x, &u).iter().all(|v| v.is_finite()));
}

/// `f_jac`'s f and `f` are both traced through the inverse-dynamics route (RNEA, mass matrix, LTL
/// solve); whatever the route, they must agree to rounding (`generated/tests/fma.rs` checks them bit
/// for bit).
#[test]
fn hyq_f_jac_returns_the_same_f() {
    let mut x = [0.0; 36];
    let mut u = [0.0; 12];
    for (i, v) in x.iter_mut().enumerate() {
        *v = 0.2 * ((i as f64) * 0.7).sin();
    }
    x[5] = 0.75; // trunk height: feet near the ground, so the contact terms are active
    for (i, v) in u.iter_mut().enumerate() {
        *v = 10.0 * ((i as f64) * 1.3).cos();
    }
    let (mut f1, mut f2) = ([0.0; 36], [0.0; 36]);
    let mut a = [[0.0; 36]; 36];
    let mut b = [[0.0; 36]; 12];
    hyq::f(&x, &u, &mut f1);
    hyq::f_jac(&x, &u, &mut f2, &mut a, &mut b);
    let scale = f1.iter().fold(1.0f64, |m, v| m.max(v.abs()));
    for i in 0..36 {
        assert!(
            (f1[i] - f2[i]).abs() <= 1e-12 * scale,
            "{i}: {} vs {}",
            f1[i],
            f2[i]
        );
    }
    // The point is not trivial: the trunk and the joints accelerate.
    assert!(f1[18..].iter().any(|v| v.abs() > 0.1), "{f1:?}");
}

/// Each robot's joint angles have their velocities as rates, which the generator reads off the
/// traced graph (`ContinuousModel::RATE_ROWS`): HyQ's 12 after its 6 base coordinates, with the
/// joint velocities after the base's 6; the arm's and the pendulum's all. And they hold in A_c at
/// a state where it is dense elsewhere, so the backward-Euler elimination takes the reduced system.
#[test]
fn robots_declare_their_joint_rate_rows_and_they_hold() {
    fn holds<M: ContinuousModel<NX, NU>, const NX: usize, const NU: usize>(m: &M) -> bool {
        let x = nalgebra::SVector::<f64, NX>::from_fn(|i, _| 0.3 * (i as f64 * 0.7).sin() + 0.1);
        let u = nalgebra::SVector::<f64, NU>::from_fn(|i, _| (i as f64 * 1.3).cos());
        let (mut a, mut b) = (nalgebra::SMatrix::zeros(), nalgebra::SMatrix::zeros());
        m.f_jac(&x, &u, &mut a, &mut b);
        M::RATE_ROWS.hold(&a)
    }
    let rates = |first, count, source| RateRows {
        first,
        count,
        source,
    };
    assert_eq!(hyq::HyqModel::RATE_ROWS, rates(6, 12, 24));
    assert_eq!(arm6::Arm6Model::RATE_ROWS, rates(0, 6, 6));
    assert_eq!(
        double_pendulum::DoublePendulumModel::RATE_ROWS,
        rates(0, 2, 2)
    );
    assert!(holds(&hyq::HyqModel) && holds(&arm6::Arm6Model));
    assert!(holds(&double_pendulum::DoublePendulumModel));
}
