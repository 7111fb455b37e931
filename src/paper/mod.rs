//! The paper's experiments (Sec. IV), one module each, behind `gnms paper NAME`.
//!
//! - [`trot`]: the HyQ trot optimisation problem of Sec. IV-B (cost, references, initial guess), which
//!   the contraction-rate study (Sec. IV-C) and the NMPC loop (Sec. IV-D) build on.
//! - [`fig2`]: the 1-D system of Sec. IV-A (also behind `gnms solve scalar`).
//! - [`fig4`]: the trot optimisation with the whole family (Fig. 4) and the stick-figure animation.
//! - [`fig7`]: NMPC of the trot in closed loop (Fig. 7) against the simulated plant of [`plant`].
//! - [`fig5`], [`fig6`]: local contraction rates on a trot tracking problem (Figs. 5 and 6).
//! - [`common`]: errors, seeded noise, plots, JSON, progress bars.

pub mod common;
pub mod fig2;
pub mod fig4;
pub mod fig5;
pub mod fig6;
pub mod fig7;
pub mod plant;
pub mod trot;

/// The HyQ dynamics the experiments run on: the generated model (straight-line `f_jac`, about 50x
/// faster than [`trot::RobotDynamics`], equal to it to round-off; `generated/tests/robots.rs`).
pub type HyqModel = gnms_generated::hyq::HyqModel;

/// The robot (kinematics, stand) and the dynamics model of the experiments.
pub fn hyq() -> Result<(gnms_codegen::rbd::Robot, HyqModel), trot::TrotError> {
    Ok((trot::robot()?, gnms_generated::hyq::HyqModel))
}
