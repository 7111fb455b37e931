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

    /// f(x, u) with A_c = df/dx and B_c = df/du written column-major into `a_c` (`nx * nx`) and `b_c`
    /// (`nx * nu`), for a model that has a cheaper route to its Jacobians than forward-mode duals pushed
    /// through [`GenericModel::eval`] (rigid bodies: duals through inverse dynamics). Written over the
    /// scalar so that the code generator traces it like `eval`. Returns `false` when the model has no
    /// such route (the default), and the generator differentiates `eval` itself.
    fn eval_jacobians<T: Scalar>(
        &self,
        x: &[T],
        u: &[T],
        xdot: &mut [T],
        a_c: &mut [T],
        b_c: &mut [T],
    ) -> bool {
        let _ = (x, u, xdot, a_c, b_c);
        false
    }

    /// Where the code generator evaluates the model while tracing it (states, then controls; length
    /// `nx + nu`). Only comparisons on traced values depend on it: they are decided at this point and
    /// frozen into the generated code, so a branch-free model gives the same code for any point. The
    /// default avoids zeros, which sit on the boundary of many branches (`abs`, `signum`, `x > 0`).
    fn trace_point(&self) -> Vec<f64> {
        (0..self.nx() + self.nu())
            .map(|i| 0.1 + 0.01 * i as f64)
            .collect()
    }
}
