//! What the code generator accepts: a continuous-time model written once, generic over the scalar.

use crate::Scalar;

/// x' = f(x, u), generic over the scalar so that it can be evaluated on `f64`, on dual numbers, and
/// traced. Dimensions are run-time values because models built from a URDF know them only when built;
/// the emitted code fixes them as constants.
pub trait GenericModel {
    /// A Rust identifier for the model (used for emitted module and type names).
    fn name(&self) -> &str;
    /// Number of states.
    fn nx(&self) -> usize;
    /// Number of controls.
    fn nu(&self) -> usize;
    /// Writes f(x, u) into `xdot` (`x.len() == nx`, `u.len() == nu`, `xdot.len() == nx`).
    fn eval<T: Scalar>(&self, x: &[T], u: &[T], xdot: &mut [T]);
}
