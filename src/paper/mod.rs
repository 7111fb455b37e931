//! The paper's experiments (Sec. IV), one module each, behind `gnms paper NAME`.
//!
//! - [`trot`]: the HyQ trot optimisation problem of Sec. IV-B (cost, references, initial guess), which
//!   the contraction-rate study (Sec. IV-C) and the NMPC loop (Sec. IV-D) build on.

pub mod trot;
