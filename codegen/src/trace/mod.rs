//! The tracing scalar: run generic code on [`Tracer`] and get the expression graph it computed.
//!
//! A [`Tracer`] is a `Copy` handle (a node number plus the value at the trace point); the graph itself
//! lives in a thread-local `Recorder` that [`trace`] opens and closes. Because the
//! tracer implements `num_dual::DualNum<Primitive = f64>`, it is a [`Scalar`](crate::Scalar): generic
//! models run on it directly (giving f) and on num-dual duals *over* it (giving the Jacobian columns as
//! expressions in the same graph).
//!
//! Simplifications, all applied while recording:
//! - constant folding: an operation whose operands are all constants is computed, not recorded;
//! - algebraic identities with a constant operand: `x + 0`, `0 + x`, `x - 0`, `x * 1`, `x / 1` give `x`;
//!   `x * 0`, `0 * x`, `0 / x` give `0`; `x * -1`, `x / -1`, `0 - x` give `-x`; `-(-x)` gives `x`;
//!   `x.powi(0)`, `x.powf(0)` give 1 and `x.powi(1)`, `x.powf(1)` give `x`.
//!   These are exact for finite `x` (up to the sign of a zero); like every AD code generator we take
//!   `x * 0 = 0` also where `x` is (or would be) infinite or NaN, which is what makes structural zeros
//!   vanish, even for constants: `0 * inf` folds to 0;
//! - hash-consing: an operation identical to an earlier one (operands of `+` and `*` in canonical order)
//!   is the earlier node (common subexpressions are shared);
//! - dead-code removal ([`Graph::pruned`]) when the outputs are chosen.
//!
//! Comparisons (`<`, `==`, `abs` of a dual, `signum`, ...) are decided on the value at the trace point:
//! the branch taken is frozen into the graph. Generic code meant for tracing must therefore be
//! branch-free (smooth contact laws, no `if x > 0`); the number of comparisons seen on traced values is
//! counted in [`Graph::frozen_comparisons`] so that the Builder can warn about it.

mod graph;
mod impls;

pub use graph::{Binary, Graph, Node, NodeId, Operand, Unary};

use graph::Recorder;
use std::cell::RefCell;
use std::sync::atomic::{AtomicU32, Ordering};

/// What can go wrong while tracing.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TraceError {
    #[error("a trace is already open on this thread (traces do not nest)")]
    Nested,
    #[error("the traced code produced a NaN constant")]
    NanConstant,
    #[error("a traced value from another trace was used")]
    ForeignTracer,
    #[error("expected {expected} trace-point inputs, got {got}")]
    InputCount { expected: usize, got: usize },
    #[error("the model's deferred solve covers rows {row}..{end} of its Jacobian columns, which have {nx}")]
    DeferredSolveRows { row: usize, end: usize, nx: usize },
}

thread_local! {
    static RECORDER: RefCell<Option<Recorder>> = const { RefCell::new(None) };
}

/// Numbers the traces of all threads, so that a tracer carried from one trace (or thread) into
/// another is detected rather than misread as one of its nodes.
static GENERATION: AtomicU32 = AtomicU32::new(0);

/// Marks a tracer that is a plain constant (not a node of any graph).
const CONST: NodeId = NodeId::MAX;

/// The tracing scalar. Arithmetic on it records nodes into the open trace; arithmetic on constants
/// alone is plain `f64` arithmetic (folded, not recorded).
#[derive(Clone, Copy, Debug)]
pub struct Tracer {
    /// The value at the trace point (what comparisons see).
    val: f64,
    /// The node in the open trace, or [`CONST`].
    node: NodeId,
    /// Which trace the node belongs to, so that a stale tracer is detected rather than misread.
    generation: u32,
}

impl Tracer {
    /// A constant (folded into whatever it meets).
    pub fn constant(c: f64) -> Self {
        Tracer {
            val: c,
            node: CONST,
            generation: 0,
        }
    }

    /// The value at the trace point.
    pub fn value(&self) -> f64 {
        self.val
    }

    /// Whether this is a constant rather than a node of the trace.
    pub fn is_constant(&self) -> bool {
        self.node == CONST
    }

    /// The constant value, if this is a constant.
    pub(crate) fn const_value(&self) -> Option<f64> {
        self.is_constant().then_some(self.val)
    }
}

/// Closes the trace when dropped, even if the traced code panics.
struct OpenTrace;

impl Drop for OpenTrace {
    fn drop(&mut self) {
        RECORDER.with(|r| r.borrow_mut().take());
    }
}

/// Runs `f` on one tracer per input (valued at `point`) and returns the graph of the outputs it
/// returns. With `simplify == false` every operation is recorded as its own node (no folding, no
/// sharing); that graph is the reference the simplifications are tested against. No dead-code removal
/// is done here: see [`Graph::pruned`].
pub fn trace(
    point: &[f64],
    simplify: bool,
    f: impl FnOnce(&[Tracer]) -> Vec<Tracer>,
) -> Result<Graph, TraceError> {
    let opened = RECORDER.with(|r| {
        let mut r = r.borrow_mut();
        if r.is_some() {
            return None;
        }
        let generation = GENERATION
            .fetch_add(1, Ordering::Relaxed)
            .wrapping_add(1)
            .max(1);
        *r = Some(Recorder::new(point.len(), simplify, generation));
        Some(generation)
    });
    let Some(generation) = opened else {
        return Err(TraceError::Nested);
    };
    let guard = OpenTrace;
    let inputs: Vec<Tracer> = point
        .iter()
        .enumerate()
        .map(|(i, &val)| Tracer {
            val,
            node: i as NodeId,
            generation,
        })
        .collect();
    let outs = f(&inputs);
    let mut rec = RECORDER
        .with(|r| r.borrow_mut().take())
        .ok_or(TraceError::Nested)?;
    drop(guard);
    let mut outputs = Vec::with_capacity(outs.len());
    for t in outs {
        if t.is_constant() {
            if t.val.is_nan() {
                rec.fail(TraceError::NanConstant);
            }
            outputs.push(Operand::Const(t.val));
        } else if t.generation != generation {
            rec.fail(TraceError::ForeignTracer);
        } else {
            outputs.push(Operand::Node(t.node));
        }
    }
    if let Some(e) = rec.error {
        return Err(e);
    }
    Ok(Graph {
        nodes: rec.nodes,
        n_inputs: point.len(),
        outputs,
        recorded_ops: rec.recorded_ops,
        frozen_comparisons: rec.frozen_comparisons,
    })
}

/// An operand as the recorder sees it.
#[derive(Clone, Copy)]
enum Arg {
    Node(NodeId),
    Const(f64),
}

/// The result of recording one operation.
enum Out {
    Node(NodeId),
    Const(f64),
    /// `-x` of a node, to be recorded through the negation rules.
    Neg(NodeId),
}

fn is_zero(a: Arg) -> bool {
    matches!(a, Arg::Const(c) if c == 0.0)
}

fn is_const(a: Arg, v: f64) -> bool {
    matches!(a, Arg::Const(c) if c == v)
}

impl Recorder {
    fn arg(&mut self, t: Tracer, generation: u32) -> Arg {
        if t.is_constant() {
            Arg::Const(t.val)
        } else if t.generation != generation {
            self.fail(TraceError::ForeignTracer);
            Arg::Const(t.val)
        } else {
            Arg::Node(t.node)
        }
    }

    fn node_of(&mut self, a: Arg) -> NodeId {
        match a {
            Arg::Node(id) => id,
            Arg::Const(c) => self.constant(c),
        }
    }

    fn neg(&mut self, a: NodeId) -> NodeId {
        if self.simplify {
            if let Some(graph::Node::Unary(Unary::Neg, inner)) = self.nodes.get(a as usize) {
                return *inner;
            }
        }
        self.push(graph::Node::Unary(Unary::Neg, a))
    }

    // Guards rather than float patterns: they state the IEEE comparison (-0.0 == 0.0) explicitly.
    #[allow(clippy::redundant_guards)]
    fn binary(&mut self, op: Binary, a: Arg, b: Arg) -> Out {
        if self.simplify {
            let simplified = match op {
                Binary::Add if is_zero(b) => Some(a),
                Binary::Add if is_zero(a) => Some(b),
                Binary::Sub if is_zero(b) => Some(a),
                Binary::Mul | Binary::Div if is_zero(a) => Some(Arg::Const(0.0)),
                Binary::Mul if is_zero(b) => Some(Arg::Const(0.0)),
                Binary::Mul if is_const(b, 1.0) => Some(a),
                Binary::Mul if is_const(a, 1.0) => Some(b),
                Binary::Div if is_const(b, 1.0) => Some(a),
                _ => None,
            };
            if let Some(s) = simplified {
                return match s {
                    Arg::Node(id) => Out::Node(id),
                    Arg::Const(c) => Out::Const(c),
                };
            }
            match (op, a, b) {
                (Binary::Sub, Arg::Const(z), Arg::Node(x)) if z == 0.0 => return Out::Neg(x),
                (Binary::Mul | Binary::Div, Arg::Node(x), Arg::Const(m)) if m == -1.0 => {
                    return Out::Neg(x)
                }
                (Binary::Mul, Arg::Const(m), Arg::Node(x)) if m == -1.0 => return Out::Neg(x),
                _ => {}
            }
        }
        let mut ia = self.node_of(a);
        let mut ib = self.node_of(b);
        if self.simplify && op.commutes() && ib < ia {
            std::mem::swap(&mut ia, &mut ib);
        }
        Out::Node(self.push(graph::Node::Binary(op, ia, ib)))
    }
}

/// Records `build(recorder, args)` for the tracers `args` and returns the tracer of the result, whose
/// trace-point value is `val`. Operations on constants only never reach here (they are folded).
fn record(val: f64, args: &[Tracer], build: impl FnOnce(&mut Recorder, &[Arg]) -> Out) -> Tracer {
    RECORDER.with(|r| {
        let mut r = r.borrow_mut();
        let Some(rec) = r.as_mut() else {
            // No trace is open: the tracer is only a number now.
            return Tracer::constant(val);
        };
        let generation = rec.generation;
        rec.recorded_ops += 1;
        let mut resolved = [Arg::Const(0.0); 2];
        for (slot, t) in resolved.iter_mut().zip(args) {
            *slot = rec.arg(*t, generation);
        }
        let out = build(rec, &resolved[..args.len()]);
        let node = match out {
            Out::Const(c) => return Tracer::constant(c),
            Out::Node(id) => id,
            Out::Neg(id) => rec.neg(id),
        };
        Tracer {
            val,
            node,
            generation,
        }
    })
}

/// Counts a comparison on traced values (frozen at the trace point).
fn note_comparison(args: &[Tracer]) {
    if args.iter().any(|t| !t.is_constant()) {
        RECORDER.with(|r| {
            if let Some(rec) = r.borrow_mut().as_mut() {
                rec.frozen_comparisons += 1;
            }
        });
    }
}

impl Tracer {
    pub(crate) fn unary(self, op: Unary) -> Tracer {
        let val = op.apply(self.val);
        if self.is_constant() {
            return Tracer::constant(val);
        }
        record(val, &[self], |rec, args| match args[0] {
            Arg::Node(a) if op == Unary::Neg => Out::Neg(a),
            Arg::Node(a) => Out::Node(rec.push(graph::Node::Unary(op, a))),
            Arg::Const(c) => Out::Const(op.apply(c)),
        })
    }

    pub(crate) fn binary(self, op: Binary, other: Tracer) -> Tracer {
        let val = op.apply(self.val, other.val);
        if self.is_constant() && other.is_constant() {
            // The `x * 0 = 0` rule holds for constants too, so that a zero seed times an infinite
            // constant (an unlimited URDF joint, say) is a structural zero rather than a NaN.
            if op == Binary::Mul && (self.val == 0.0 || other.val == 0.0) {
                return Tracer::constant(0.0);
            }
            return Tracer::constant(val);
        }
        record(val, &[self, other], |rec, args| {
            rec.binary(op, args[0], args[1])
        })
    }

    pub(crate) fn powi_op(self, n: i32) -> Tracer {
        let val = self.val.powi(n);
        if self.is_constant() {
            return Tracer::constant(val);
        }
        record(val, &[self], |rec, args| match args[0] {
            Arg::Node(_) if rec.simplify && n == 0 => Out::Const(1.0),
            Arg::Node(a) if rec.simplify && n == 1 => Out::Node(a),
            Arg::Node(a) => Out::Node(rec.push(graph::Node::Powi(a, n))),
            Arg::Const(c) => Out::Const(c.powi(n)),
        })
    }

    pub(crate) fn powf_op(self, e: f64) -> Tracer {
        let val = self.val.powf(e);
        if self.is_constant() {
            return Tracer::constant(val);
        }
        record(val, &[self], |rec, args| match args[0] {
            Arg::Node(_) if rec.simplify && e == 0.0 => Out::Const(1.0),
            Arg::Node(a) if rec.simplify && e == 1.0 => Out::Node(a),
            Arg::Node(_) if e.is_nan() => {
                rec.fail(TraceError::NanConstant);
                Out::Const(0.0)
            }
            Arg::Node(a) => Out::Node(rec.push(graph::Node::Powf(a, e.to_bits()))),
            Arg::Const(c) => Out::Const(c.powf(e)),
        })
    }

    pub(crate) fn log_op(self, base: f64) -> Tracer {
        let val = self.val.log(base);
        if self.is_constant() {
            return Tracer::constant(val);
        }
        record(val, &[self], |rec, args| match args[0] {
            Arg::Node(_) if base.is_nan() => {
                rec.fail(TraceError::NanConstant);
                Out::Const(0.0)
            }
            Arg::Node(a) => Out::Node(rec.push(graph::Node::Log(a, base.to_bits()))),
            Arg::Const(c) => Out::Const(c.log(base)),
        })
    }

    /// Comparison on the trace-point values (counted when a traced value takes part).
    pub(crate) fn compare(&self, other: &Tracer) -> Option<std::cmp::Ordering> {
        note_comparison(&[*self, *other]);
        self.val.partial_cmp(&other.val)
    }
}

#[cfg(test)]
mod tests;
