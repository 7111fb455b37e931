//! Graph -> Rust: straight-line functions built with `quote`, parsed with `syn` and formatted with
//! `prettyplease`.
//!
//! Every operation becomes one `let`. Outputs are written into the caller's fixed-size arrays:
//! `xdot: &mut [f64; NX]`, `a: &mut [[f64; NX]; NX]` and `b: &mut [[f64; NX]; NU]`, column-major
//! (`a[j][i]` is dA_i/dx_j), which is exactly the storage of nalgebra's `SMatrix` (`m.data.0`), so the
//! solver's matrices are filled in place with no copy and no allocation.
//!
//! Large graphs are split: the operations are cut, in order, into pieces of at most `split` statements,
//! each an `#[inline(never)]` function. A value computed in one piece and read in a later one travels
//! through a stack workspace `w` owned by the entry function; everything else stays in `let`s. This keeps
//! each function small enough for LLVM (whose optimisation time grows faster than linearly in function
//! size, and whose DWARF emission overflows its stack on ~7,000-statement functions with full debug info),
//! while the workspace stays limited to the values that actually cross a cut.
//!
//! Large straight-line functions run at the rate the CPU fetches their instructions, so emission
//! shortens them: divisions become products with a shared reciprocal ([`Graph::with_reciprocals`]),
//! negations fold into their readers and products into multiply-adds ([`Form`]), and a function with
//! multiply-adds gets a portable and an `avx2,fma` instance chosen at run time (see [`function`]).
//! A model that defers its final linear solves ([`crate::DeferredSolve`], the robots' mass-matrix
//! solves of every Jacobian column) gets them as one small loop over the columns instead, four (AVX2)
//! or two (SSE2) columns per vector register ([`SolvePlan`]): HyQ's 46 solves were 6.8k of 25.8k
//! statements and run in about 1 us as a kernel against about 2.2 us inline.

use crate::derive::Layout;
use crate::trace::{Binary, Graph, Node, NodeId, Operand, Unary};
use proc_macro2::{Ident, Literal, TokenStream};
use quote::{format_ident, quote};
use std::str::FromStr;

/// Which output block an emitted function writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Block {
    F,
    A,
    B,
    /// The factor of a deferred solve ([`SolvePlan`]): a local array of the entry function, not a
    /// parameter.
    Factor,
}

impl Block {
    fn param(self) -> Ident {
        match self {
            Block::F => format_ident!("xdot"),
            Block::A => format_ident!("a"),
            Block::B => format_ident!("b"),
            Block::Factor => format_ident!("fac"),
        }
    }
}

/// The block entry's parameter for a block: K references, one per input.
fn block_param(b: Block) -> Ident {
    match b {
        Block::F => format_ident!("xdots"),
        Block::A => format_ident!("a_s"),
        Block::B => format_ident!("b_s"),
        Block::Factor => format_ident!("facs"),
    }
}

/// Size figures of one emitted function (for the report).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FunctionStats {
    /// `let` statements (one per operation).
    pub statements: usize,
    /// Of those, multiply-adds (`a * b + c` in one statement, fused on CPUs with FMA).
    pub fused: usize,
    /// Pieces it was split into (1 when not split).
    pub pieces: usize,
    /// Size of the workspace carrying values between pieces (slots are reused once their last reader
    /// has run).
    pub workspace: usize,
    /// Jacobian columns finished by the emitted solve kernel (`SolvePlan`; 0 without one).
    pub solve_columns: usize,
    /// Statements of that kernel for one column (the FMA instance runs them on four columns at once).
    pub solve_statements: usize,
    /// Inputs whose sine and cosine come from one batched `sin_cos` call at the start (`function`).
    pub trig_inputs: usize,
    /// Whether `name_block` was emitted (see `function`'s `block`).
    pub block: bool,
}

/// A deferred solve ([`crate::DeferredSolve`]) as the emitter finishes it: the graph's outputs are
/// f, A, B, then the factor; the columns listed (A's `0..nx`, then B's as `nx + k`) are solved in
/// place at rows `row..row + n` after the straight-line code has run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct SolvePlan {
    pub spec: crate::DeferredSolve,
    pub columns: Vec<usize>,
}

impl SolvePlan {
    /// The plan for `graph` (outputs in [`Layout`] order then the factor): every column with a
    /// right-hand side that is not structurally zero (a zero one solves to zero, which it already is).
    pub fn new(spec: crate::DeferredSolve, graph: &Graph, layout: Layout) -> SolvePlan {
        let nx = layout.nx;
        let rows = spec.row..spec.row + spec.n;
        let columns = (0..nx + layout.nu)
            .filter(|&j| {
                rows.clone().any(|i| {
                    let k = nx + j * nx + i;
                    !matches!(graph.outputs()[k], Operand::Const(c) if c == 0.0)
                })
            })
            .collect();
        SolvePlan { spec, columns }
    }
}

/// The solve kernel of `name` for `plan`: `name_solve_plain` (one column at a time, any CPU) and, for
/// generic (`FMA`) code on x86-64, `name_solve_fma`, which runs four columns at once in AVX2 lanes.
/// Entries of `U` that the graph leaves as constant zeros are skipped: a kinematic tree's factor
/// has none across branches. Returns the items and the statements per column.
///
/// Each column's solve is a chain of dependent multiply-adds, so the vector kernel orders each
/// row's terms so that the unknown just computed comes last (the others can start early) and
/// gathers the lanes straight from the four columns (staging them through memory stalls on store
/// forwarding).
fn solve_items(
    name: &str,
    plan: &SolvePlan,
    graph: &Graph,
    layout: Layout,
    generic: bool,
    lanes: bool,
) -> (TokenStream, usize) {
    let (nx, nu) = (layout.nx, layout.nu);
    let (n, row) = (plan.spec.n, plan.spec.row);
    let base = nx * (1 + nx + nu);
    let nonzero = |i: usize, j: usize| {
        let k = base + crate::DeferredSolve::u_index(i, j);
        !matches!(graph.outputs()[k], Operand::Const(c) if c == 0.0)
    };
    let lit = Literal::usize_unsuffixed;
    let diag = |i: usize| lit(n * (n - 1) / 2 + i);
    let u_at = |i: usize, j: usize| lit(crate::DeferredSolve::u_index(i, j));
    // Scalar solve of one column, in the order of the generic code.
    let mut scalar = Vec::new();
    for i in (0..n).rev() {
        for k in (i + 1)..n {
            if nonzero(k, i) {
                let (ci, ck, p) = (lit(row + i), lit(row + k), u_at(k, i));
                scalar.push(quote!(c[#ci] -= fac[#p] * c[#ck];));
            }
        }
    }
    for i in 0..n {
        let (ci, d) = (lit(row + i), diag(i));
        scalar.push(quote!(c[#ci] *= fac[#d];));
    }
    for i in 0..n {
        for j in 0..i {
            if nonzero(i, j) {
                let (ci, cj, p) = (lit(row + i), lit(row + j), u_at(i, j));
                scalar.push(quote!(c[#ci] -= fac[#p] * c[#cj];));
            }
        }
    }
    let per_column = scalar.len();
    let nxl = lit(nx);
    let nul = lit(nu);
    let nfl = lit(plan.spec.factor_len());
    let cols: Vec<Literal> = plan.columns.iter().map(|&j| lit(j)).collect();
    let ncols = lit(plan.columns.len());
    let plain = format_ident!("{}_solve_plain", name);
    let doc = format!(
        " Finishes `{name}`: maps each column's `r` to `U^-1 E U^-T r` in place at rows {row}..{}          of the listed columns of `a` (then `b` as `{nx} + k`), with the factor `fac` the          straight-line code computed.",
        row + n
    );
    let mut items = quote! {
        #[doc = #doc]
        #[cfg(not(target_arch = "x86_64"))]
        #[inline(never)]
        fn #plain(fac: &[f64; #nfl], a: &mut [[f64; #nxl]; #nxl], b: &mut [[f64; #nxl]; #nul]) {
            const COLUMNS: [usize; #ncols] = [#(#cols),*];
            for &j in &COLUMNS {
                let c = if j < #nxl { &mut a[j] } else { &mut b[j - #nxl] };
                #(#scalar)*
            }
        }
    };
    if !plan.columns.is_empty() {
        // x86-64 always has SSE2: the portable instance solves two columns at once with separate
        // multiplies and subtractions (rounded as the scalar code rounds them).
        let sse2 = lanes_kernel(plan, Lanes::Sse2, nx, &nonzero);
        let name_sse2 = format_ident!("{}_solve_sse2", name);
        let doc = format!(
            " `{name}_solve_plain` on two columns at once (SSE2 lanes), for x86-64. Its raw \
             pointers stay in bounds: every column index is below {} and every row below {nx} \
             (the tracer checks the model's deferred solve against its states).",
            nx + nu
        );
        items.extend(quote! {
            #[doc = #doc]
            #[cfg(target_arch = "x86_64")]
            #[inline(never)]
            fn #name_sse2(fac: &[f64; #nfl], a: &mut [[f64; #nxl]; #nxl], b: &mut [[f64; #nxl]; #nul]) {
                #sse2
            }
        });
        if generic {
            let avx = lanes_kernel(plan, Lanes::Avx2Fma, nx, &nonzero);
            let vector = format_ident!("{}_solve_fma", name);
            let vdoc = format!(
                " `{name}_solve_plain` on four columns at once (AVX2 lanes, fused multiply-adds), \
                 its raw pointers in bounds as in `{name}_solve_sse2`."
            );
            let fma = fma_attrs();
            items.extend(quote! {
                #[doc = #vdoc]
                #fma
                #[inline(never)]
                fn #vector(fac: &[f64; #nfl], a: &mut [[f64; #nxl]; #nxl], b: &mut [[f64; #nxl]; #nul]) {
                    #avx
                }
            });
        }
        if generic && lanes {
            let v = |i: usize| format_ident!("v{}", i);
            let body = vector_solve_ops(n, &nonzero)
                .into_iter()
                .map(|op| match op {
                    SolveOp::Update { i, k, p } => {
                        let (vi, vk, p) = (v(i), v(k), lit(p));
                        quote!(#vi = V::fma(V::neg(fac[#p]), #vk, #vi);)
                    }
                    SolveOp::Scale { i, d } => {
                        let (vi, d) = (v(i), lit(d));
                        quote!(#vi = V::mul(fac[#d], #vi);)
                    }
                });
            let loads = (0..n).map(|i| {
                let (vi, r) = (v(i), lit(row + i));
                quote!(let mut #vi = c[#r];)
            });
            let stores = (0..n).map(|i| {
                let (vi, r) = (v(i), lit(row + i));
                quote!(c[#r] = #vi;)
            });
            let lanes = format_ident!("{}_solve_lanes", name);
            let ldoc = format!(
                " `{name}_solve_fma`'s operations, in its order, on one column of four states' \
                 lanes at a time (the lane instance's solve)."
            );
            let fma = fma_attrs();
            items.extend(quote! {
                #[doc = #ldoc]
                #fma
                #[inline(never)]
                fn #lanes(fac: &[V; #nfl], a: &mut [[V; #nxl]; #nxl], b: &mut [[V; #nxl]; #nul]) {
                    const COLUMNS: [usize; #ncols] = [#(#cols),*];
                    for &j in &COLUMNS {
                        let c = if j < #nxl { &mut a[j] } else { &mut b[j - #nxl] };
                        #(#loads)*
                        #(#body)*
                        #(#stores)*
                    }
                }
            });
        }
    }
    (items, per_column)
}

/// The vector units a solve kernel runs on.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Lanes {
    /// Two columns per `__m128d`, multiply then subtract.
    Sse2,
    /// Four columns per `__m256d`, fused.
    Avx2Fma,
}

/// One operation of a vectorised solve: v_i -= fac[p] v_k, or v_i *= fac[d].
enum SolveOp {
    Update { i: usize, k: usize, p: usize },
    Scale { i: usize, d: usize },
}

/// The operations of one column's solve as the vector kernels run them (unknowns `0..n` of the
/// deferred solve): the terms of each row ordered so that the unknown just computed comes last.
fn vector_solve_ops(n: usize, nonzero: &dyn Fn(usize, usize) -> bool) -> Vec<SolveOp> {
    let u_at = crate::DeferredSolve::u_index;
    let mut ops = Vec::new();
    for i in (0..n).rev() {
        for k in ((i + 1)..n).rev().filter(|&k| nonzero(k, i)) {
            ops.push(SolveOp::Update {
                i,
                k,
                p: u_at(k, i),
            });
        }
    }
    ops.extend((0..n).map(|i| SolveOp::Scale {
        i,
        d: n * (n - 1) / 2 + i,
    }));
    for i in 0..n {
        for j in (0..i).filter(|&j| nonzero(i, j)) {
            ops.push(SolveOp::Update {
                i,
                k: j,
                p: u_at(i, j),
            });
        }
    }
    ops
}

/// The body of a solve kernel on SIMD lanes, one column per lane: the columns go in groups of
/// `lanes` (the last group repeats its last column, whose result is then written twice, alike),
/// each group gathered from its columns, solved in registers and scattered back. Each row's terms
/// are ordered so that the unknown computed last is used last: the solve is a chain of dependent
/// multiply-adds, and the other terms can then start early. Gathering straight from the columns
/// matters too: staging the lanes through memory stalls on store forwarding.
fn lanes_kernel(
    plan: &SolvePlan,
    kind: Lanes,
    nx: usize,
    nonzero: &dyn Fn(usize, usize) -> bool,
) -> TokenStream {
    let (n, row) = (plan.spec.n, plan.spec.row);
    let lit = Literal::usize_unsuffixed;
    let nxl = lit(nx);
    let width = match kind {
        Lanes::Sse2 => 2,
        Lanes::Avx2Fma => 4,
    };
    let mut groups: Vec<Vec<usize>> = Vec::new();
    for chunk in plan.columns.chunks(width) {
        let mut g = vec![chunk[chunk.len() - 1]; width];
        g[..chunk.len()].copy_from_slice(chunk);
        groups.push(g);
    }
    let ng = lit(groups.len());
    let wl = lit(width);
    let group_lits = groups.iter().map(|g| {
        let g = g.iter().map(|&j| lit(j));
        quote!([#(#g),*])
    });
    let v = |i: usize| format_ident!("v{}", i);
    let c = |l: usize| format_ident!("c{}", l);
    let (vty, splat, mul) = match kind {
        Lanes::Sse2 => (quote!(__m128d), quote!(_mm_set1_pd), quote!(_mm_mul_pd)),
        Lanes::Avx2Fma => (
            quote!(__m256d),
            quote!(_mm256_set1_pd),
            quote!(_mm256_mul_pd),
        ),
    };
    // v_i -= fac[p] * v_k
    let update = |vi: &Ident, vk: &Ident, p: Literal| match kind {
        Lanes::Sse2 => quote!(#vi = _mm_sub_pd(#vi, _mm_mul_pd(_mm_set1_pd(fac[#p]), #vk));),
        Lanes::Avx2Fma => quote!(#vi = _mm256_fnmadd_pd(_mm256_set1_pd(fac[#p]), #vk, #vi);),
    };
    let mut body = Vec::new();
    for l in 0..width {
        let (cl, ll) = (c(l), lit(l));
        body.push(quote! {
            let #cl: *mut f64 = if g[#ll] < #nxl { pa.add(g[#ll]) } else { pb.add(g[#ll] - #nxl) }.cast();
        });
    }
    for i in 0..n {
        let (vi, ri) = (v(i), lit(row + i));
        let gather = match kind {
            Lanes::Sse2 => quote!(_mm_set_pd(*c1.add(#ri), *c0.add(#ri))),
            Lanes::Avx2Fma => {
                quote!(_mm256_set_pd(*c3.add(#ri), *c2.add(#ri), *c1.add(#ri), *c0.add(#ri)))
            }
        };
        body.push(quote!(let mut #vi = #gather;));
    }
    for op in vector_solve_ops(n, nonzero) {
        body.push(match op {
            SolveOp::Update { i, k, p } => update(&v(i), &v(k), lit(p)),
            SolveOp::Scale { i, d } => {
                let (vi, d) = (v(i), lit(d));
                quote!(#vi = #mul(#splat(fac[#d]), #vi);)
            }
        });
    }
    for i in 0..n {
        let (vi, ri) = (v(i), lit(row + i));
        let stores = (0..width).map(|l| {
            let (cl, ll) = (c(l), lit(l));
            quote!(*#cl.add(#ri) = t[#ll];)
        });
        body.push(quote! {
            let t = ::core::mem::transmute::<#vty, [f64; #wl]>(#vi);
            #(#stores)*
        });
    }
    quote! {
        use ::core::arch::x86_64::*;
        const GROUPS: [[usize; #wl]; #ng] = [#(#group_lits),*];
        let (pa, pb) = (a.as_mut_ptr(), b.as_mut_ptr());
        for g in &GROUPS {
            // SAFETY: the generator lists only columns below NX + NU, so each pointer is a column
            // of `a` or `b` (borrowed mutably here) and every row read or written is below NX;
            // a vector register is its `f64` lanes, lowest first.
            unsafe {
                #(#body)*
            }
        }
    }
}

/// A float literal that round-trips exactly; infinities become `f64::INFINITY` (a literal cannot
/// express them, and `Literal::f64_suffixed` panics on them), negative values are parenthesised so that
/// they are atoms in any position.
pub(crate) fn float(c: f64) -> TokenStream {
    if c.is_nan() {
        return quote!(f64::NAN);
    }
    if c.is_infinite() {
        return if c > 0.0 {
            quote!(f64::INFINITY)
        } else {
            quote!(f64::NEG_INFINITY)
        };
    }
    let magnitude = c.abs();
    // `{:?}` is the shortest representation that parses back to the same bits, in exponent form for
    // very large or small magnitudes; it is always a valid Rust float literal once suffixed.
    let lit = match Literal::from_str(&format!("{magnitude:?}f64")) {
        Ok(lit) => quote!(#lit),
        // Unreachable for finite values; still emit correct code rather than panic.
        Err(_) => {
            let bits = Literal::u64_suffixed(magnitude.to_bits());
            quote!(f64::from_bits(#bits))
        }
    };
    if c.is_sign_negative() {
        quote!((-#lit))
    } else {
        lit
    }
}

/// [`float`] without the parentheses around a negative value, for function arguments.
fn float_arg(c: f64) -> TokenStream {
    if c.is_finite() && c.is_sign_negative() {
        let m = float(-c);
        quote!(-#m)
    } else {
        float(c)
    }
}

/// Which parameters a piece reads or writes.
#[derive(Default, Clone, Copy)]
struct Uses {
    x: bool,
    u: bool,
    sin: bool,
    cos: bool,
    w_read: bool,
    w_write: bool,
    out: [bool; 4],
}

impl Uses {
    fn merge(&mut self, o: Uses) {
        self.x |= o.x;
        self.u |= o.u;
        self.sin |= o.sin;
        self.cos |= o.cos;
        self.w_read |= o.w_read;
        self.w_write |= o.w_write;
        for k in 0..4 {
            self.out[k] |= o.out[k];
        }
    }
}

fn block_slot(b: Block) -> usize {
    match b {
        Block::F => 0,
        Block::A => 1,
        Block::B => 2,
        Block::Factor => 3,
    }
}

/// How one statement computes its node. Negations are folded into the operation that reads them
/// where that is exact (`a + -b` is `a - b`, `-a * b + c` is `c - a * b`, `-a * 2` is `a * -2`), and
/// an add or subtract with a product operand becomes a multiply-add. Every rewrite depends only on the
/// node and its operands, never on how often a value is read elsewhere: a subexpression is then
/// emitted alike in every graph it occurs in, so `f` and the f inside `f_jac` (one computation in
/// both traces) stay bit for bit equal, as do split and unsplit code.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Form {
    /// The node's own operation on its own operands.
    Node,
    /// `a op b`; a negation flag only ever applies to a constant (folded into the literal).
    Bin {
        op: Binary,
        a: NodeId,
        b: NodeId,
        neg_a: bool,
        neg_b: bool,
    },
    /// `±(a * b) ± c` as one multiply-add (`neg_ab`: the product is subtracted, `neg_c`: the
    /// addend).
    MulAdd {
        a: NodeId,
        b: NodeId,
        c: NodeId,
        neg_ab: bool,
        neg_c: bool,
    },
}

impl Form {
    /// The nodes the statement reads.
    fn reads(self, node: &Node) -> Vec<NodeId> {
        match self {
            Form::Node => node.operands().collect(),
            Form::Bin { a, b, .. } => vec![a, b],
            Form::MulAdd { a, b, c, .. } => vec![a, b, c],
        }
    }
}

/// A hash of each node's expression tree, independent of node numbering and of the operand order of
/// commutative operations: equal expressions in two graphs get equal shapes. (Its own mixing
/// function rather than std's hasher, whose algorithm may change between Rust releases: the emitted
/// code must not.)
fn shapes(nodes: &[Node]) -> Vec<u64> {
    fn mix(h: u64, v: u64) -> u64 {
        let x = (h ^ v).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        (x ^ (x >> 31)).wrapping_mul(0xBF58_476D_1CE4_E5B9) ^ (x >> 29)
    }
    let mut s: Vec<u64> = Vec::with_capacity(nodes.len());
    for n in nodes {
        let h = match *n {
            Node::Input(i) => mix(1, u64::from(i)),
            Node::Const(bits) => mix(2, bits),
            Node::Unary(op, a) => mix(mix(3, op as u64), s[a as usize]),
            Node::Binary(op, a, b) => {
                let (sa, sb) = (s[a as usize], s[b as usize]);
                let (sa, sb) = if matches!(op, Binary::Add | Binary::Mul) && sb < sa {
                    (sb, sa)
                } else {
                    (sa, sb)
                };
                mix(mix(mix(4, op as u64), sa), sb)
            }
            Node::Powi(a, e) => mix(mix(5, e as u64), s[a as usize]),
            Node::Powf(a, e) => mix(mix(6, e), s[a as usize]),
            Node::Log(a, e) => mix(mix(7, e), s[a as usize]),
        };
        s.push(h);
    }
    s
}

/// The [`Form`] of every node, and which operations must be emitted: those the outputs reach through
/// the forms' reads (a product read only by multiply-adds, or a negation only by operations that
/// absorbed it, is not).
fn forms(nodes: &[Node], outputs: &[Operand]) -> (Vec<Form>, Vec<bool>) {
    let strip = |id: NodeId| match nodes[id as usize] {
        Node::Unary(Unary::Neg, y) => (y, true),
        _ => (id, false),
    };
    let is_const = |id: NodeId| matches!(nodes[id as usize], Node::Const(_));
    let product = |id: NodeId| match nodes[id as usize] {
        Node::Binary(Binary::Mul, a, b) => Some((a, b)),
        _ => None,
    };
    let shape = shapes(nodes);
    let form = |n: &Node| -> Form {
        match *n {
            Node::Binary(op @ (Binary::Add | Binary::Sub), p, q) => {
                let ((pp, sp), (qq, sq)) = (strip(p), strip(q));
                let sq = sq != (op == Binary::Sub);
                // An operand that is a product (after its negation) becomes the product; of two, the
                // one of smaller shape, not the first: hash-consing orders operands by node number,
                // which differs between graphs.
                let mut pair = [(pp, sp, qq, sq), (qq, sq, pp, sp)];
                if shape[qq as usize] < shape[pp as usize] {
                    pair.swap(0, 1);
                }
                let fused = pair
                    .into_iter()
                    .find_map(|(m, sm, c, sc)| product(m).map(|ab| (ab, sm, c, sc)));
                if let Some(((a, b), sm, c, sc)) = fused {
                    let ((a, sa), (b, sb)) = (strip(a), strip(b));
                    return Form::MulAdd {
                        a,
                        b,
                        c,
                        neg_ab: sm != (sa != sb),
                        neg_c: sc,
                    };
                }
                let bin = |op, a, b| Form::Bin {
                    op,
                    a,
                    b,
                    neg_a: false,
                    neg_b: false,
                };
                match (sp, sq) {
                    (false, false) => bin(Binary::Add, pp, qq),
                    (false, true) => bin(Binary::Sub, pp, qq),
                    (true, false) => bin(Binary::Sub, qq, pp),
                    // -p - q: one negation stays.
                    (true, true) => bin(Binary::Sub, p, qq),
                }
            }
            Node::Binary(Binary::Mul, p, q) => {
                let ((pp, sp), (qq, sq)) = (strip(p), strip(q));
                match (sp, sq) {
                    (false, false) => Form::Node,
                    (true, true) => Form::Bin {
                        op: Binary::Mul,
                        a: pp,
                        b: qq,
                        neg_a: false,
                        neg_b: false,
                    },
                    // One negation moves into a constant factor.
                    _ if is_const(pp) || is_const(qq) => Form::Bin {
                        op: Binary::Mul,
                        a: pp,
                        b: qq,
                        neg_a: is_const(pp) && sp != sq,
                        neg_b: !is_const(pp) && sp != sq,
                    },
                    _ => Form::Node,
                }
            }
            _ => Form::Node,
        }
    };
    let forms: Vec<Form> = nodes.iter().map(form).collect();
    let mut needed = vec![false; nodes.len()];
    for o in outputs {
        if let Operand::Node(id) = o {
            needed[*id as usize] = true;
        }
    }
    for i in (0..nodes.len()).rev() {
        if needed[i] && nodes[i].is_op() {
            for r in forms[i].reads(&nodes[i]) {
                needed[r as usize] = true;
            }
        }
    }
    (forms, needed)
}

/// The attributes of an instance compiled for fused multiply-add: AVX2 and FMA (`mul_add` is then one
/// `vfmadd` and every operation has the three-operand VEX form), x86-64 only.
fn fma_attrs() -> TokenStream {
    quote! {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
    }
}

/// The file-level import of the batched sine and cosine; emit once per file when any function has
/// [`FunctionStats::trig_inputs`] > 0.
pub(crate) fn trig_support() -> TokenStream {
    quote!(
        use ::gnms_solver::kernels::sin_cos;
    )
}

/// The file-level import of the lane type of [`function`]s' lane instances; emit once per file when
/// any function has [`FunctionStats::block`].
pub(crate) fn lanes_support() -> TokenStream {
    quote! {
        #[cfg(target_arch = "x86_64")]
        use ::gnms_solver::kernels::lanes::F64x4 as V;
    }
}

/// File-level imports of the helpers that [`function`]s with multiply-adds call (they live in
/// `gnms_solver::kernels`, which generated code depends on anyway); emit once per file when any
/// function has [`FunctionStats::fused`] > 0.
pub(crate) fn fma_support() -> TokenStream {
    quote! {
        use ::gnms_solver::kernels::madd;
        #[cfg(target_arch = "x86_64")]
        use ::gnms_solver::kernels::fma_available;
    }
}

// Guards rather than float patterns: they state the IEEE comparison (-0.0 == 0.0) explicitly.
#[allow(clippy::redundant_guards)]
/// Emits `pub fn name(x, u, <blocks>)` computing the outputs of `graph`, which must be the outputs of
/// `blocks` in [`Layout`] order (f, then A column-major, then B column-major).
///
/// When the graph has multiply-adds (see [`Form`]), the body is emitted once, generic over
/// `const FMA: bool`, and instantiated twice: `name_plain` (separate multiply and add, any CPU) and,
/// on x86-64, `name_fma` (compiled with `avx2,fma`); `name` picks one at run time. Every piece of a
/// split function gets its own pair of instances, since a target feature does not reach into a
/// function that is not inlined.
///
/// The sines and cosines of inputs (a robot's joint angles) are computed together by one call of
/// `gnms_solver::kernels::sin_cos` at the start of the entry, in SIMD lanes rather than one libm call
/// each; their statements read the arrays `sin` and `cos` it returns (handed to the pieces that read
/// them).
///
/// With `block`, a split function with multiply-adds also gets `name_block::<K>`: the same outputs at
/// K inputs, bit for bit. With FMA it runs each four inputs through `name_lanes`, a lane instance
/// whose every value is a [`gnms_solver::kernels::lanes::F64x4`] of four inputs' values (the same
/// statements on AVX registers, pieces and solve kernel alike), and the rest one by one. HyQ's
/// f_jac: 6.4-7.1 us one by one, 4.8-4.9 us per state when each piece ran for four inputs before
/// the next (the block's former body, which fetched the code once per four), 3.0-3.3 us in lanes.
#[allow(clippy::too_many_arguments)]
pub(crate) fn function(
    name: &str,
    doc: &str,
    graph: &Graph,
    layout: Layout,
    blocks: &[Block],
    split: usize,
    solve: Option<&SolvePlan>,
    block: bool,
) -> (TokenStream, FunctionStats) {
    let nx = layout.nx;
    let split = split.max(1);
    let factor_len = solve.map_or(0, |p| p.spec.factor_len());
    let graph = &graph.with_reciprocals();
    let nodes = graph.nodes();
    let (forms, needed) = forms(nodes, graph.outputs());
    let emitted = |i: usize| nodes[i].is_op() && needed[i];
    // Ordinal of each emitted statement and the piece it belongs to.
    let mut ord = vec![usize::MAX; nodes.len()];
    let mut n_ops = 0;
    let mut n_fused = 0;
    for i in 0..nodes.len() {
        if emitted(i) {
            ord[i] = n_ops;
            n_ops += 1;
            n_fused += usize::from(matches!(forms[i], Form::MulAdd { .. }));
        }
    }
    let pieces = n_ops.div_ceil(split).max(1);
    let piece_of = |id: usize| ord[id] / split;
    // A deferred solve needs the factor array in the entry, which the pieces fill.
    let single = pieces == 1 && solve.is_none();
    let generic = n_fused > 0;
    let block = block && generic && !single;

    // The inputs of the batched sine and cosine (in input order, so that `sin[k]` reads along the
    // `angles` array), and each batched node's index in it.
    let batched = |i: usize| match nodes[i] {
        Node::Unary(op @ (Unary::Sin | Unary::Cos), a) if emitted(i) => match nodes[a as usize] {
            Node::Input(k) => Some((op, k)),
            _ => None,
        },
        _ => None,
    };
    let batch: Vec<Option<(Unary, u32)>> = (0..nodes.len()).map(batched).collect();
    let mut trig_inputs: Vec<u32> = batch.iter().flatten().map(|&(_, k)| k).collect();
    trig_inputs.sort_unstable();
    trig_inputs.dedup();
    let mut trig_of = vec![usize::MAX; nodes.len()];
    let (mut any_sin, mut any_cos) = (false, false);
    for (slot, b) in trig_of.iter_mut().zip(&batch) {
        if let Some((op, k)) = *b {
            *slot = trig_inputs.partition_point(|&j| j < k);
            any_sin |= op == Unary::Sin;
            any_cos |= op == Unary::Cos;
        }
    }

    // Output targets: (lvalue, block) for each graph output.
    let mut targets = Vec::with_capacity(graph.outputs().len());
    for &blk in blocks {
        let len = match blk {
            Block::F => nx,
            Block::A => nx * nx,
            Block::B => nx * layout.nu,
            Block::Factor => factor_len,
        };
        let p = blk.param();
        for k in 0..len {
            let lv = if matches!(blk, Block::F | Block::Factor) {
                let i = Literal::usize_unsuffixed(k);
                quote!(#p[#i])
            } else {
                let (j, i) = (
                    Literal::usize_unsuffixed(k / nx),
                    Literal::usize_unsuffixed(k % nx),
                );
                quote!(#p[#j][#i])
            };
            targets.push((lv, blk));
        }
    }

    // Workspace slots for values read in a later piece than the one computing them.
    let mut slot = vec![usize::MAX; nodes.len()];
    let mut n_slots = 0;
    if !single {
        let mut needs = vec![false; nodes.len()];
        let mut last_use = vec![0usize; nodes.len()];
        for i in (0..nodes.len()).filter(|&i| emitted(i)) {
            for a in forms[i].reads(&nodes[i]) {
                let a = a as usize;
                if emitted(a) && piece_of(a) != piece_of(i) {
                    needs[a] = true;
                    last_use[a] = last_use[a].max(piece_of(i));
                }
            }
        }
        // A slot is busy from the piece that writes it to the last piece that reads it; after that it
        // is reused (smallest free slot first, so the assignment is deterministic).
        let mut free = std::collections::BTreeSet::new();
        let mut release: Vec<Vec<usize>> = vec![Vec::new(); pieces + 1];
        let mut released_through = 0;
        for (i, need) in needs.iter().enumerate() {
            if !*need {
                continue;
            }
            let c = piece_of(i);
            while released_through <= c {
                free.extend(release[released_through].drain(..));
                released_through += 1;
            }
            let s = match free.pop_first() {
                Some(s) => s,
                None => {
                    n_slots += 1;
                    n_slots - 1
                }
            };
            slot[i] = s;
            release[last_use[i] + 1].push(s);
        }
    }

    // Outputs written by the piece that computes them; the others (inputs, constants) by the entry.
    let mut outputs_of: Vec<Vec<usize>> = vec![Vec::new(); nodes.len()];
    let mut entry_stmts = Vec::new();
    let mut entry_uses = Uses::default();
    if solve.is_some() {
        let nfl = Literal::usize_unsuffixed(factor_len);
        entry_stmts.push(quote!(let mut fac = [0.0f64; #nfl];));
    }
    // The lane entry's outputs and factor live in a per-thread workspace that starts as zeros and
    // keeps what the last call left: every call writes the same entries, so those it never writes
    // stay zero, except the rows the deferred solve overwrites in place, which it zeroes below.
    let mut lane_entry = Vec::new();
    // Zero-fill each block with a constant zero output first, then write the remaining entries.
    for &blk in blocks.iter().filter(|b| **b != Block::Factor) {
        let has_zero = graph
            .outputs()
            .iter()
            .zip(&targets)
            .any(|(o, (_, b))| *b == blk && matches!(o, Operand::Const(c) if *c == 0.0));
        if has_zero {
            let p = blk.param();
            let nxl = Literal::usize_unsuffixed(nx);
            let zero = match blk {
                Block::F => quote!([0.0; #nxl]),
                Block::A => quote!([[0.0; #nxl]; #nxl]),
                Block::B => {
                    let nul = Literal::usize_unsuffixed(layout.nu);
                    quote!([[0.0; #nxl]; #nul])
                }
                Block::Factor => unreachable!("filtered above"),
            };
            entry_stmts.push(quote!(*#p = #zero;));
            entry_uses.out[block_slot(blk)] = true;
        }
    }
    let ctx = Ctx {
        nodes,
        ord: &ord,
        slot: &slot,
        split,
        layout,
        lanes: false,
    };
    let lane_ctx = Ctx { lanes: true, ..ctx };
    for (k, o) in graph.outputs().iter().enumerate() {
        let (lv, blk) = &targets[k];
        match *o {
            Operand::Const(c) if c == 0.0 => {}
            Operand::Const(c) => {
                let v = float_arg(c);
                entry_stmts.push(quote!(#lv = #v;));
                lane_entry.push(quote!(#lv = V::splat(#v);));
                entry_uses.out[block_slot(*blk)] = true;
            }
            Operand::Node(id) if !nodes[id as usize].is_op() => {
                let mut u = Uses::default();
                let v = ctx.operand(id as usize, usize::MAX, false, &mut u);
                entry_stmts.push(quote!(#lv = #v;));
                let v = lane_ctx.operand(id as usize, usize::MAX, false, &mut u);
                lane_entry.push(quote!(#lv = #v;));
                entry_uses.merge(u);
                entry_uses.out[block_slot(*blk)] = true;
            }
            Operand::Node(id) => outputs_of[id as usize].push(k),
        }
    }
    if let Some(plan) = solve {
        let rows = plan.spec.row..plan.spec.row + plan.spec.n;
        for &j in &plan.columns {
            for i in rows.clone() {
                let k = nx + j * nx + i;
                if matches!(graph.outputs()[k], Operand::Const(c) if c == 0.0) {
                    let lv = &targets[k].0;
                    lane_entry.push(quote!(#lv = V::ZERO;));
                }
            }
        }
    }

    // The pieces.
    let mut piece_stmts: Vec<Vec<TokenStream>> = vec![Vec::new(); pieces];
    let mut piece_uses = vec![Uses::default(); pieces];
    let mut lane_stmts: Vec<Vec<TokenStream>> = vec![Vec::new(); pieces];
    for (i, n) in nodes.iter().enumerate() {
        if !emitted(i) {
            continue;
        }
        let c = piece_of(i);
        let here = if single { usize::MAX } else { c };
        let uses = &mut piece_uses[c];
        let Some(expr) = statement_expr(&ctx, forms[i], n, trig_of[i], here, uses) else {
            continue;
        };
        let lane_expr = block
            .then(|| {
                statement_expr(
                    &lane_ctx,
                    forms[i],
                    n,
                    trig_of[i],
                    here,
                    &mut Uses::default(),
                )
            })
            .flatten();
        let v = format_ident!("v{}", ord[i]);
        let stmts = &mut piece_stmts[c];
        stmts.push(quote!(let #v = #expr;));
        if slot[i] != usize::MAX {
            let s = Literal::usize_unsuffixed(slot[i]);
            stmts.push(quote!(w[#s] = #v;));
            uses.w_write = true;
        }
        for &k in &outputs_of[i] {
            let (lv, blk) = &targets[k];
            stmts.push(quote!(#lv = #v;));
            uses.out[block_slot(*blk)] = true;
        }
        if let Some(e) = lane_expr {
            let ls = &mut lane_stmts[c];
            ls.push(quote!(let #v = #e;));
            if slot[i] != usize::MAX {
                let s = Literal::usize_unsuffixed(slot[i]);
                ls.push(quote!(w[#s] = #v;));
            }
            for &k in &outputs_of[i] {
                let lv = &targets[k].0;
                ls.push(quote!(#lv = #v;));
            }
        }
    }

    let nxl = Literal::usize_unsuffixed(nx);
    let nul = Literal::usize_unsuffixed(layout.nu);
    let nwl = Literal::usize_unsuffixed(n_slots);
    let nfl = Literal::usize_unsuffixed(factor_len);
    let out_ty = |b: Block| match b {
        Block::F => quote!([f64; #nxl]),
        Block::A => quote!([[f64; #nxl]; #nxl]),
        Block::B => quote!([[f64; #nxl]; #nul]),
        Block::Factor => quote!([f64; #nfl]),
    };
    let lints = quote!(#[allow(clippy::too_many_lines, clippy::excessive_precision, clippy::unreadable_literal)]);
    let fname = format_ident!("{}", name);
    let plain_name = format_ident!("{}_plain", name);
    let fma_name = format_ident!("{}_fma", name);
    let fma = fma_attrs();
    let mut items = Vec::new();
    let mut all = entry_uses;
    // Entry bodies: the portable one and, for generic code, the FMA one (they differ in the pieces
    // they call).
    let mut entry_plain = entry_stmts.clone();
    let mut lane_calls = Vec::new();
    let mut entry_fma = entry_stmts;
    let trig_len = Literal::usize_unsuffixed(trig_inputs.len());
    if !trig_inputs.is_empty() {
        let args: Vec<TokenStream> = trig_inputs
            .iter()
            .map(|&k| ctx.input(k as usize, &mut all))
            .collect();
        let name = |used: bool, n: &str| {
            if used {
                format_ident!("{}", n)
            } else {
                format_ident!("_")
            }
        };
        let (sn, cn) = (name(any_sin, "sin"), name(any_cos, "cos"));
        let call = |fma: TokenStream| {
            quote! {
                let angles = [#(#args),*];
                let (#sn, #cn) = sin_cos::<#fma, #trig_len>(&angles);
            }
        };
        // The single generic body is one function generic over FMA; split entries are two.
        let plain_flag = if single && generic {
            quote!(FMA)
        } else {
            quote!(false)
        };
        entry_plain.insert(0, call(plain_flag));
        entry_fma.insert(0, call(quote!(true)));
    }
    if single {
        all.merge(piece_uses[0]);
        entry_plain.extend(piece_stmts.into_iter().flatten());
    } else {
        if n_slots > 0 {
            let ws = quote!(let mut w = [0.0f64; #nwl];);
            entry_plain.push(ws.clone());
            entry_fma.push(ws);
        }

        for (c, (stmts, uses)) in piece_stmts.into_iter().zip(&piece_uses).enumerate() {
            all.merge(*uses);
            let pname = format_ident!("{}_part_{}", name, c);
            let mut params = Vec::new();
            let mut args = Vec::new();
            let mut pass = Vec::new();
            // Parameter and argument in the entry (the lane entry's too).
            // The lane instance holds the work array and the factor by reference (its per-thread
            // workspace) and passes them on as they are: `la`.
            let mut largs = Vec::new();
            let mut param = |p: TokenStream, a: TokenStream, la: TokenStream, n: &str| {
                params.push(p);
                args.push(a);
                largs.push(la);
                pass.push(format_ident!("{}", n));
            };
            if uses.x {
                param(quote!(x: &[f64; #nxl]), quote!(x), quote!(x), "x");
            }
            if uses.u {
                param(quote!(u: &[f64; #nul]), quote!(u), quote!(u), "u");
            }
            if uses.sin {
                param(quote!(sin: &[f64; #trig_len]), quote!(&sin), quote!(&sin), "sin");
            }
            if uses.cos {
                param(quote!(cos: &[f64; #trig_len]), quote!(&cos), quote!(&cos), "cos");
            }
            if uses.w_write {
                param(quote!(w: &mut [f64; #nwl]), quote!(&mut w), quote!(w), "w");
            } else if uses.w_read {
                param(quote!(w: &[f64; #nwl]), quote!(&w), quote!(w), "w");
            }
            for &blk in blocks {
                if uses.out[block_slot(blk)] {
                    let p = blk.param();
                    let ty = out_ty(blk);
                    let a = if blk == Block::Factor {
                        quote!(&mut #p)
                    } else {
                        quote!(#p)
                    };
                    param(quote!(#p: &mut #ty), a, quote!(#p), &p.to_string());
                }
            }
            let piece_doc = format!(" Piece {c} of `{name}` (statements in trace order).");
            // A piece takes what it reads and writes: x, u, the work array, the outputs, and the
            // batched sines and cosines.
            let args_lint = quote!(#[allow(clippy::too_many_arguments)]);
            if generic {
                let (pp, pf) = (
                    format_ident!("{}_plain", pname),
                    format_ident!("{}_fma", pname),
                );
                items.push(quote! {
                    #[doc = #piece_doc]
                    #[inline(always)]
                    #lints
                    #args_lint
                    fn #pname<const FMA: bool>(#(#params),*) {
                        #(#stmts)*
                    }
                    #[inline(never)]
                    #args_lint
                    fn #pp(#(#params),*) {
                        #pname::<false>(#(#pass),*)
                    }
                    #fma
                    #[inline(never)]
                    #args_lint
                    fn #pf(#(#params),*) {
                        #pname::<true>(#(#pass),*)
                    }
                });
                entry_plain.push(quote!(#pp(#(#args),*);));
                entry_fma.push(quote!(#pf(#(#args),*);));
                if block {
                    let pl = format_ident!("{}_lanes", pname);
                    let lparams = params.iter().map(|p| to_lanes(p.clone()));
                    let lstmts = &lane_stmts[c];
                    items.push(quote! {
                        #fma
                        #[inline(never)]
                        #lints
                        #args_lint
                        fn #pl(#(#lparams),*) {
                            #(#lstmts)*
                        }
                    });
                    lane_calls.push(quote!(#pl(#(#largs),*);));
                }
            } else {
                items.push(quote! {
                    #[doc = #piece_doc]
                    #[inline(never)]
                    #lints
                    #args_lint
                    fn #pname(#(#params),*) {
                        #(#stmts)*
                    }
                });
                entry_plain.push(quote!(#pname(#(#args),*);));
            }
        }
    }
    let mut solve_statements = 0;
    if let Some(plan) = solve.filter(|p| !p.columns.is_empty()) {
        let (kernel, per_column) = solve_items(name, plan, graph, layout, generic, block);
        items.push(kernel);
        solve_statements = per_column;
        let plain = format_ident!("{}_solve_plain", name);
        let sse2 = format_ident!("{}_solve_sse2", name);
        entry_plain.push(quote! {
            #[cfg(target_arch = "x86_64")]
            #sse2(&fac, a, b);
            #[cfg(not(target_arch = "x86_64"))]
            #plain(&fac, a, b);
        });
        if generic {
            let vector = format_ident!("{}_solve_fma", name);
            entry_fma.push(quote!(#vector(&fac, a, b);));
            let lanes = format_ident!("{}_solve_lanes", name);
            lane_calls.push(quote!(#lanes(fac, a, b);));
        }
    }
    let x_param = if all.x {
        format_ident!("x")
    } else {
        format_ident!("_x")
    };
    let u_param = if all.u {
        format_ident!("u")
    } else {
        format_ident!("_u")
    };
    let mut params = vec![
        quote!(#x_param: &[f64; #nxl]),
        quote!(#u_param: &[f64; #nul]),
    ];
    let mut outer = vec![quote!(x: &[f64; #nxl]), quote!(u: &[f64; #nul])];
    let mut pass = vec![format_ident!("x"), format_ident!("u")];
    for &blk in blocks.iter().filter(|b| **b != Block::Factor) {
        let p = blk.param();
        let ty = out_ty(blk);
        params.push(quote!(#p: &mut #ty));
        outer.push(quote!(#p: &mut #ty));
        pass.push(p);
    }
    let entries = if !generic {
        quote! {
            #[doc = #doc]
            #lints
            pub fn #fname(#(#params),*) {
                #(#entry_plain)*
            }
        }
    } else {
        let plain_doc = format!(
            " `{name}` with separate multiplies and adds: what `{name}` runs on a CPU without FMA \
             (results differ from the fused ones in the last bits)."
        );
        let fma_doc = format!(
            " `{name}` with fused multiply-adds. Safety: only for a CPU with AVX2 and FMA \
             (`fma_available()`)."
        );
        let (plain_body, fma_body) = if single {
            // One generic body: the entry statements and the pieceless statements together.
            let with = format_ident!("{}_with", name);
            items.push(quote! {
                #[doc = " The body of the instances, generic over fusing."]
                #[inline(always)]
                #lints
                fn #with<const FMA: bool>(#(#params),*) {
                    #(#entry_plain)*
                }
            });
            (
                quote!(#with::<false>(#(#pass),*)),
                quote!(#with::<true>(#(#pass),*)),
            )
        } else {
            (quote!(#(#entry_plain)*), quote!(#(#entry_fma)*))
        };
        // The instances take every parameter by its plain name when they only hand them on.
        let inst = if single { &outer } else { &params };
        quote! {
            #[doc = #doc]
            pub fn #fname(#(#outer),*) {
                #[cfg(target_arch = "x86_64")]
                if fma_available() {
                    // SAFETY: `fma_available` confirmed that this CPU has every feature the FMA
                    // instance is compiled with.
                    return unsafe { #fma_name(#(#pass),*) };
                }
                #plain_name(#(#pass),*)
            }
            #[doc = #plain_doc]
            #lints
            pub fn #plain_name(#(#inst),*) {
                #plain_body
            }
            #[doc = #fma_doc]
            #fma
            #lints
            fn #fma_name(#(#inst),*) {
                #fma_body
            }
        }
    };
    items.insert(0, entries);
    if block {
        let block_name = format_ident!("{}_block", name);
        let mut bparams = vec![quote!(xs: [&[f64; #nxl]; K]), quote!(us: [&[f64; #nul]; K])];
        let mut outs = Vec::new();
        let mut one_args = vec![quote!(xs[k]), quote!(us[k])];
        for &blk in blocks.iter().filter(|b| **b != Block::Factor) {
            let (all, ty) = (block_param(blk), out_ty(blk));
            bparams.push(quote!(mut #all: [&mut #ty; K]));
            outs.push(all.clone());
            one_args.push(quote!(&mut *#all[k]));
        }
        let block_doc = format!(
            " `{name}` at K inputs (input k's outputs in the k-th references): with FMA, each four \
             in the lanes of `{name}_lanes`, the rest one by one. Bit for bit `{name}` at each input."
        );
        let lanes_name = format_ident!("{}_lanes", name);
        let (mut lparams, mut scatters) = (Vec::new(), Vec::new());
        let (mut fields, mut zeros, mut names) = (Vec::new(), Vec::new(), Vec::new());
        for &blk in blocks.iter().filter(|b| **b != Block::Factor) {
            let (p, all, ty) = (blk.param(), block_param(blk), out_ty(blk));
            let lty = to_lanes(ty.clone());
            let zero = match blk {
                Block::F => quote!([V::ZERO; #nxl]),
                Block::A => quote!([[V::ZERO; #nxl]; #nxl]),
                _ => quote!([[V::ZERO; #nxl]; #nul]),
            };
            lparams.push(quote!(#all: &mut [&mut #ty; K]));
            fields.push(quote!(#p: #lty));
            zeros.push(quote!(#p: #zero));
            names.push(p.clone());
            let (src, dst) = if blk == Block::F {
                (quote!(&#p[..]), quote!(|o| &mut o[..]))
            } else {
                (quote!(#p.as_flattened()), quote!(|o| o.as_flattened_mut()))
            };
            scatters.push(quote! {
                ::gnms_solver::kernels::lanes::scatter(#src, #all[k0..k0 + 4].iter_mut().map(#dst));
            });
        }
        let mut lane_locals = Vec::new();
        if !trig_inputs.is_empty() {
            let args: Vec<TokenStream> = trig_inputs
                .iter()
                .map(|&k| ctx.input(k as usize, &mut Uses::default()))
                .collect();
            let n = trig_inputs.len();
            let (nl, n4) = (
                Literal::usize_unsuffixed(n),
                Literal::usize_unsuffixed(4 * n),
            );
            lane_locals.push(quote! {
                let angles = [#(#args),*];
                let flat: [f64; #n4] = ::core::array::from_fn(|t| angles[t / 4].0[t % 4]);
                let (s, c) = sin_cos::<true, #n4>(&flat);
                let sin: [V; #nl] = ::core::array::from_fn(|k| V(::core::array::from_fn(|l| s[4 * k + l])));
                let cos: [V; #nl] = ::core::array::from_fn(|k| V(::core::array::from_fn(|l| c[4 * k + l])));
            });
        }
        if n_slots > 0 {
            fields.push(quote!(w: [V; #nwl]));
            zeros.push(quote!(w: [V::ZERO; #nwl]));
            names.push(format_ident!("w"));
        }
        if solve.is_some() {
            let nfl = Literal::usize_unsuffixed(factor_len);
            fields.push(quote!(fac: [V; #nfl]));
            zeros.push(quote!(fac: [V::ZERO; #nfl]));
            names.push(format_ident!("fac"));
        }
        let work_ty = format_ident!("{}LanesWork", camel(name));
        let work = format_ident!("{}_LANES_WORK", name.to_uppercase());
        let work_doc = format!(
            " The outputs and workspace of `{name}_lanes`, one per thread, zeroed once: every call \
             writes the same entries (and zeroes the rows its solve overwrites), so the others stay \
             zero. Zeroed at every call instead (86 kB for HyQ's f_jac), they took 8 % of its time."
        );
        items.push(quote! {
            #[doc = #work_doc]
            struct #work_ty { #(#fields),* }
            impl #work_ty {
                /// All zeros, on the heap.
                fn zeros() -> ::core::cell::RefCell<Box<Self>> {
                    ::core::cell::RefCell::new(Box::new(Self { #(#zeros),* }))
                }
            }
            thread_local! {
                static #work: ::core::cell::RefCell<Box<#work_ty>> = #work_ty::zeros();
            }
        });
        let lanes_doc = format!(
            " `{name}` at inputs k0..k0 + 4 of a block in the four lanes of each value (one input \
             per lane), then each lane's outputs stored to its input's: bit for bit `{name}` at each \
             input, in about two thirds of the time of the four one after the other. Safety: only \
             for a CPU with AVX2 and FMA (`fma_available()`); k0 + 4 <= K."
        );
        items.push(quote! {
            #[doc = #lanes_doc]
            #fma
            #lints
            #[allow(unused_variables)]
            fn #lanes_name<const K: usize>(
                work: &mut #work_ty,
                xs: &[&[f64; #nxl]; K],
                us: &[&[f64; #nul]; K],
                #(#lparams,)*
                k0: usize,
            ) {
                let x: &[V; #nxl] = &::core::array::from_fn(|i| V(::core::array::from_fn(|l| xs[k0 + l][i])));
                let u: &[V; #nul] = &::core::array::from_fn(|i| V(::core::array::from_fn(|l| us[k0 + l][i])));
                let #work_ty { #(#names),* } = work;
                #(#lane_locals)*
                #(#lane_entry)*
                #(#lane_calls)*
                #(#scatters)*
            }
        });
        items.push(quote! {
            #[doc = #block_doc]
            pub fn #block_name<const K: usize>(#(#bparams),*) {
                #[cfg(target_arch = "x86_64")]
                if fma_available() {
                    let lanes = K / 4 * 4;
                    if lanes > 0 {
                        #work.with_borrow_mut(|work| {
                            for k0 in (0..lanes).step_by(4) {
                                // SAFETY: `fma_available` confirmed that this CPU has every
                                // feature the lane and FMA instances are compiled with;
                                // k0 + 4 <= K.
                                unsafe { #lanes_name(work, &xs, &us, #(&mut #outs,)* k0) };
                            }
                        });
                    }
                    for k in lanes..K {
                        // SAFETY: as above.
                        unsafe { #fma_name(#(#one_args),*) };
                    }
                    return;
                }
                for k in 0..K {
                    #plain_name(#(#one_args),*);
                }
            }
        });
    }
    (
        quote!(#(#items)*),
        FunctionStats {
            statements: n_ops,
            fused: n_fused,
            pieces,
            workspace: n_slots,
            solve_columns: solve.map_or(0, |p| p.columns.len()),
            solve_statements,
            trig_inputs: trig_inputs.len(),
            block,
        },
    )
}

/// The right-hand side of node `n`'s statement (of form `form`) in piece `here`, for the scalar
/// or, with `ctx.lanes`, the lane instance; `None` for inputs and constants, which get none.
#[allow(clippy::too_many_arguments)]
fn statement_expr(
    ctx: &Ctx<'_>,
    form: Form,
    n: &Node,
    trig: usize,
    here: usize,
    uses: &mut Uses,
) -> Option<TokenStream> {
    let nodes = ctx.nodes;
    let is_const = |a: u32| matches!(nodes[a as usize], Node::Const(_));
    let mut arg = |a: u32, neg: bool| ctx.operand(a as usize, here, neg, uses);
    let expr = match (form, *n) {
        (
            Form::MulAdd {
                a,
                b,
                c,
                neg_ab,
                neg_c,
            },
            _,
        ) => {
            // A subtracted product negates a constant factor if it has one (exact either way).
            let neg_b = neg_ab && !is_const(a) && is_const(b);
            // A function argument needs no parentheses around a negative literal (rustc warns).
            let mut marg = |a: u32, neg: bool| match nodes[a as usize] {
                Node::Const(bits) => {
                    let c = f64::from_bits(bits);
                    let c = float_arg(if neg { -c } else { c });
                    if ctx.lanes {
                        quote!(V::splat(#c))
                    } else {
                        c
                    }
                }
                _ => arg(a, neg),
            };
            let (a, b, c) = (marg(a, neg_ab && !neg_b), marg(b, neg_b), marg(c, neg_c));
            if ctx.lanes {
                quote!(V::fma(#a, #b, #c))
            } else {
                quote!(madd::<FMA>(#a, #b, #c))
            }
        }
        (
            Form::Bin {
                op,
                a,
                b,
                neg_a,
                neg_b,
            },
            _,
        ) => binary(op, arg(a, neg_a), arg(b, neg_b), ctx.lanes),
        (Form::Node, Node::Unary(op, _)) if trig != usize::MAX => {
            let k = Literal::usize_unsuffixed(trig);
            if op == Unary::Sin {
                uses.sin = true;
                quote!(sin[#k])
            } else {
                uses.cos = true;
                quote!(cos[#k])
            }
        }
        (Form::Node, Node::Unary(Unary::Neg, a)) => arg(a, true),
        (Form::Node, Node::Unary(op, a)) => {
            let a = arg(a, false);
            let m = format_ident!("{}", op.method().unwrap_or("neg"));
            if ctx.lanes {
                match op {
                    Unary::Sqrt | Unary::Recip => quote!(V::#m(#a)),
                    _ => quote!(V::map(#a, f64::#m)),
                }
            } else {
                quote!(#a.#m())
            }
        }
        (Form::Node, Node::Binary(op, a, b)) => binary(op, arg(a, false), arg(b, false), ctx.lanes),
        (Form::Node, Node::Powi(a, e)) => {
            let a = arg(a, false);
            let e = Literal::i32_unsuffixed(e);
            if ctx.lanes {
                quote!(V::map(#a, |v| v.powi(#e)))
            } else {
                quote!(#a.powi(#e))
            }
        }
        (Form::Node, Node::Powf(a, e)) => {
            let a = arg(a, false);
            let e = float(f64::from_bits(e));
            if ctx.lanes {
                quote!(V::map(#a, |v| v.powf(#e)))
            } else {
                quote!(#a.powf(#e))
            }
        }
        (Form::Node, Node::Log(a, base)) => {
            let a = arg(a, false);
            let base = float(f64::from_bits(base));
            if ctx.lanes {
                quote!(V::map(#a, |v| v.log(#base)))
            } else {
                quote!(#a.log(#base))
            }
        }
        (Form::Node, Node::Input(_) | Node::Const(_)) => return None,
    };
    Some(expr)
}

/// `ts` with every `f64` type replaced by the lane type `V`: a scalar piece's parameters as its
/// lane instance takes them.
fn to_lanes(ts: TokenStream) -> TokenStream {
    use proc_macro2::{Group, TokenTree};
    ts.into_iter()
        .map(|t| match t {
            TokenTree::Ident(i) if i == "f64" => TokenTree::Ident(Ident::new("V", i.span())),
            TokenTree::Group(g) => {
                let mut n = Group::new(g.delimiter(), to_lanes(g.stream()));
                n.set_span(g.span());
                TokenTree::Group(n)
            }
            t => t,
        })
        .collect()
}

/// `a op b` as an expression.
fn binary(op: Binary, a: TokenStream, b: TokenStream, lanes: bool) -> TokenStream {
    if lanes {
        return match op {
            Binary::Add => quote!(V::add(#a, #b)),
            Binary::Sub => quote!(V::sub(#a, #b)),
            Binary::Mul => quote!(V::mul(#a, #b)),
            Binary::Div => quote!(V::div(#a, #b)),
            Binary::Rem => quote!(V::zip(#a, #b, |p, q| p % q)),
            Binary::Atan2 => quote!(V::zip(#a, #b, f64::atan2)),
        };
    }
    match op {
        Binary::Add => quote!(#a + #b),
        Binary::Sub => quote!(#a - #b),
        Binary::Mul => quote!(#a * #b),
        Binary::Div => quote!(#a / #b),
        Binary::Rem => quote!(#a % #b),
        Binary::Atan2 => quote!(#a.atan2(#b)),
    }
}

/// What reading a node from a piece needs to know.
struct Ctx<'g> {
    nodes: &'g [Node],
    ord: &'g [usize],
    slot: &'g [usize],
    split: usize,
    layout: Layout,
    /// Reading for the lane instance: constants are splat into all four lanes.
    lanes: bool,
}

impl Ctx<'_> {
    /// The expression reading input `i` (`x[i]`, or `u[i - nx]`).
    fn input(&self, i: usize, uses: &mut Uses) -> TokenStream {
        if i < self.layout.nx {
            uses.x = true;
            let l = Literal::usize_unsuffixed(i);
            quote!(x[#l])
        } else {
            uses.u = true;
            let l = Literal::usize_unsuffixed(i - self.layout.nx);
            quote!(u[#l])
        }
    }

    /// The expression reading node `id` (negated if `neg`) from piece `here` (`usize::MAX`: the
    /// unsplit body or the entry).
    fn operand(&self, id: usize, here: usize, neg: bool, uses: &mut Uses) -> TokenStream {
        let e = match self.nodes[id] {
            Node::Input(i) => self.input(i as usize, uses),
            Node::Const(bits) => {
                let c = f64::from_bits(bits);
                let c = if neg { -c } else { c };
                return if self.lanes {
                    let c = float_arg(c);
                    quote!(V::splat(#c))
                } else {
                    float(c)
                };
            }
            _ => {
                if here == usize::MAX || self.ord[id] / self.split == here {
                    let v = format_ident!("v{}", self.ord[id]);
                    quote!(#v)
                } else {
                    uses.w_read = true;
                    let s = Literal::usize_unsuffixed(self.slot[id]);
                    quote!(w[#s])
                }
            }
        };
        match (neg, self.lanes) {
            (false, _) => e,
            (true, false) => quote!(-#e),
            (true, true) => quote!(V::neg(#e)),
        }
    }
}

/// Formats a token stream of items as a Rust file, with `header` (comment lines) in front.
pub(crate) fn format_file(header: &str, items: TokenStream) -> Result<String, syn::Error> {
    let file: syn::File = syn::parse2(items)?;
    let mut out = String::from(header);
    out.push_str(&prettyplease::unparse(&file));
    Ok(out)
}

/// Upper camel case of a snake-case identifier (`cart_pole` -> `CartPole`).
pub(crate) fn camel(name: &str) -> String {
    name.split('_')
        .filter(|s| !s.is_empty())
        .map(|s| {
            let mut c = s.chars();
            match c.next() {
                Some(first) => first.to_uppercase().chain(c).collect::<String>(),
                None => String::new(),
            }
        })
        .collect()
}

/// Whether `name` can be used as a module name: a Rust identifier in snake case, not a keyword.
pub(crate) fn valid_module_name(name: &str) -> bool {
    let mut chars = name.chars();
    let first_ok = matches!(chars.next(), Some(c) if c.is_ascii_lowercase() || c == '_');
    first_ok
        && name
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
        && name != "_"
        && syn::parse_str::<Ident>(name).is_ok()
}
