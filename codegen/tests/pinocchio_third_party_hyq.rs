//! Our `models/hyq.urdf` against the third-party HyQ description it was written from.
//!
//! `hyq_no_sensors.urdf` (BSD-3, PyPI package example-robot-data) is a real user's URDF: a dummy
//! `base_link` root, an IMU link and 1e-6 kg foot links on fixed joints, meshes, Gazebo and
//! transmission elements. The toolchain must read it as it is. Our file composes those fixed-joint
//! inertials into the moving bodies (see its header), so both must give the same dynamics; this
//! test builds both with gnms's own parser and compares, for seeded random states, with a fixed
//! and with a floating root: the joint order, the mass matrix (CRBA), RNEA torques, ABA
//! accelerations, the total mass and the four feet's world positions and velocities.
//!
//! The file is not part of the repository (tests must not depend on `/work/shared`): it is read
//! from `../shared/reference/` beside the checkout, and the test passes with a printed notice
//! when it is absent. `pinocchio_fixtures.rs` checks our file against Pinocchio independently,
//! and the fixtures record that Pinocchio finds the two files equal.

mod pinocchio_common;

use gnms_codegen::rbd::{aba, crba, forward_kinematics, rnea, Data, Model, Root};
use pinocchio_common::{assert_close, repo_root};

/// Both sides are f64 sums of the same numbers in different orders (merged inertials here, our
/// digits there): only rounding separates them.
const TOL: f64 = 1e-12;

const FEET: [&str; 4] = ["lf_foot", "lh_foot", "rf_foot", "rh_foot"];

/// splitmix64: a reproducible generator without a dependency.
struct Rng(u64);
impl Rng {
    fn next_f64(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next_f64()
    }
}

fn random_state(rng: &mut Rng, floating: bool) -> (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) {
    let mut q = Vec::new();
    let mut v = Vec::new();
    let mut tau = Vec::new();
    if floating {
        q.extend((0..3).map(|_| rng.uniform(-1.0, 1.0)));
        let quat: Vec<f64> = (0..4).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let n = quat.iter().map(|x| x * x).sum::<f64>().sqrt();
        q.extend(quat.iter().map(|x| x / n));
        v.extend((0..6).map(|_| rng.uniform(-1.0, 1.0)));
        tau.extend([0.0; 6]);
    }
    q.extend((0..12).map(|_| rng.uniform(-1.5, 1.5)));
    v.extend((0..12).map(|_| rng.uniform(-2.0, 2.0)));
    tau.extend((0..12).map(|_| rng.uniform(-60.0, 60.0)));
    let a = (0..v.len()).map(|_| rng.uniform(-3.0, 3.0)).collect();
    (q, v, a, tau)
}

fn compare(root: Root, floating: bool, third_party: &std::path::Path) {
    let ours = Model::from_urdf_file(repo_root().join("models/hyq.urdf"), root).expect("ours");
    let theirs = Model::from_urdf_file(third_party, root).expect("third-party URDF");
    assert_eq!(ours.joint_names(), theirs.joint_names(), "joint order");
    // 86.774005 kg for both: the upstream file's IMU and dummies are in our composed inertials.
    let (m1, m2) = (ours.total_mass(), theirs.total_mass());
    assert!((m1 - m2).abs() <= TOL * m2, "total mass {m1} vs {m2}");
    let mut d1 = Data::<f64>::new(&ours);
    let mut d2 = Data::<f64>::new(&theirs);
    let mut rng = Rng(if floating { 7 } else { 3 });
    for k in 0..8 {
        let (q, v, a, tau) = random_state(&mut rng, floating);
        let what = |s: &str| format!("{root:?} case {k}: {s}");
        let r1 = rnea(&ours, &mut d1, &q, &v, &a).unwrap().to_vec();
        let r2 = rnea(&theirs, &mut d2, &q, &v, &a).unwrap().to_vec();
        assert_close(&what("RNEA"), &r1, &r2, TOL);
        let m1 = crba(&ours, &mut d1, &q).unwrap().to_vec();
        let m2 = crba(&theirs, &mut d2, &q).unwrap().to_vec();
        assert_close(&what("CRBA"), &m1, &m2, TOL);
        let a1 = aba(&ours, &mut d1, &q, &v, &tau).unwrap().to_vec();
        let a2 = aba(&theirs, &mut d2, &q, &v, &tau).unwrap().to_vec();
        assert_close(&what("ABA"), &a1, &a2, TOL);
        forward_kinematics(&ours, &mut d1, &q, &v).unwrap();
        forward_kinematics(&theirs, &mut d2, &q, &v).unwrap();
        for foot in FEET {
            let (i1, i2) = (ours.frame_id(foot).unwrap(), theirs.frame_id(foot).unwrap());
            assert_close(
                &what(&format!("{foot} position")),
                &d1.frame_position(&ours, i1),
                &d2.frame_position(&theirs, i2),
                TOL,
            );
            assert_close(
                &what(&format!("{foot} velocity")),
                &d1.frame_linear_velocity(&ours, i1),
                &d2.frame_linear_velocity(&theirs, i2),
                TOL,
            );
        }
    }
}

fn third_party_path() -> Option<std::path::PathBuf> {
    let path = repo_root().join("../shared/reference/hyq_no_sensors.urdf");
    if path.exists() {
        Some(path)
    } else {
        println!(
            "skipped: {} is absent (the third-party HyQ URDF is not shipped with the repository)",
            path.display()
        );
        None
    }
}

#[test]
fn our_hyq_urdf_has_the_dynamics_of_the_third_party_file_fixed_base() {
    if let Some(path) = third_party_path() {
        compare(Root::Fixed, false, &path);
    }
}

#[test]
fn our_hyq_urdf_has_the_dynamics_of_the_third_party_file_floating_base() {
    if let Some(path) = third_party_path() {
        compare(Root::Floating, true, &path);
    }
}
