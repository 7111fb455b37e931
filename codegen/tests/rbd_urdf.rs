//! URDF reading: supported elements, merged fixed links, joint order, the errors that name the
//! offending element, the contact model and its model-file section.

use gnms_codegen::rbd::{
    aba, crba, forward_kinematics, rnea, ContactModel, ContactParams, Data, Model, RbdError, Robot,
    RobotConfig, Root, Smoothing,
};
use gnms_codegen::GenericModel;
use std::path::PathBuf;

fn models_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models")
}

fn link(name: &str, mass: f64) -> String {
    format!(
        r#"<link name="{name}"><inertial><origin xyz="0.1 0.02 -0.03" rpy="0.1 0.2 0.3"/>
        <mass value="{mass}"/><inertia ixx="0.02" ixy="0.001" ixz="0.0" iyy="0.03" iyz="0.002" izz="0.04"/>
        </inertial><visual><geometry><mesh filename="package://x/y.dae"/></geometry></visual></link>"#
    )
}

fn joint(name: &str, kind: &str, parent: &str, child: &str) -> String {
    format!(
        r#"<joint name="{name}" type="{kind}"><origin xyz="0.1 0.2 0.3" rpy="0.3 -0.2 0.1"/>
        <parent link="{parent}"/><child link="{child}"/><axis xyz="0 1 1"/></joint>"#
    )
}

fn robot(parts: &[String]) -> String {
    format!(
        r#"<?xml version="1.0"?><robot name="t"><gazebo><plugin name="p" filename="f.so"/></gazebo>{}</robot>"#,
        parts.concat()
    )
}

#[test]
fn joint_order_is_depth_first_with_siblings_by_joint_name() {
    let text = robot(&[
        link("base", 1.0),
        link("z_child", 1.0),
        link("a_child", 1.0),
        link("a_grandchild", 1.0),
        joint("j_b", "revolute", "base", "z_child"),
        joint("j_a", "continuous", "base", "a_child"),
        joint("j_a2", "prismatic", "a_child", "a_grandchild"),
    ]);
    let m = Model::from_urdf_str(&text, Root::Fixed).unwrap();
    assert_eq!(m.joint_names(), vec!["j_a", "j_a2", "j_b"]);
    let m = Model::from_urdf_str(&text, Root::Floating).unwrap();
    assert_eq!((m.nq(), m.nv()), (10, 9));
    assert!((m.total_mass() - 4.0).abs() < 1e-12);
}

/// A link on a fixed joint is merged into its parent body: the dynamics equal those of one body
/// carrying the combined inertia, and the link stays usable as a frame.
#[test]
fn fixed_children_are_merged_and_kept_as_frames() {
    let split = robot(&[
        link("base", 1.0),
        link("arm", 2.0),
        link("tip", 0.5),
        link("arm2", 1.0),
        joint("j1", "revolute", "base", "arm"),
        joint("weld", "fixed", "arm", "tip"),
        joint("j2", "revolute", "tip", "arm2"),
    ]);
    let m = Model::from_urdf_str(&split, Root::Fixed).unwrap();
    assert_eq!(m.bodies.len(), 2);
    assert_eq!(m.joint_names(), vec!["j1", "j2"]);
    assert!((m.bodies[0].inertia.mass - 2.5).abs() < 1e-12);
    let tip = m.frame_id("tip").unwrap();
    let weld = m.frame_id("weld").unwrap();
    let mut data = Data::<f64>::new(&m);
    forward_kinematics(&m, &mut data, &[0.4, -0.3], &[1.0, 2.0]).unwrap();
    assert_eq!(data.frame_position(&m, tip), data.frame_position(&m, weld));
    // j2 hangs on the tip frame at its joint origin.
    let j2 = m.frame_id("j2").unwrap();
    let a = data.frame_placement(&m, tip).act_point(&[0.1, 0.2, 0.3]);
    let b = data.frame_position(&m, j2);
    for k in 0..3 {
        assert!((a[k] - b[k]).abs() < 1e-12, "{a:?} vs {b:?}");
    }
}

fn err_of(text: &str) -> String {
    match Model::from_urdf_str(text, Root::Fixed) {
        Ok(_) => panic!("accepted a bad URDF"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn unsupported_urdfs_are_errors_naming_the_element() {
    let base = link("base", 1.0);
    let a = link("a", 1.0);
    let b = link("b", 1.0);
    for kind in ["planar", "floating"] {
        let e = err_of(&robot(&[
            base.clone(),
            a.clone(),
            joint("jp", kind, "base", "a"),
        ]));
        assert!(e.contains("jp") && e.contains(kind), "{e}");
    }
    let e = err_of(&robot(&[
        base.clone(),
        a.clone(),
        b.clone(),
        joint("j1", "revolute", "base", "a"),
        joint("j2", "revolute", "b", "a"),
        joint("j3", "revolute", "base", "b"),
    ]));
    assert!(
        e.contains("'a'") && e.contains("j1") && e.contains("j2"),
        "{e}"
    );
    // A loop disconnected from the root: every link of it has one parent.
    let e = err_of(&robot(&[
        base.clone(),
        a.clone(),
        b.clone(),
        joint("j1", "revolute", "a", "b"),
        joint("j2", "revolute", "b", "a"),
    ]));
    assert!(e.contains("a, b") && e.contains("base"), "{e}");
    let e = err_of(&robot(&[
        base.clone(),
        r#"<link name="bare"/>"#.to_string(),
        joint("jb", "revolute", "base", "bare"),
    ]));
    assert!(
        e.contains("bare") && e.contains("jb") && e.contains("no inertial"),
        "{e}"
    );
    let e = err_of(&robot(&[
        base.clone(),
        r#"<link name="ghost"><inertial><mass value="0"/>
           <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>"#
            .to_string(),
        joint("jg", "fixed", "base", "ghost"),
    ]));
    assert!(e.contains("ghost") && e.contains("zero mass"), "{e}");
    let e = err_of(&robot(&[
        base.clone(),
        joint("jx", "revolute", "base", "nowhere"),
    ]));
    assert!(e.contains("jx") && e.contains("nowhere"), "{e}");
    // A massless link on a fixed joint is fine (a frame), a bare root is fine for a fixed base.
    let ok = robot(&[
        r#"<link name="world_link"/>"#.to_string(),
        a.clone(),
        r#"<link name="marker"/>"#.to_string(),
        joint("ja", "revolute", "world_link", "a"),
        joint("jm", "fixed", "a", "marker"),
    ]);
    Model::from_urdf_str(&ok, Root::Fixed).unwrap();
}

#[test]
fn contact_frames_must_exist_and_smoothing_must_be_branch_free() {
    let m = Model::from_urdf_file(models_dir().join("hyq.urdf"), Root::Floating).unwrap();
    let params = |frames: &[&str], smoothing| ContactParams {
        frames: frames.iter().map(|s| s.to_string()).collect(),
        k: 5000.0,
        d: 1000.0,
        alpha: 100.0,
        alpha_n: 100.0,
        z_offset: -0.02,
        smoothing,
    };
    match ContactModel::new(&m, params(&["lf_foot", "lf_toe"], Smoothing::Sigmoid)) {
        Err(RbdError::UnknownFrame(f)) => assert_eq!(f, "lf_toe"),
        other => panic!("expected UnknownFrame, got {other:?}"),
    }
    assert!(ContactModel::new(&m, params(&["lf_foot"], Smoothing::None)).is_err());
    let cfg = RobotConfig::from_toml_str(
        "[robot]\nurdf = \"x.urdf\"\n[contact]\nframes = [\"a\"]\nstiffness = 3.0\n",
    );
    assert!(cfg.is_err(), "unknown keys must be refused");
}

/// The contact force formulas of ct-notes section 3, evaluated by hand.
#[test]
fn contact_force_follows_the_ct_formulas() {
    let m = Model::from_urdf_file(models_dir().join("hyq.urdf"), Root::Floating).unwrap();
    let mk = |alpha_n: f64, smoothing| {
        ContactModel::new(
            &m,
            ContactParams {
                frames: vec!["lf_foot".into()],
                k: 5000.0,
                d: 1000.0,
                alpha: 100.0,
                alpha_n,
                z_offset: -0.02,
                smoothing,
            },
        )
        .unwrap()
    };
    let v = [0.3, -0.2, -0.5];
    for z in [-0.03, -0.01, 0.0, 0.01, 0.05] {
        let expected_s = [
            (Smoothing::Sigmoid, 1.0 / (1.0 + (100.0f64 * z).exp())),
            (Smoothing::Tanh, 0.5 * (-0.5 * 100.0 * z).tanh() + 0.5),
            (
                Smoothing::Abs,
                0.5 * (-100.0 * z) / (1.0 + (100.0 * z).abs()) + 0.5,
            ),
        ];
        for (sm, s) in expected_s {
            let f = mk(100.0, sm).force(z, &v);
            let spring = 5000.0 * (-100.0 * (z + 0.02)).exp();
            let want = [
                -1000.0 * v[0] * s,
                -1000.0 * v[1] * s,
                -1000.0 * v[2] * s + spring,
            ];
            for k in 0..3 {
                assert!(
                    (f[k] - want[k]).abs() < 1e-9 * (1.0 + want[k].abs()),
                    "{sm:?} z={z}"
                );
            }
            let f = mk(-1.0, sm).force(z, &v);
            let linear = if z + 0.02 <= 0.0 {
                -5000.0 * (z + 0.02)
            } else {
                0.0
            };
            assert!(
                (f[2] - (-1000.0 * v[2] * s + linear)).abs() < 1e-9,
                "{sm:?} z={z}"
            );
        }
    }
}

#[test]
fn model_files_in_models_load() {
    for (file, nx, nu) in [
        ("hyq.toml", 36, 12),
        ("arm6.toml", 12, 6),
        ("cartpole.toml", 4, 1),
        ("double_pendulum.toml", 4, 2),
    ] {
        let r = Robot::from_toml_file(models_dir().join(file)).unwrap();
        assert_eq!((r.nx(), r.nu()), (nx, nu), "{file}");
    }
    let hyq = Robot::from_toml_file(models_dir().join("hyq.toml")).unwrap();
    assert_eq!(hyq.name(), "hyq");
    assert_eq!(
        &hyq.state_joint_names()[3..6],
        &["rf_haa_joint", "rf_hfe_joint", "rf_kfe_joint"]
    );
}

/// The contact forces enter the dynamics as `sum_feet J_foot^T F_foot`: the generalized force of
/// each foot force is rebuilt here from foot velocities for unit generalized velocities (columns of
/// the foot Jacobian), and ABA without external forces but with that extra torque must give the
/// same accelerations as the robot's f.
#[test]
fn contact_forces_act_through_the_foot_jacobians() {
    let r = Robot::from_toml_file(models_dir().join("hyq.toml")).unwrap();
    let m = &r.model;
    let mut x = vec![0.0; 36];
    // ct order LF, RF, LH, RH: front (-0.2, 0.75, -1.5), hind (-0.2, -0.75, 1.5).
    let legs = [
        [-0.2, 0.75, -1.5],
        [-0.2, 0.75, -1.5],
        [-0.2, -0.75, 1.5],
        [-0.2, -0.75, 1.5],
    ];
    for (l, j) in legs.iter().enumerate() {
        x[6 + 3 * l..9 + 3 * l].copy_from_slice(j);
    }
    x[0..3].copy_from_slice(&[0.05, -0.03, 0.2]);
    x[5] = 0.58;
    for (i, xi) in x.iter_mut().enumerate().skip(18) {
        *xi = 0.2 * ((i as f64) * 0.9).sin();
    }
    let u: Vec<f64> = (0..12).map(|i| 5.0 * ((i as f64) * 0.4).cos()).collect();
    let mut xdot = vec![0.0; 36];
    r.eval(&x, &u, &mut xdot);

    let (q, v) = r.state_to_pinocchio(&x).unwrap();
    let cm = r.contact.as_ref().unwrap();
    let mut data = Data::<f64>::new(m);
    forward_kinematics(m, &mut data, &q, &v).unwrap();
    let forces: Vec<[f64; 3]> = cm
        .frame_ids
        .iter()
        .map(|&id| {
            let p = data.frame_position(m, id);
            let vel = data.frame_linear_velocity(m, id);
            cm.force(p[2], &vel)
        })
        .collect();
    assert!(
        forces.iter().any(|f| f[2] > 10.0),
        "no foot touches the ground: {forces:?}"
    );
    let mut tau = vec![0.0; 18];
    for (k, &j) in r.actuated.iter().enumerate() {
        tau[6 + j] = u[k];
    }
    for k in 0..18 {
        let mut e = vec![0.0; 18];
        e[k] = 1.0;
        forward_kinematics(m, &mut data, &q, &e).unwrap();
        for (f, &id) in forces.iter().zip(&cm.frame_ids) {
            let jcol = data.frame_linear_velocity(m, id);
            tau[k] += f[0] * jcol[0] + f[1] * jcol[1] + f[2] * jcol[2];
        }
    }
    let ddq = aba(m, &mut data, &q, &v, &tau).unwrap().to_vec();
    let mut want = [0.0; 18];
    want[..3].copy_from_slice(&ddq[3..6]);
    want[3..6].copy_from_slice(&ddq[0..3]);
    for (s, &j) in r.state_joints.iter().enumerate() {
        want[6 + s] = ddq[6 + j];
    }
    for i in 0..18 {
        assert!(
            (xdot[18 + i] - want[i]).abs() < 1e-8 * (1.0 + want[i].abs()),
            "acceleration {i}: {} vs {}",
            xdot[18 + i],
            want[i]
        );
    }
}

/// The third-party URDF (example-robot-data) read as it is: same tree and, to the rounding of the
/// figures our models/hyq.urdf was written from, the same mass matrix and bias forces. Needs the
/// file outside the repository; skipped (with a message) when it is absent.
#[test]
fn third_party_hyq_urdf_matches_ours_if_present() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/reference/hyq_no_sensors.urdf");
    if !path.exists() {
        println!("skipped: {} not present", path.display());
        return;
    }
    let theirs = Model::from_urdf_file(&path, Root::Floating).unwrap();
    let ours = Model::from_urdf_file(models_dir().join("hyq.urdf"), Root::Floating).unwrap();
    assert_eq!(theirs.joint_names(), ours.joint_names());
    assert!(
        (theirs.total_mass() - 86.774).abs() < 1e-3,
        "{}",
        theirs.total_mass()
    );
    let q: Vec<f64> = [0.1, -0.2, 0.6, 0.1, 0.2, -0.1]
        .iter()
        .copied()
        .chain([(1.0f64 - 0.06).sqrt()])
        .chain((0..12).map(|i| 0.3 * ((i as f64) * 0.7).sin()))
        .collect();
    let v: Vec<f64> = (0..18).map(|i| 0.5 * ((i as f64) * 1.3).cos()).collect();
    let (mut d1, mut d2) = (Data::<f64>::new(&theirs), Data::<f64>::new(&ours));
    let m1 = crba(&theirs, &mut d1, &q).unwrap().to_vec();
    let m2 = crba(&ours, &mut d2, &q).unwrap().to_vec();
    let scale = m2.iter().fold(0.0f64, |a, x| a.max(x.abs()));
    for (a, b) in m1.iter().zip(&m2) {
        assert!(
            (a - b).abs() < 2e-3 * scale,
            "mass matrices differ: {a} vs {b}"
        );
    }
    let a0 = vec![0.0; 18];
    let t1 = rnea(&theirs, &mut d1, &q, &v, &a0).unwrap().to_vec();
    let t2 = rnea(&ours, &mut d2, &q, &v, &a0).unwrap().to_vec();
    let scale = t2.iter().fold(0.0f64, |a, x| a.max(x.abs()));
    for (a, b) in t1.iter().zip(&t2) {
        assert!(
            (a - b).abs() < 2e-3 * scale,
            "bias forces differ: {a} vs {b}"
        );
    }
}

/// Edge cases: a single free body falls with gravity seen in its own frame; a robot with no moving
/// joint and a fixed root has no coordinates at all.
#[test]
fn a_single_free_body_falls_and_an_immobile_robot_has_no_coordinates() {
    let text = robot(&[link("body", 2.0)]);
    let m = Model::from_urdf_str(&text, Root::Floating).unwrap();
    assert_eq!((m.nq(), m.nv(), m.n_joints()), (7, 6, 0));
    let mut data = Data::<f64>::new(&m);
    // Rotation of 90 degrees about x: quaternion (sin 45, 0, 0, cos 45); R^T g = (0, -9.81, 0).
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let q = [0.3, -0.1, 2.0, h, 0.0, 0.0, h];
    let ddq = aba(&m, &mut data, &q, &[0.0; 6], &[0.0; 6])
        .unwrap()
        .to_vec();
    let want = [0.0, -9.81, 0.0, 0.0, 0.0, 0.0];
    for k in 0..6 {
        assert!((ddq[k] - want[k]).abs() < 1e-12, "{ddq:?}");
    }
    let r = Robot::new("b".into(), m, None, None, None).unwrap();
    assert_eq!((r.nx(), r.nu()), (12, 0));

    let fixed = Model::from_urdf_str(&text, Root::Fixed).unwrap();
    assert_eq!((fixed.nq(), fixed.nv()), (0, 0));
    let mut data = Data::<f64>::new(&fixed);
    assert!(aba(&fixed, &mut data, &[], &[], &[]).unwrap().is_empty());
    let mut out = [0.0; 0];
    let r = Robot::new("b".into(), fixed, None, None, None).unwrap();
    r.eval(&[], &[], &mut out);
}
