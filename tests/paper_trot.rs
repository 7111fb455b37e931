//! The HyQ trot problem (src/paper/trot.rs): the stand is a steady state, the initial guess is
//! dynamically consistent, the gait reference alternates diagonal pairs, and the default RK4
//! sub-steps per 1 ms interval are accurate for a motion that breaks and makes contact.

use gnms::generated::hyq::HyqModel;
use gnms::paper::trot::{self, TrotConfig, NX, Q};
use gnms::solver::{ContinuousModel, DiscreteDynamics, Integrated, IntegratorSettings, Scheme};
use nalgebra::SVector;

#[test]
fn settled_stand_is_steady_and_the_guess_dynamically_consistent() {
    let robot = trot::robot().unwrap();
    let cfg = TrotConfig {
        duration: 0.1,
        ..TrotConfig::default()
    };
    let t = trot::trot(&robot, HyqModel, cfg).unwrap();
    let x0 = t.stand.x;
    let vmax = x0.rows(18, NX - 18).amax();
    assert!(vmax < 1e-3, "velocities after settling: {vmax}");
    // The feet carry the robot just above the ground (the springs act from z = -0.02).
    for f in trot::foot_positions(&robot, &x0).unwrap() {
        assert!(f[2] > -0.02 && f[2] < 0.03, "foot height {}", f[2]);
    }
    // Standing still: the rollout barely moves.
    assert!((t.guess.x.last().unwrap() - x0).amax() < 1e-3);
    // Dynamically consistent: the discrete dynamics map every guess state to the next.
    assert_eq!(t.guess.x[0], t.problem.x0);
    for n in 0..t.problem.stages {
        let xn = t.problem.dynamics.step(n, &t.guess.x[n], &t.guess.u[n]);
        assert_eq!(xn, t.guess.x[n + 1], "stage {n}");
    }
}

#[test]
fn gait_reference_alternates_diagonal_pairs() {
    let d = 2.5;
    let mut seen_a = false;
    let mut seen_b = false;
    for k in 0..=2500 {
        let t = k as f64 * 1e-3;
        let s = trot::swing_activation(t, d);
        // Diagonal pairs move together: (LF, RH) and (RF, LH).
        assert_eq!(s[0], s[3]);
        assert_eq!(s[1], s[2]);
        // Never both pairs in the air.
        assert!(s[0] == 0.0 || s[1] == 0.0, "t = {t}");
        seen_a |= s[0] > 0.99;
        seen_b |= s[1] > 0.99;
        if t < trot::STAND_TIME || t > d - trot::STAND_TIME {
            assert_eq!(s, [0.0; 4], "standing at t = {t}");
        }
    }
    assert!(seen_a && seen_b);
    // The reference lifts a swinging front foot by flexing hip and knee.
    let stand: Vec<f64> = (0..12).map(|i| i as f64).collect();
    let q = trot::joint_reference(&stand, trot::STAND_TIME + 0.5 * trot::SWING_TIME, d);
    assert!((q[1] - stand[1] - trot::LIFT_HFE).abs() < 1e-12);
    assert!((q[2] - stand[2] - trot::LIFT_KFE).abs() < 1e-12);
    assert_eq!(q[4], stand[4]);
}

/// The discretisation of the experiments (two RK4 sub-steps per 1 ms) against eight sub-steps on a motion
/// that lifts two feet and puts them down again (PD law towards the lift posture for 0.1 s, then back).
#[test]
fn default_rk4_substeps_are_accurate_through_contact_changes() {
    let robot = trot::robot().unwrap();
    let stand = trot::settle(&robot, &HyqModel, 1e-3, 1).unwrap();
    let stand_q: Vec<f64> = stand.x.rows(Q, 12).iter().copied().collect();
    let mk = |substeps| {
        Integrated::new(
            HyqModel,
            IntegratorSettings {
                scheme: Scheme::Rk4,
                substeps,
                ..IntegratorSettings::rk4(1e-3)
            },
        )
        .unwrap()
    };
    let (coarse, fine) = (mk(TrotConfig::default().substeps), mk(8));
    let (mut xc, mut xf) = (stand.x, stand.x);
    let mut lift = 0.0f64;
    let feet0 = trot::foot_positions(&robot, &stand.x).unwrap();
    for n in 0..200 {
        // Swing LF and RH for the first 100 ms.
        let t = if n < 100 {
            trot::STAND_TIME + 0.5 * trot::SWING_TIME
        } else {
            0.0
        };
        let q_ref = trot::joint_reference(&stand_q, t, 2.5);
        let mut target = stand.x;
        target.rows_mut(Q, 12).copy_from_slice(&q_ref);
        let law = |x: &SVector<f64, NX>| stand.u + stand.gain * (x - target);
        xc = coarse.step(n, &xc, &law(&xc));
        xf = fine.step(n, &xf, &law(&xf));
        let feet = trot::foot_positions(&robot, &xf).unwrap();
        lift = lift.max(feet[0][2] - feet0[0][2]);
    }
    assert!(lift > 0.02, "the LF foot should leave the ground: {lift}");
    let pos_err = (xc.rows(0, 18) - xf.rows(0, 18)).amax();
    let vel_err = (xc.rows(18, 18) - xf.rows(18, 18)).amax();
    assert!(pos_err < 1e-4, "position error {pos_err}");
    assert!(vel_err < 1e-2, "velocity error {vel_err}");
    assert!(HyqModel.f(&xc, &stand.u).iter().all(|v| v.is_finite()));
}
