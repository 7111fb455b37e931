//! Code generation for gnms: generic dynamics, the tracer, the emitter and the `Builder`.
//!
//! The path of a model: [`GenericModel::eval`] written once over `T: Scalar` -> traced on
//! [`trace::Tracer`] and on num-dual duals over it ([`derive`](mod@derive)) -> one simplified expression graph for f,
//! A_c and B_c -> straight-line Rust (the emitter, driven by [`Builder`]) implementing the solver's
//! `ContinuousModel`.

pub mod builder;
pub mod derive;
mod emit;
pub mod model;
pub mod models;
pub mod rbd;
pub mod scalar;
pub mod shipped;
pub mod trace;

pub use builder::{BuildError, Builder, Generated, Integrator, ModelReport, DEFAULT_SPLIT};
pub use derive::Seeding;
pub use emit::FunctionStats;
pub use model::{DeferredSolve, GenericModel};
pub use scalar::Scalar;
