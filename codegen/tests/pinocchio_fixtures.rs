//! gnms's rigid-body algorithms against Pinocchio, an independent implementation.
//!
//! For each shipped model the fixture (`tests/fixtures/pinocchio/*.json`, written by
//! `tools/reference/pinocchio_fixtures.py` with Pinocchio from PyPI) holds seeded random states
//! with Pinocchio's RNEA torques, CRBA mass matrix, ABA accelerations and the world position and
//! velocity (linear and angular) and rotation of named frames. We load the same URDF from `models/`, evaluate the same states and
//! demand agreement to a relative 1e-9 (see `TOL`). The joint order must be Pinocchio's, which
//! the fixture records by name.

mod pinocchio_common;

use gnms_codegen::rbd::{aba, crba, forward_kinematics, rnea, Data, Model, Root};
use pinocchio_common::{assert_close, flatten, load, repo_root, Fixture, TOL};

fn model_for(fx: &Fixture) -> Model {
    let root = match fx.root.as_str() {
        "fixed" => Root::Fixed,
        "free_flyer" => Root::Floating,
        other => panic!("fixture root {other}"),
    };
    let path = repo_root().join(&fx.urdf);
    Model::from_urdf_file(&path, root)
        .unwrap_or_else(|e| panic!("cannot build {}: {e}", path.display()))
}

/// Compares every quantity of every case of fixture `name`.
fn check_fixture(name: &str) {
    let fx = load(name);
    let model = model_for(&fx);
    let names: Vec<&str> = model.joint_names();
    assert_eq!(
        names, fx.joint_names,
        "{name}: joint order differs from Pinocchio's"
    );
    assert_eq!(fx.gravity, [0.0, 0.0, -9.81], "{name}: fixture gravity");
    let mut data = Data::<f64>::new(&model);
    let frame_ids: Vec<_> = fx
        .frame_names
        .iter()
        .map(|f| model.frame_id(f).unwrap_or_else(|e| panic!("{name}: {e}")))
        .collect();
    for (k, case) in fx.cases.iter().enumerate() {
        assert_eq!(case.q.len(), fx.nq, "{name} case {k}: fixture nq");
        assert_eq!(case.v.len(), fx.nv, "{name} case {k}: fixture nv");
        let what = |s: &str| format!("{name} case {k}: {s}");

        let tau = rnea(&model, &mut data, &case.q, &case.v, &case.a)
            .expect("rnea")
            .to_vec();
        assert_close(&what("RNEA"), &tau, &case.rnea, TOL);

        let m = crba(&model, &mut data, &case.q).expect("crba").to_vec();
        assert_close(&what("CRBA"), &m, &flatten(&case.mass_matrix), TOL);

        let ddq = aba(&model, &mut data, &case.q, &case.v, &case.tau)
            .expect("aba")
            .to_vec();
        assert_close(&what("ABA"), &ddq, &case.aba, TOL);

        forward_kinematics(&model, &mut data, &case.q, &case.v).expect("forward kinematics");
        for (frame, &id) in fx.frame_names.iter().zip(&frame_ids) {
            let want = &case.frames[frame];
            let p = data.frame_position(&model, id);
            assert_close(&what(&format!("{frame} position")), &p, &want.position, TOL);
            let w = data.frame_linear_velocity(&model, id);
            assert_close(
                &what(&format!("{frame} linear velocity")),
                &w,
                &want.linear_velocity,
                TOL,
            );
            let rot: Vec<f64> = data
                .frame_placement(&model, id)
                .rot
                .iter()
                .flatten()
                .copied()
                .collect();
            assert_close(
                &what(&format!("{frame} rotation")),
                &rot,
                &want.rotation,
                TOL,
            );
            let omega = data.frame_angular_velocity(&model, id);
            assert_close(
                &what(&format!("{frame} angular velocity")),
                &omega,
                &want.angular_velocity,
                TOL,
            );
        }
    }
}

#[test]
fn hyq_fixed_base_matches_pinocchio() {
    check_fixture("hyq_fixed");
}

#[test]
fn hyq_free_flyer_matches_pinocchio() {
    check_fixture("hyq_free_flyer");
}

#[test]
fn arm6_matches_pinocchio() {
    check_fixture("arm6");
}

/// Prismatic and continuous joints (Pinocchio's (cos, sin) configuration of the pole is given
/// to us as the angle).
#[test]
fn cartpole_matches_pinocchio() {
    check_fixture("cartpole");
}

#[test]
fn double_pendulum_matches_pinocchio() {
    check_fixture("double_pendulum");
}
