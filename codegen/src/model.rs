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

    /// How many leading states are positions q whose rates depend on the state alone, emitted as the
    /// solver's `ContinuousModel::positions` (which says what the solver does with it). 0, the default,
    /// declares nothing.
    fn positions(&self) -> usize {
        0
    }

    /// The solve that [`GenericModel::eval_jacobian_rhs`] leaves to the emitted code, if the model
    /// has such a route (default: none). See [`DeferredSolve`].
    fn deferred_solve(&self) -> Option<DeferredSolve> {
        None
    }

    /// [`GenericModel::eval_jacobians`] without its last step: for every column of `a_c` and `b_c`,
    /// rows `row..row + n` of [`GenericModel::deferred_solve`] are left holding a vector `r` whose
    /// image `j = U^-1 E U^-T r` is the Jacobian there (for a factored mass matrix `M = U^T D U`
    /// and `E = ±D^-1`: `±M^-1 r`), and `factor` (length [`DeferredSolve::factor_len`]) receives
    /// `U` and `E` (layout in [`DeferredSolve`]); `xdot` and the other rows are final. The code generator then
    /// emits the many solves as one small kernel run over all columns, vectorised across columns,
    /// instead of straight-line code per column (HyQ: 48 solves were a quarter of `f_jac`'s
    /// statements, and straight-line code runs at the rate its instructions are fetched). Returns
    /// `false` when the model has no such route (the default).
    fn eval_jacobian_rhs<T: Scalar>(
        &self,
        x: &[T],
        u: &[T],
        xdot: &mut [T],
        a_c: &mut [T],
        b_c: &mut [T],
        factor: &mut [T],
    ) -> bool {
        let _ = (x, u, xdot, a_c, b_c, factor);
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

/// The solve of [`GenericModel::eval_jacobian_rhs`]: `n` unknowns at rows `row..row + n` of every
/// Jacobian column. The factor is stored as `U`'s strict lower triangle row by row (`(i, j)` with
/// `j < i` at `i (i - 1) / 2 + j`, unit diagonal implied), then a diagonal `E` (`n` entries): a
/// column `r` becomes `j = U^-1 E U^-T r` by `U^T y = r` from the last unknown up, `z = E y`
/// entrywise, `U j = z` from the first unknown down. (`E` may carry a sign, so that a route computing
/// `-M^-1 r` needs no negation per entry.) Entries of `U` that the trace leaves as constant
/// zeros (a kinematic tree's cross-branch entries) are skipped by the emitted kernel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DeferredSolve {
    pub n: usize,
    pub row: usize,
}

impl DeferredSolve {
    /// Length of the factor: `n (n - 1) / 2` entries of `U`, then `n` of the diagonal.
    pub fn factor_len(&self) -> usize {
        self.n * (self.n + 1) / 2
    }

    /// Position of `U[i][j]` (`j < i`) in the factor.
    pub fn u_index(i: usize, j: usize) -> usize {
        i * (i - 1) / 2 + j
    }
}
