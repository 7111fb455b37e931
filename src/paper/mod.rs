//! The paper's experiments (Sec. IV), one module each, behind `gnms paper NAME`.
//!
//! - [`trot`]: the HyQ trot optimisation problem of Sec. IV-B (cost, references, initial guess), which
//!   the contraction-rate study (Sec. IV-C) and the NMPC loop (Sec. IV-D) build on.
//! - [`fig7`]: NMPC of the trot in closed loop (Fig. 7) against the simulated plant of [`plant`].

pub mod fig7;
pub mod plant;
pub mod trot;
