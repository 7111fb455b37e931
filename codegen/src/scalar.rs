//! The scalar every generic dynamics function is written over.
//!
//! `f64` gives the reference implementation, num-dual's dual numbers give run-time derivatives, the
//! tracer records the expression graph, and duals over the tracer record the derivatives.

/// Anything num-dual accepts as a scalar with `f64` underneath, and that is cheap to copy.
pub trait Scalar: num_dual::DualNum<Primitive = f64> + Copy + Send + Sync {}

impl<T: num_dual::DualNum<Primitive = f64> + Copy + Send + Sync> Scalar for T {}
