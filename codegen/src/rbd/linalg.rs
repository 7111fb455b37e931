//! Small dense solves written over the generic scalar: the dual-over-tracer types have no nalgebra
//! decompositions. No pivoting and no branches on values, so tracing records the whole computation;
//! the matrices met here (mass matrices, articulated inertias) are symmetric positive definite.

use super::RbdError;
use crate::Scalar;

fn check(what: &'static str, expected: usize, got: usize) -> Result<(), RbdError> {
    if expected == got {
        Ok(())
    } else {
        Err(RbdError::Dimension {
            what,
            expected,
            got,
        })
    }
}

/// In-place Cholesky factorisation `A = L L^T` of a row-major `n x n` symmetric positive-definite
/// matrix; only the lower triangle is read, `L` is written there (the strict upper triangle is left
/// as it was). A matrix that is not positive definite yields NaN, not a panic.
pub fn cholesky_in_place<T: Scalar>(n: usize, a: &mut [T]) -> Result<(), RbdError> {
    check("matrix", n * n, a.len())?;
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        let ljj = d.sqrt();
        a[j * n + j] = ljj;
        let inv = ljj.recip();
        for i in (j + 1)..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = s * inv;
        }
    }
    Ok(())
}

/// Solves `L L^T x = b` in place (`b` becomes `x`) with the factor from [`cholesky_in_place`].
pub fn cholesky_solve_in_place<T: Scalar>(n: usize, l: &[T], b: &mut [T]) -> Result<(), RbdError> {
    check("factor", n * n, l.len())?;
    check("right-hand side", n, b.len())?;
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * n + k] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in (i + 1)..n {
            s -= l[k * n + i] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
    Ok(())
}
