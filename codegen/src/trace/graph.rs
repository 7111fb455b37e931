//! The expression graph the tracer records: a DAG in SSA form, one node per distinct operation.
//!
//! Nodes are stored in the order they were created, which is a topological order (an operation can only
//! name nodes that existed before it). The emitter relies on that: it walks the nodes front to back and
//! writes one `let` per operation.

use std::collections::HashMap;

/// Index of a node in [`Graph::nodes`].
pub type NodeId = u32;

/// Operations of one argument. Each maps to the `f64` method of the same name, so that the emitted
/// code computes bit for bit what the generic code computes on `f64`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Unary {
    Neg,
    Abs,
    Signum,
    Recip,
    Sqrt,
    Cbrt,
    Exp,
    Exp2,
    ExpM1,
    Ln,
    Ln1p,
    Log2,
    Log10,
    Sin,
    Cos,
    Tan,
    Asin,
    Acos,
    Atan,
    Sinh,
    Cosh,
    Tanh,
    Asinh,
    Acosh,
    Atanh,
}

impl Unary {
    /// The operation on `f64`.
    pub fn apply(self, a: f64) -> f64 {
        match self {
            Unary::Neg => -a,
            Unary::Abs => a.abs(),
            Unary::Signum => a.signum(),
            Unary::Recip => a.recip(),
            Unary::Sqrt => a.sqrt(),
            Unary::Cbrt => a.cbrt(),
            Unary::Exp => a.exp(),
            Unary::Exp2 => a.exp2(),
            Unary::ExpM1 => a.exp_m1(),
            Unary::Ln => a.ln(),
            Unary::Ln1p => a.ln_1p(),
            Unary::Log2 => a.log2(),
            Unary::Log10 => a.log10(),
            Unary::Sin => a.sin(),
            Unary::Cos => a.cos(),
            Unary::Tan => a.tan(),
            Unary::Asin => a.asin(),
            Unary::Acos => a.acos(),
            Unary::Atan => a.atan(),
            Unary::Sinh => a.sinh(),
            Unary::Cosh => a.cosh(),
            Unary::Tanh => a.tanh(),
            Unary::Asinh => a.asinh(),
            Unary::Acosh => a.acosh(),
            Unary::Atanh => a.atanh(),
        }
    }

    /// Name of the `f64` method (`None` for negation, which is an operator).
    pub fn method(self) -> Option<&'static str> {
        Some(match self {
            Unary::Neg => return None,
            Unary::Abs => "abs",
            Unary::Signum => "signum",
            Unary::Recip => "recip",
            Unary::Sqrt => "sqrt",
            Unary::Cbrt => "cbrt",
            Unary::Exp => "exp",
            Unary::Exp2 => "exp2",
            Unary::ExpM1 => "exp_m1",
            Unary::Ln => "ln",
            Unary::Ln1p => "ln_1p",
            Unary::Log2 => "log2",
            Unary::Log10 => "log10",
            Unary::Sin => "sin",
            Unary::Cos => "cos",
            Unary::Tan => "tan",
            Unary::Asin => "asin",
            Unary::Acos => "acos",
            Unary::Atan => "atan",
            Unary::Sinh => "sinh",
            Unary::Cosh => "cosh",
            Unary::Tanh => "tanh",
            Unary::Asinh => "asinh",
            Unary::Acosh => "acosh",
            Unary::Atanh => "atanh",
        })
    }
}

/// Operations of two arguments.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Binary {
    Add,
    Sub,
    Mul,
    Div,
    Rem,
    Atan2,
}

impl Binary {
    /// The operation on `f64`.
    pub fn apply(self, a: f64, b: f64) -> f64 {
        match self {
            Binary::Add => a + b,
            Binary::Sub => a - b,
            Binary::Mul => a * b,
            Binary::Div => a / b,
            Binary::Rem => a % b,
            Binary::Atan2 => a.atan2(b),
        }
    }

    /// Whether `a op b == b op a` exactly in IEEE arithmetic (so operands may be put in a canonical
    /// order for hash-consing).
    pub fn commutes(self) -> bool {
        matches!(self, Binary::Add | Binary::Mul)
    }
}

/// One node of the graph. Constants are stored by their bit pattern so that nodes can be hashed;
/// `-0.0` and `0.0` are different constants.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Node {
    /// Input number `i` (states first, then controls).
    Input(u32),
    /// A constant (`f64::to_bits`); never NaN.
    Const(u64),
    Unary(Unary, NodeId),
    Binary(Binary, NodeId, NodeId),
    /// `a.powi(n)`.
    Powi(NodeId, i32),
    /// `a.powf(c)` with a constant exponent (`f64::to_bits`).
    Powf(NodeId, u64),
    /// `a.log(base)` with a constant base (`f64::to_bits`).
    Log(NodeId, u64),
}

impl Node {
    /// Whether the node is an operation (not an input or a constant): what the statistics count.
    pub fn is_op(&self) -> bool {
        !matches!(self, Node::Input(_) | Node::Const(_))
    }

    /// The nodes this one reads.
    pub fn operands(&self) -> impl Iterator<Item = NodeId> {
        let (a, b) = match *self {
            Node::Input(_) | Node::Const(_) => (None, None),
            Node::Unary(_, a) | Node::Powi(a, _) | Node::Powf(a, _) | Node::Log(a, _) => {
                (Some(a), None)
            }
            Node::Binary(_, a, b) => (Some(a), Some(b)),
        };
        a.into_iter().chain(b)
    }

    fn with_operands(self, map: impl Fn(NodeId) -> NodeId) -> Node {
        match self {
            Node::Input(_) | Node::Const(_) => self,
            Node::Unary(op, a) => Node::Unary(op, map(a)),
            Node::Binary(op, a, b) => Node::Binary(op, map(a), map(b)),
            Node::Powi(a, n) => Node::Powi(map(a), n),
            Node::Powf(a, c) => Node::Powf(map(a), c),
            Node::Log(a, c) => Node::Log(map(a), c),
        }
    }
}

/// What an output of the graph is: a node, or a constant that folding produced (a structural zero of a
/// Jacobian, say). Output constants may be infinite, never NaN.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Operand {
    Node(NodeId),
    Const(f64),
}

/// A recorded computation: `n_inputs` inputs, the nodes, and the outputs in order.
#[derive(Clone, Debug, PartialEq)]
pub struct Graph {
    pub(crate) nodes: Vec<Node>,
    pub(crate) n_inputs: usize,
    pub(crate) outputs: Vec<Operand>,
    /// Arithmetic operations the traced code performed on traced values, before any folding or sharing.
    pub(crate) recorded_ops: usize,
    /// Comparisons made on traced (non-constant) values while tracing: each was decided by the value at
    /// the trace point and is frozen into the graph.
    pub(crate) frozen_comparisons: usize,
}

impl Graph {
    pub fn nodes(&self) -> &[Node] {
        &self.nodes
    }

    pub fn n_inputs(&self) -> usize {
        self.n_inputs
    }

    pub fn outputs(&self) -> &[Operand] {
        &self.outputs
    }

    /// Operations performed on traced values while tracing, before simplification.
    pub fn recorded_ops(&self) -> usize {
        self.recorded_ops
    }

    /// Comparisons on traced values seen while tracing (each frozen at the trace point's value).
    pub fn frozen_comparisons(&self) -> usize {
        self.frozen_comparisons
    }

    /// Operation nodes (inputs and constants not counted).
    pub fn op_count(&self) -> usize {
        self.nodes.iter().filter(|n| n.is_op()).count()
    }

    /// Whether output `i` depends on at least one input.
    pub fn output_depends_on_input(&self, i: usize) -> bool {
        matches!(self.outputs.get(i), Some(Operand::Node(_)))
    }

    /// Evaluates the outputs at `inputs` by interpreting the nodes in order. This is the reference the
    /// emitted code and the simplifications are checked against. Returns `None` when
    /// `inputs.len() != n_inputs`.
    pub fn eval(&self, inputs: &[f64]) -> Option<Vec<f64>> {
        if inputs.len() != self.n_inputs {
            return None;
        }
        let mut v = Vec::with_capacity(self.nodes.len());
        for node in &self.nodes {
            let value = match *node {
                Node::Input(i) => inputs[i as usize],
                Node::Const(bits) => f64::from_bits(bits),
                Node::Unary(op, a) => op.apply(v[a as usize]),
                Node::Binary(op, a, b) => op.apply(v[a as usize], v[b as usize]),
                Node::Powi(a, n) => f64::powi(v[a as usize], n),
                Node::Powf(a, c) => f64::powf(v[a as usize], f64::from_bits(c)),
                Node::Log(a, c) => f64::log(v[a as usize], f64::from_bits(c)),
            };
            v.push(value);
        }
        Some(
            self.outputs
                .iter()
                .map(|o| match *o {
                    Operand::Node(id) => v[id as usize],
                    Operand::Const(c) => c,
                })
                .collect(),
        )
    }

    /// Dead-code removal: the graph of the outputs `keep` (indices into [`Graph::outputs`], in the order
    /// given) with every node they do not reach removed and the rest renumbered, order preserved.
    /// Inputs are always kept so that input numbering stays meaningful. Indices out of range are skipped.
    pub fn pruned(&self, keep: &[usize]) -> Graph {
        let outputs: Vec<Operand> = keep
            .iter()
            .filter_map(|&i| self.outputs.get(i).copied())
            .collect();
        let mut live = vec![false; self.nodes.len()];
        for o in &outputs {
            if let Operand::Node(id) = o {
                live[*id as usize] = true;
            }
        }
        for idx in (0..self.nodes.len()).rev() {
            if live[idx] {
                for a in self.nodes[idx].operands() {
                    live[a as usize] = true;
                }
            } else if matches!(self.nodes[idx], Node::Input(_)) {
                live[idx] = true;
            }
        }
        let mut new_id = vec![NodeId::MAX; self.nodes.len()];
        let mut nodes = Vec::with_capacity(live.iter().filter(|l| **l).count());
        for (idx, node) in self.nodes.iter().enumerate() {
            if live[idx] {
                new_id[idx] = nodes.len() as NodeId;
                nodes.push(node.with_operands(|a| new_id[a as usize]));
            }
        }
        let outputs = outputs
            .into_iter()
            .map(|o| match o {
                Operand::Node(id) => Operand::Node(new_id[id as usize]),
                c => c,
            })
            .collect();
        Graph {
            nodes,
            n_inputs: self.n_inputs,
            outputs,
            recorded_ops: self.recorded_ops,
            frozen_comparisons: self.frozen_comparisons,
        }
    }

    /// The same computation with every division by a non-constant `d` turned into a product with
    /// `d.recip()`, one reciprocal per divisor: a division takes several times the throughput of a
    /// multiplication, and a factored mass matrix divides every right-hand side by the same diagonal
    /// (HyQ's `f_jac`: about 1,400 divisions by 18 pivots). `a * d.recip()` may differ from `a / d` in
    /// the last bit. The rule is applied to every division alike (by a constant too: its reciprocal
    /// is a literal), so a subexpression gives the same bits in every graph it occurs in.
    pub fn with_reciprocals(&self) -> Graph {
        let mut r = Recorder::new(self.n_inputs, true, 0);
        let mut new_id = vec![NodeId::MAX; self.nodes.len()];
        for (idx, node) in self.nodes.iter().enumerate() {
            new_id[idx] = match *node {
                Node::Input(i) => r.inputs[i as usize],
                Node::Binary(Binary::Div, a, d) => {
                    let inv = match self.nodes[d as usize] {
                        Node::Const(bits) => r.constant(f64::from_bits(bits).recip()),
                        _ => r.push(Node::Unary(Unary::Recip, new_id[d as usize])),
                    };
                    if self.nodes[a as usize] == Node::Const(1f64.to_bits()) {
                        inv
                    } else {
                        r.push(Node::Binary(Binary::Mul, new_id[a as usize], inv))
                    }
                }
                n => r.push(n.with_operands(|a| new_id[a as usize])),
            };
        }
        let outputs = self
            .outputs
            .iter()
            .map(|o| match *o {
                Operand::Node(id) => Operand::Node(new_id[id as usize]),
                c => c,
            })
            .collect();
        Graph {
            nodes: r.nodes,
            n_inputs: self.n_inputs,
            outputs,
            recorded_ops: self.recorded_ops,
            frozen_comparisons: self.frozen_comparisons,
        }
    }

    /// How many times each node is read (by other nodes and by outputs).
    pub fn use_counts(&self) -> Vec<u32> {
        let mut uses = vec![0u32; self.nodes.len()];
        for node in &self.nodes {
            for a in node.operands() {
                uses[a as usize] += 1;
            }
        }
        for o in &self.outputs {
            if let Operand::Node(id) = o {
                uses[*id as usize] += 1;
            }
        }
        uses
    }
}

/// The recording side: nodes with hash-consing, used by the tracer while a trace is open.
pub(crate) struct Recorder {
    pub(crate) nodes: Vec<Node>,
    lookup: HashMap<Node, NodeId>,
    /// Node id of input `i`.
    pub(crate) inputs: Vec<NodeId>,
    /// `false` records every operation as its own node (no folding, no sharing): the reference the
    /// simplifications are tested against.
    pub(crate) simplify: bool,
    /// Number of this trace (tracers carry it, so that a stale one is detected).
    pub(crate) generation: u32,
    pub(crate) recorded_ops: usize,
    pub(crate) frozen_comparisons: usize,
    /// First problem met while tracing (reported when the trace closes).
    pub(crate) error: Option<super::TraceError>,
}

impl Recorder {
    pub(crate) fn new(n_inputs: usize, simplify: bool, generation: u32) -> Self {
        let mut r = Recorder {
            nodes: Vec::new(),
            lookup: HashMap::new(),
            inputs: Vec::with_capacity(n_inputs),
            simplify,
            generation,
            recorded_ops: 0,
            frozen_comparisons: 0,
            error: None,
        };
        for i in 0..n_inputs {
            let id = r.push(Node::Input(i as u32));
            r.inputs.push(id);
        }
        r
    }

    /// Adds `node`, or returns the existing identical node (hash-consing) when simplifying.
    pub(crate) fn push(&mut self, node: Node) -> NodeId {
        if self.simplify {
            if let Some(&id) = self.lookup.get(&node) {
                return id;
            }
        }
        let id = self.nodes.len() as NodeId;
        self.nodes.push(node);
        if self.simplify {
            self.lookup.insert(node, id);
        }
        id
    }

    /// The node of constant `c`; NaN is recorded as an error (and stands in as a zero).
    pub(crate) fn constant(&mut self, c: f64) -> NodeId {
        if c.is_nan() {
            self.fail(super::TraceError::NanConstant);
            return self.push(Node::Const(0f64.to_bits()));
        }
        self.push(Node::Const(c.to_bits()))
    }

    pub(crate) fn fail(&mut self, e: super::TraceError) {
        if self.error.is_none() {
            self.error = Some(e);
        }
    }
}
