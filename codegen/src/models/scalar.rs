//! The one-dimensional illustrative system of the paper (Sec. V-A): x' = (1 + x) x + u.

use crate::{GenericModel, Scalar};

/// x' = (1 + x) x + u: slightly nonlinear and unstable around x = 0.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ScalarSystem;

impl GenericModel for ScalarSystem {
    fn name(&self) -> &str {
        "scalar"
    }
    fn nx(&self) -> usize {
        1
    }
    fn nu(&self) -> usize {
        1
    }
    fn eval<T: Scalar>(&self, x: &[T], u: &[T], xdot: &mut [T]) {
        xdot[0] = (x[0] + 1.0) * x[0] + u[0];
    }
}
