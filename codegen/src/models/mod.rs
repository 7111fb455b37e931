//! Generic models written once over `T: Scalar`: the reference `f64` implementation, the run-time dual
//! derivatives and the traced code all come from the same `eval`.

mod cartpole;
mod named;
mod scalar;
mod synthetic;

pub use cartpole::CartPole;
pub use named::Named;
pub use scalar::ScalarSystem;
pub use synthetic::Synthetic;
