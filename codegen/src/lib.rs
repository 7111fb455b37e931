//! Code generation for gnms: generic dynamics, the tracer, the emitter and the `Builder`.

pub mod model;
pub mod rbd;
pub mod scalar;

pub use model::GenericModel;
pub use scalar::Scalar;
