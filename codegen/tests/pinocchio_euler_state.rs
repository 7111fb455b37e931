//! HyQ's 36-state dynamics `x' = f(x, u)` (the paper's layout, `Robot` from `models/hyq.toml`)
//! against Pinocchio.
//!
//! The fixture `tests/fixtures/pinocchio/hyq_free_flyer.json` gives, per seeded case, the
//! 36-state vector (joint blocks in Pinocchio's order), the joint torques and two derivatives
//! computed from Pinocchio's free-flyer ABA: without contact, and with the soft contact law of
//! ct-notes section 3 evaluated in Python on Pinocchio's foot kinematics and applied as external
//! forces (`pin.aba(..., fext)`). The kinematic rows (Euler rates, R_WB v_B) are computed there
//! with numpy from the documented convention R_WB = Rx Ry Rz. See the docstring of
//! `tools/reference/pinocchio_fixtures.py`.
//!
//! Our side reorders the joint blocks into the model file's state order (ct's LF, RF, LH, RH),
//! evaluates `Robot::eval_with`, and reorders back.

mod pinocchio_common;

use gnms_codegen::rbd::{Model, Robot, Root, Smoothing};
use gnms_codegen::GenericModel;
use pinocchio_common::{assert_close, load, repo_root, Case, Fixture, TOL};

/// Index in the fixture's joint list of each of the robot's state joints.
fn state_permutation(robot: &Robot, fx: &Fixture) -> Vec<usize> {
    robot
        .state_joint_names()
        .iter()
        .map(|n| {
            fx.joint_names
                .iter()
                .position(|m| m == n)
                .unwrap_or_else(|| panic!("joint {n} not in the fixture"))
        })
        .collect()
}

/// Fixture layout (joint blocks in `fx.joint_names` order) to the robot's state order and back.
fn to_robot(x: &[f64], perm: &[usize]) -> Vec<f64> {
    let n = perm.len();
    let mut out = x.to_vec();
    for (s, &k) in perm.iter().enumerate() {
        out[6 + s] = x[6 + k];
        out[12 + n + s] = x[12 + n + k];
    }
    out
}

fn from_robot(x: &[f64], perm: &[usize]) -> Vec<f64> {
    let n = perm.len();
    let mut out = x.to_vec();
    for (s, &k) in perm.iter().enumerate() {
        out[6 + k] = x[6 + s];
        out[12 + n + k] = x[12 + n + s];
    }
    out
}

/// The controls: Pinocchio's joint torques `tau[6..]`, picked by the robot's actuated joints.
fn controls(robot: &Robot, fx: &Fixture, case: &Case) -> Vec<f64> {
    let names = robot.model.joint_names();
    robot
        .actuated
        .iter()
        .map(|&k| {
            let i = fx.joint_names.iter().position(|m| m == names[k]).unwrap();
            case.tau[6 + i]
        })
        .collect()
}

fn check(robot: &Robot, fx: &Fixture, with_contact: bool) {
    assert_eq!(robot.nx(), 36);
    assert_eq!(robot.nu(), 12);
    let perm = state_permutation(robot, fx);
    let mut ws = robot.workspace::<f64>();
    let mut xdot = vec![0.0; 36];
    for (k, case) in fx.cases.iter().enumerate() {
        let x = to_robot(case.euler_state.as_ref().expect("euler_state"), &perm);
        let u = controls(robot, fx, case);
        robot.eval_with(&mut ws, &x, &u, &mut xdot).expect("eval");
        let want = if with_contact {
            case.euler_state_derivative_contact.as_ref()
        } else {
            case.euler_state_derivative.as_ref()
        }
        .expect("derivative in fixture");
        let what = format!("case {k} (contact: {with_contact}): 36-state derivative");
        assert_close(&what, &from_robot(&xdot, &perm), want, TOL);
    }
}

#[test]
fn hyq_toml_contact_parameters_are_the_fixtures() {
    let fx = load("hyq_free_flyer");
    let want = fx.contact.as_ref().expect("contact in fixture");
    let robot = Robot::from_toml_file(repo_root().join("models/hyq.toml")).expect("hyq.toml");
    let p = &robot.contact.as_ref().expect("hyq.toml has contact").params;
    assert_eq!(
        (p.k, p.d, p.alpha, p.alpha_n, p.z_offset),
        (want.k, want.d, want.alpha, want.alpha_n, want.z_offset)
    );
    assert_eq!(want.smoothing, "sigmoid");
    assert_eq!(p.smoothing, Smoothing::Sigmoid);
    let mut frames = p.frames.clone();
    frames.sort();
    assert_eq!(frames, want.frames);
}

#[test]
fn hyq_36_state_dynamics_with_contact_match_pinocchio() {
    let fx = load("hyq_free_flyer");
    let robot = Robot::from_toml_file(repo_root().join("models/hyq.toml")).expect("hyq.toml");
    check(&robot, &fx, true);
}

#[test]
fn hyq_36_state_dynamics_without_contact_match_pinocchio() {
    let fx = load("hyq_free_flyer");
    let model =
        Model::from_urdf_file(repo_root().join("models/hyq.urdf"), Root::Floating).expect("urdf");
    let ct_order: Vec<String> = ["lf", "rf", "lh", "rh"]
        .iter()
        .flat_map(|leg| ["haa", "hfe", "kfe"].map(|j| format!("{leg}_{j}_joint")))
        .collect();
    let robot = Robot::new("hyq".into(), model, None, Some(&ct_order), None).expect("robot");
    check(&robot, &fx, false);
}

/// `Robot::state_to_pinocchio` maps the fixture's Euler state to the fixture's (q, v); the
/// quaternion may come out with either sign.
#[test]
fn euler_state_maps_to_pinocchio_configuration() {
    let fx = load("hyq_free_flyer");
    let robot = Robot::from_toml_file(repo_root().join("models/hyq.toml")).expect("hyq.toml");
    let perm = state_permutation(&robot, &fx);
    for (k, case) in fx.cases.iter().enumerate() {
        let x = to_robot(case.euler_state.as_ref().unwrap(), &perm);
        let (mut q, v) = robot.state_to_pinocchio(&x).expect("map");
        if q[6] * case.q[6] < 0.0 {
            q[3..7].iter_mut().for_each(|c| *c = -*c);
        }
        assert_close(&format!("case {k}: q"), &q, &case.q, TOL);
        assert_close(&format!("case {k}: v"), &v, &case.v, TOL);
    }
}
