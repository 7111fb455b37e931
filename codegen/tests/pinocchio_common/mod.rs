//! Shared by the `pinocchio_*` tests: the fixture format written by
//! `tools/reference/pinocchio_fixtures.py` and a relative comparison.
//!
//! Fixtures are committed under `tests/fixtures/pinocchio/` (repository root), so the tests need
//! neither Python nor Pinocchio; the script's docstring says how every number was computed.

#![allow(dead_code)] // each test binary uses a different part of this module

use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// Agreement demanded with Pinocchio: the largest error of a quantity relative to its largest
/// entry. Both sides compute in f64 with different operation orders; what remains is rounding
/// amplified by the conditioning of M (about 1e5 for HyQ), far below this.
pub const TOL: f64 = 1e-9;

#[derive(Debug, Deserialize)]
pub struct Fixture {
    pub pinocchio_version: String,
    pub urdf: String,
    pub root: String,
    pub gravity: [f64; 3],
    pub nq: usize,
    pub nv: usize,
    pub joint_names: Vec<String>,
    pub frame_names: Vec<String>,
    pub contact: Option<ContactFixture>,
    pub cases: Vec<Case>,
}

#[derive(Debug, Deserialize)]
pub struct ContactFixture {
    pub k: f64,
    pub d: f64,
    pub alpha: f64,
    pub alpha_n: f64,
    pub z_offset: f64,
    pub smoothing: String,
    pub frames: Vec<String>,
}

#[derive(Debug, Deserialize)]
pub struct FrameFixture {
    pub position: [f64; 3],
    /// World-from-frame rotation, row major.
    pub rotation: [f64; 9],
    /// Velocity of the frame origin, world axes (Pinocchio's LOCAL_WORLD_ALIGNED linear part).
    pub linear_velocity: [f64; 3],
    pub angular_velocity: [f64; 3],
}

/// One seeded random case, in Pinocchio's conventions (see `codegen/src/rbd/mod.rs`, which uses
/// the same): free flyer `q = [p, quat xyzw, q_j]`, `v = [v_B, ω_B, q̇_j]`.
#[derive(Debug, Deserialize)]
pub struct Case {
    /// One angle per joint coordinate (continuous joints included).
    pub q: Vec<f64>,
    pub v: Vec<f64>,
    pub a: Vec<f64>,
    pub tau: Vec<f64>,
    /// RNEA(q, v, a).
    pub rnea: Vec<f64>,
    /// CRBA M(q), full.
    pub mass_matrix: Vec<Vec<f64>>,
    /// ABA(q, v, tau).
    pub aba: Vec<f64>,
    pub frames: BTreeMap<String, FrameFixture>,
    /// Free flyer only: the 36-state vector in the fixture's joint order.
    pub euler_state: Option<Vec<f64>>,
    /// Free flyer only: its derivative with joint torques `tau[6..]`, no contact.
    pub euler_state_derivative: Option<Vec<f64>>,
    /// Free flyer only: world-axis contact force on each foot.
    pub contact_forces: Option<BTreeMap<String, [f64; 3]>>,
    /// Free flyer only: ABA with those contact forces.
    pub aba_contact: Option<Vec<f64>>,
    /// Free flyer only: the 36-state derivative with contact.
    pub euler_state_derivative_contact: Option<Vec<f64>>,
}

/// The repository root (this crate lives in `codegen/`).
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("codegen has a parent directory")
        .to_path_buf()
}

pub fn load(name: &str) -> Fixture {
    let path = repo_root()
        .join("tests/fixtures/pinocchio")
        .join(format!("{name}.json"));
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read fixture {}: {e}", path.display()));
    let fx: Fixture = serde_json::from_str(&text)
        .unwrap_or_else(|e| panic!("bad fixture {}: {e}", path.display()));
    assert!(!fx.cases.is_empty(), "fixture {name} has no cases");
    fx
}

/// Largest absolute entry.
pub fn norm_inf(x: &[f64]) -> f64 {
    x.iter().fold(0.0, |m, v| m.max(v.abs()))
}

/// Asserts `max |got - want| <= tol * max |want|` (with a floor of 1e-12 on the scale, for
/// quantities that are zero) and that nothing is NaN.
pub fn assert_close(what: &str, got: &[f64], want: &[f64], tol: f64) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let scale = norm_inf(want).max(1e-12);
    let mut worst = (0.0, 0);
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let e = (g - w).abs();
        assert!(!e.is_nan(), "{what}[{i}]: NaN (got {g}, want {w})");
        if e > worst.0 {
            worst = (e, i);
        }
    }
    assert!(
        worst.0 <= tol * scale,
        "{what}: entry {} differs by {:e} (relative {:e} > {tol:e}): got {:?}, want {:?}",
        worst.1,
        worst.0,
        worst.0 / scale,
        got,
        want
    );
}

pub fn flatten(m: &[Vec<f64>]) -> Vec<f64> {
    m.iter().flatten().copied().collect()
}
