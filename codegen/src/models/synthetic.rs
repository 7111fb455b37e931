//! An artificially large model for measuring how tracing, emission and compilation scale (HyQ will
//! have 36 states, 12 controls and about 10^5 operations in its Jacobians). Not shipped.

use crate::{GenericModel, Scalar};

/// `layers` rounds of a dense nonlinear mixing of all states and controls:
/// z_0 = (x, u); z_{k+1,i} = sin(sum_j w_kij z_kj) * 0.5 + z_k,i * 0.9 (over the first `nx` entries), and
/// x' = z_layers. Every output depends on every input, so the Jacobians are dense, as for a floating-base
/// robot, and the operation count grows as `layers * nx * (nx + nu)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Synthetic {
    pub nx: usize,
    pub nu: usize,
    pub layers: usize,
}

impl Synthetic {
    /// Deterministic weights in [-0.5, 0.5): a fixed function of the indices, so that regenerating
    /// gives identical code.
    fn weight(k: usize, i: usize, j: usize) -> f64 {
        let h = (k as u64 * 73_856_093) ^ (i as u64 * 19_349_663) ^ (j as u64 * 83_492_791);
        ((h % 1000) as f64) / 1000.0 - 0.5
    }
}

impl GenericModel for Synthetic {
    fn name(&self) -> &str {
        "synthetic"
    }
    fn nx(&self) -> usize {
        self.nx
    }
    fn nu(&self) -> usize {
        self.nu
    }
    fn eval<T: Scalar>(&self, x: &[T], u: &[T], xdot: &mut [T]) {
        let mut z: Vec<T> = x.iter().chain(u.iter()).copied().collect();
        for k in 0..self.layers {
            let next: Vec<T> = (0..self.nx)
                .map(|i| {
                    let mut acc = T::zero();
                    for (j, zj) in z.iter().enumerate() {
                        acc += *zj * Self::weight(k, i, j);
                    }
                    acc.sin() * 0.5 + z[i] * 0.9
                })
                .collect();
            z[..self.nx].copy_from_slice(&next);
        }
        xdot.copy_from_slice(&z[..self.nx]);
    }
}
