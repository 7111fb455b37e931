//! Models written by hand, with hand-written Jacobians: reference examples and the baseline that generated
//! code is benchmarked against.

pub mod cartpole;
pub mod scalar;
