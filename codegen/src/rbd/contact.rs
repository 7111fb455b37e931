//! Soft contact of named frames with the ground plane z = 0 (ct's `EEContactModel`, ct-notes
//! section 3), branch-free so that tracing records it whole.

use serde::Deserialize;

use super::algorithms::Data;
use super::model::Model;
use super::spatial::{c, cross3, lift3, mtv3, Force};
use super::RbdError;
use crate::Scalar;

/// How the damper is faded out above the ground, as a function of the frame height `z`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Smoothing {
    /// `1 / (1 + e^{alpha z})`
    Sigmoid,
    /// `tanh(-alpha z / 2) / 2 + 1/2`
    Tanh,
    /// `(-alpha z) / (1 + |alpha z|) / 2 + 1/2`
    Abs,
    /// ct's hard switch at z > 0: refused, because it is a branch on the state that a tracer
    /// would freeze.
    None,
}

fn default_k() -> f64 {
    5000.0
}
fn default_d() -> f64 {
    500.0
}
fn default_alpha() -> f64 {
    100.0
}
fn default_alpha_n() -> f64 {
    -1.0
}
fn default_smoothing() -> Smoothing {
    Smoothing::Sigmoid
}

/// The `[contact]` section of a model file; defaults are ct's, except the smoothing (sigmoid).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContactParams {
    /// Frames (URDF links or joints) that touch the ground.
    pub frames: Vec<String>,
    #[serde(default = "default_k")]
    pub k: f64,
    #[serde(default = "default_d")]
    pub d: f64,
    #[serde(default = "default_alpha")]
    pub alpha: f64,
    #[serde(default = "default_alpha_n")]
    pub alpha_n: f64,
    #[serde(default)]
    pub z_offset: f64,
    #[serde(default = "default_smoothing")]
    pub smoothing: Smoothing,
}

impl ContactParams {
    /// The `[contact]` section of a TOML file (a model file or a file holding only that section);
    /// other sections are ignored. `None` when there is no such section.
    pub fn from_toml_section(text: &str) -> Result<Option<Self>, RbdError> {
        let table: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| RbdError::Config(e.to_string()))?;
        match table.get("contact") {
            None => Ok(None),
            Some(section) => section
                .clone()
                .try_into()
                .map(Some)
                .map_err(|e: toml::de::Error| RbdError::Config(format!("[contact]: {e}"))),
        }
    }
}

/// Contact parameters checked against a model: the frames resolved to frame indices.
#[derive(Clone, Debug, PartialEq)]
pub struct ContactModel {
    pub params: ContactParams,
    pub frame_ids: Vec<usize>,
}

impl ContactModel {
    pub fn new(model: &Model, params: ContactParams) -> Result<Self, RbdError> {
        let p = &params;
        let bad = |m: &str| Err(RbdError::Config(format!("[contact] {m}")));
        if ![p.k, p.d, p.alpha, p.alpha_n, p.z_offset]
            .iter()
            .all(|x| x.is_finite())
        {
            return bad("parameters must be finite");
        }
        if p.k < 0.0 || p.d < 0.0 {
            return bad("k and d must be >= 0");
        }
        if p.alpha <= 0.0 {
            return bad("alpha must be > 0");
        }
        if p.smoothing == Smoothing::None {
            return bad(
                "smoothing = \"none\" is a branch on the foot height that code generation \
                 would freeze; use \"sigmoid\", \"tanh\" or \"abs\"",
            );
        }
        let frame_ids = p
            .frames
            .iter()
            .map(|f| model.frame_id(f))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(ContactModel { params, frame_ids })
    }

    /// World force on a frame at world height `z` moving with world velocity `v`.
    pub fn force<T: Scalar>(&self, z: T, v: &[T; 3]) -> [T; 3] {
        let p = &self.params;
        let az = z * p.alpha;
        let half = c::<T>(0.5);
        let s = match p.smoothing {
            Smoothing::Sigmoid => (c::<T>(1.0) + az.exp()).recip(),
            Smoothing::Tanh => (az * -0.5).tanh() * 0.5 + half,
            Smoothing::Abs => -az / (c::<T>(1.0) + az.abs()) * 0.5 + half,
            // Refused by `new`; a model built another way gets no damping.
            Smoothing::None => c(0.0),
        };
        let ds = s * -p.d;
        let pn = z - p.z_offset;
        let spring = if p.alpha_n > 0.0 {
            (pn * -p.alpha_n).exp() * p.k
        } else {
            // k max(-pn, 0) = k (|pn| - pn) / 2, without a branch on the value.
            (pn.abs() - pn) * (0.5 * p.k)
        };
        [v[0] * ds, v[1] * ds, v[2] * ds + spring]
    }

    /// Body-frame external forces of the contacts, one per body, from the frame placements and
    /// velocities in `data` (after kinematics with velocities). Overwrites `fext`.
    pub fn body_forces<T: Scalar>(
        &self,
        model: &Model,
        data: &Data<T>,
        fext: &mut [Force<T>],
    ) -> Result<(), RbdError> {
        if fext.len() != model.bodies.len() {
            return Err(RbdError::Dimension {
                what: "external forces (one per body)",
                expected: model.bodies.len(),
                got: fext.len(),
            });
        }
        for f in fext.iter_mut() {
            *f = Force::zero();
        }
        for &id in &self.frame_ids {
            let frame = &model.frames[id];
            // A frame welded to the world cannot move nor push the robot.
            let Some(b) = frame.body else { continue };
            let pos = data.frame_position(model, id);
            let vel = data.frame_linear_velocity(model, id);
            let fw = self.force(pos[2], &vel);
            let lin = mtv3(&data.o_m_i[b].rot, &fw);
            let ang = cross3(&lift3(&frame.placement.pos), &lin);
            fext[b] = fext[b].add(&Force { ang, lin });
        }
        Ok(())
    }
}
