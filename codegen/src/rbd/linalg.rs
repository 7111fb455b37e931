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

/// In-place factorisation `A = L^T L` (`L` lower triangular), eliminating from the last row up:
/// Featherstone's LTL factorisation (RBDA section 6.5). For a joint-space inertia matrix with
/// parents numbered before children, `L` has the sparsity of `A` (no fill-in): entries between
/// joints on different branches stay structural zeros, which a tracer folds away. Reads and writes
/// the lower triangle only.
pub fn ltl_in_place<T: Scalar>(n: usize, a: &mut [T]) -> Result<(), RbdError> {
    check("matrix", n * n, a.len())?;
    for k in (0..n).rev() {
        let lkk = a[k * n + k].sqrt();
        a[k * n + k] = lkk;
        let inv = lkk.recip();
        for j in 0..k {
            a[k * n + j] *= inv;
        }
        for i in 0..k {
            let lki = a[k * n + i];
            for j in 0..=i {
                let lkj = a[k * n + j];
                a[i * n + j] -= lki * lkj;
            }
        }
    }
    Ok(())
}

/// Solves `L^T L x = b` in place with the factor from [`ltl_in_place`].
pub fn ltl_solve_in_place<T: Scalar>(n: usize, l: &[T], b: &mut [T]) -> Result<(), RbdError> {
    check("factor", n * n, l.len())?;
    check("right-hand side", n, b.len())?;
    // L^T y = b, from the last unknown up.
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in (i + 1)..n {
            s -= l[k * n + i] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
    // L x = y, from the first unknown down.
    for i in 0..n {
        let mut s = b[i];
        for j in 0..i {
            s -= l[i * n + j] * b[j];
        }
        b[i] = s / l[i * n + i];
    }
    Ok(())
}
