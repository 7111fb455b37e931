//! Derivatives as expressions: the generic model run on num-dual duals whose inner scalar is the
//! [`Tracer`], so that f and every column of A_c = df/dx, B_c = df/du land in one graph and share
//! their common subexpressions (the primal values above all). Structural zeros never enter the
//! graph: a seed that is a constant zero folds away at the first product.

use crate::trace::{self, Graph, TraceError, Tracer};
use crate::{DeferredSolve, GenericModel};
use nalgebra::{Const, U1};
use num_dual::{Derivative, Dual, DualSVec};

/// How the input directions are seeded.
///
/// Both give the same graph up to node order; they differ in tracing time (measured in the README:
/// chunks trace the primal once per chunk instead of once per column).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Seeding {
    /// One pass per input with a scalar `Dual<Tracer>`.
    Columns,
    /// One pass per chunk of 8 inputs with `DualSVec<Tracer, 8>`.
    Chunks8,
    /// One pass per chunk of 16 inputs with `DualSVec<Tracer, 16>`.
    Chunks16,
}

/// Layout of the outputs of a model graph: f (nx), then A_c column-major (nx * nx), then B_c
/// column-major (nx * nu).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    pub nx: usize,
    pub nu: usize,
}

impl Layout {
    pub fn f(&self) -> std::ops::Range<usize> {
        0..self.nx
    }
    pub fn a(&self) -> std::ops::Range<usize> {
        self.nx..self.nx + self.nx * self.nx
    }
    pub fn b(&self) -> std::ops::Range<usize> {
        let start = self.nx + self.nx * self.nx;
        start..start + self.nx * self.nu
    }
    pub fn len(&self) -> usize {
        self.nx * (1 + self.nx + self.nu)
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Traces f alone: outputs are f(x, u). `point` (length nx + nu) is where comparisons are frozen.
/// A panic in the model's `eval` propagates (the [`Builder`](crate::Builder) turns it into an error).
///
/// A model with its own Jacobian route ([`GenericModel::eval_jacobians`]) gives f from that route
/// (pruned to f by the caller), so that `f` is the same computation as the f of [`trace_f_jac`]:
/// see there.
pub fn trace_f<M: GenericModel>(model: &M, point: &[f64]) -> Result<Graph, TraceError> {
    let (nx, nu) = (model.nx(), model.nu());
    check_point(point, nx + nu)?;
    trace::trace(point, true, |inputs| {
        if let Some(mut out) = provided(model, inputs) {
            out.truncate(nx);
            return out;
        }
        let mut xdot = vec![Tracer::constant(0.0); nx];
        model.eval(&inputs[..nx], &inputs[nx..], &mut xdot);
        xdot
    })
}

/// Traces f and its Jacobians into one graph with the outputs of [`Layout`]: through the model's own
/// [`GenericModel::eval_jacobians`] when it has one, else by duals over the tracer seeded as `seeding`
/// says.
///
/// f itself is computed the way [`trace_f`] computes it, so that the emitted `f_jac`'s f is bit for
/// bit `f` (the emitter's rewrites look at each subexpression alone) and a step with sensitivities
/// lands where a plain step does. With a model's own route that is the route's f: for a robot the
/// inverse-dynamics f `M^{-1} (B u - ID(x, 0))`, whose kinematics and mass matrix the Jacobian needs
/// anyway (HyQ: a separate ABA pass added 3.5k operations to `f_jac`'s 43.1k, and f alone is 5.1k
/// operations by this route against 5.2k by ABA). Otherwise f comes from a plain pass of `eval`,
/// not from the duals' real parts (num-dual divides by multiplying with a reciprocal); the pass
/// shares every common subexpression with the Jacobian code.
pub fn trace_f_jac<M: GenericModel>(
    model: &M,
    point: &[f64],
    seeding: Seeding,
) -> Result<Graph, TraceError> {
    let (nx, nu) = (model.nx(), model.nu());
    check_point(point, nx + nu)?;
    trace::trace(point, true, |inputs| {
        if let Some(out) = provided(model, inputs) {
            return out;
        }
        let mut out = match seeding {
            Seeding::Columns => columns(model, inputs),
            Seeding::Chunks8 => chunks::<8, M>(model, inputs),
            Seeding::Chunks16 => chunks::<16, M>(model, inputs),
        };
        let mut f = vec![Tracer::constant(0.0); nx];
        model.eval(&inputs[..nx], &inputs[nx..], &mut f);
        out[..nx].copy_from_slice(&f);
        out
    })
}

/// Traces the model's Jacobian route without its final solves
/// ([`GenericModel::eval_jacobian_rhs`]), if it has one: outputs in [`Layout`] order (the solved
/// rows of A_c and B_c holding right-hand sides), then the factor
/// ([`DeferredSolve::factor_len`] entries). The emitted code finishes with the solves; f is the
/// route's f, as in [`trace_f_jac`].
pub fn trace_f_jac_deferred<M: GenericModel>(
    model: &M,
    point: &[f64],
) -> Result<Option<(Graph, DeferredSolve)>, TraceError> {
    let (nx, nu) = (model.nx(), model.nu());
    check_point(point, nx + nu)?;
    let Some(solve) = model.deferred_solve() else {
        return Ok(None);
    };
    // The emitted kernel addresses these rows through raw pointers.
    if solve.row + solve.n > nx {
        return Err(TraceError::DeferredSolveRows {
            row: solve.row,
            end: solve.row + solve.n,
            nx,
        });
    }
    let mut provided = true;
    let graph = trace::trace(point, true, |inputs| {
        let zero = Tracer::constant(0.0);
        let (mut f, mut a, mut b) = (vec![zero; nx], vec![zero; nx * nx], vec![zero; nx * nu]);
        let mut factor = vec![zero; solve.factor_len()];
        provided = model.eval_jacobian_rhs(
            &inputs[..nx],
            &inputs[nx..],
            &mut f,
            &mut a,
            &mut b,
            &mut factor,
        );
        f.extend(a);
        f.extend(b);
        f.extend(factor);
        f
    })?;
    Ok(provided.then_some((graph, solve)))
}

/// The model's own Jacobian route ([`GenericModel::eval_jacobians`]) traced, if it has one.
fn provided<M: GenericModel>(model: &M, inputs: &[Tracer]) -> Option<Vec<Tracer>> {
    let (nx, nu) = (model.nx(), model.nu());
    let zero = Tracer::constant(0.0);
    let (mut f, mut a, mut b) = (vec![zero; nx], vec![zero; nx * nx], vec![zero; nx * nu]);
    if !model.eval_jacobians(&inputs[..nx], &inputs[nx..], &mut f, &mut a, &mut b) {
        return None;
    }
    f.extend(a);
    f.extend(b);
    Some(f)
}

fn check_point(point: &[f64], n: usize) -> Result<(), TraceError> {
    if point.len() != n {
        return Err(TraceError::InputCount {
            expected: n,
            got: point.len(),
        });
    }
    Ok(())
}

/// Outputs in [`Layout`] order from f and the column `jac[j]` = d f / d input_j.
fn assemble(nx: usize, f: Vec<Tracer>, jac: Vec<Vec<Tracer>>) -> Vec<Tracer> {
    let mut out = f;
    out.reserve(nx * jac.len());
    for col in jac {
        out.extend(col);
    }
    out
}

fn columns<M: GenericModel>(model: &M, inputs: &[Tracer]) -> Vec<Tracer> {
    let (nx, n) = (model.nx(), inputs.len());
    let mut f = vec![Tracer::constant(0.0); nx];
    let mut jac = Vec::with_capacity(n);
    for j in 0..n {
        let duals: Vec<Dual<Tracer>> = inputs
            .iter()
            .enumerate()
            .map(|(i, &t)| {
                let eps = if i == j { 1.0 } else { 0.0 };
                Dual::new(t, Tracer::constant(eps))
            })
            .collect();
        let mut xdot = vec![Dual::new(Tracer::constant(0.0), Tracer::constant(0.0)); nx];
        model.eval(&duals[..nx], &duals[nx..], &mut xdot);
        if j == 0 {
            f = xdot.iter().map(|d| d.re).collect();
        }
        jac.push(xdot.iter().map(|d| d.eps).collect());
    }
    if n == 0 {
        let mut xdot = vec![Tracer::constant(0.0); nx];
        model.eval(&inputs[..nx], &inputs[nx..], &mut xdot);
        f = xdot;
    }
    assemble(nx, f, jac)
}

fn chunks<const W: usize, M: GenericModel>(model: &M, inputs: &[Tracer]) -> Vec<Tracer> {
    let (nx, n) = (model.nx(), inputs.len());
    let mut f = vec![Tracer::constant(0.0); nx];
    let mut jac = Vec::with_capacity(n);
    let mut start = 0;
    while start < n.max(1) {
        let width = W.min(n.saturating_sub(start));
        let duals: Vec<DualSVec<Tracer, W>> = inputs
            .iter()
            .enumerate()
            .map(|(i, &t)| {
                let eps = if (start..start + width).contains(&i) {
                    Derivative::derivative_generic(Const::<W>, U1, i - start)
                } else {
                    Derivative::none()
                };
                DualSVec::new(t, eps)
            })
            .collect();
        let mut xdot = vec![DualSVec::<Tracer, W>::from_re(Tracer::constant(0.0)); nx];
        model.eval(&duals[..nx], &duals[nx..], &mut xdot);
        if start == 0 {
            f = xdot.iter().map(|d| d.re).collect();
        }
        for k in 0..width {
            jac.push(
                xdot.iter()
                    .map(|d| match &d.eps.0 {
                        Some(m) => m[k],
                        None => Tracer::constant(0.0),
                    })
                    .collect(),
            );
        }
        start += W;
    }
    assemble(nx, f, jac)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Scalar;

    /// x' = -x with a deferred solve that claims rows past the last state.
    struct OverreachingSolve;

    impl GenericModel for OverreachingSolve {
        fn name(&self) -> &str {
            "overreaching"
        }
        fn nx(&self) -> usize {
            2
        }
        fn nu(&self) -> usize {
            1
        }
        fn eval<T: Scalar>(&self, x: &[T], _u: &[T], xdot: &mut [T]) {
            for (d, v) in xdot.iter_mut().zip(x) {
                *d = -*v;
            }
        }
        fn deferred_solve(&self) -> Option<DeferredSolve> {
            Some(DeferredSolve { n: 2, row: 1 })
        }
    }

    #[test]
    fn a_deferred_solve_beyond_the_states_is_an_error() {
        let err = trace_f_jac_deferred(&OverreachingSolve, &[0.1, 0.2, 0.3]).unwrap_err();
        assert_eq!(
            err,
            TraceError::DeferredSolveRows {
                row: 1,
                end: 3,
                nx: 2
            }
        );
    }
}
