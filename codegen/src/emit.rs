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

use crate::derive::Layout;
use crate::trace::{Binary, Graph, Node, Operand, Unary};
use proc_macro2::{Ident, Literal, TokenStream};
use quote::{format_ident, quote};
use std::str::FromStr;

/// Which output block an emitted function writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Block {
    F,
    A,
    B,
}

impl Block {
    fn param(self) -> Ident {
        match self {
            Block::F => format_ident!("xdot"),
            Block::A => format_ident!("a"),
            Block::B => format_ident!("b"),
        }
    }
}

/// Size figures of one emitted function (for the report).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FunctionStats {
    /// `let` statements (one per operation).
    pub statements: usize,
    /// Pieces it was split into (1 when not split).
    pub pieces: usize,
    /// Size of the workspace carrying values between pieces (slots are reused once their last reader
    /// has run).
    pub workspace: usize,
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

/// Which parameters a piece reads or writes.
#[derive(Default, Clone, Copy)]
struct Uses {
    x: bool,
    u: bool,
    w_read: bool,
    w_write: bool,
    out: [bool; 3],
}

impl Uses {
    fn merge(&mut self, o: Uses) {
        self.x |= o.x;
        self.u |= o.u;
        self.w_read |= o.w_read;
        self.w_write |= o.w_write;
        for k in 0..3 {
            self.out[k] |= o.out[k];
        }
    }
}

fn block_slot(b: Block) -> usize {
    match b {
        Block::F => 0,
        Block::A => 1,
        Block::B => 2,
    }
}

// Guards rather than float patterns: they state the IEEE comparison (-0.0 == 0.0) explicitly.
#[allow(clippy::redundant_guards)]
/// Emits `pub fn name(x, u, <blocks>)` computing the outputs of `graph`, which must be the outputs of
/// `blocks` in [`Layout`] order (f, then A column-major, then B column-major).
pub(crate) fn function(
    name: &str,
    doc: &str,
    graph: &Graph,
    layout: Layout,
    blocks: &[Block],
    split: usize,
) -> (TokenStream, FunctionStats) {
    let nx = layout.nx;
    let split = split.max(1);
    let nodes = graph.nodes();
    // Ordinal of each operation node and the piece it belongs to.
    let mut ord = vec![usize::MAX; nodes.len()];
    let mut n_ops = 0;
    for (i, n) in nodes.iter().enumerate() {
        if n.is_op() {
            ord[i] = n_ops;
            n_ops += 1;
        }
    }
    let pieces = n_ops.div_ceil(split).max(1);
    let piece_of = |id: usize| ord[id] / split;
    let single = pieces == 1;

    // Output targets: (lvalue, block) for each graph output.
    let mut targets = Vec::with_capacity(graph.outputs().len());
    for &blk in blocks {
        let len = match blk {
            Block::F => nx,
            Block::A => nx * nx,
            Block::B => nx * layout.nu,
        };
        let p = blk.param();
        for k in 0..len {
            let lv = if blk == Block::F {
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
        for (i, n) in nodes.iter().enumerate() {
            if !n.is_op() {
                continue;
            }
            for a in n.operands() {
                let a = a as usize;
                if nodes[a].is_op() && piece_of(a) != piece_of(i) {
                    needs[a] = true;
                }
            }
        }
        // A slot is busy from the piece that writes it to the last piece that reads it; after that it
        // is reused (smallest free slot first, so the assignment is deterministic).
        let mut last_use = vec![0usize; nodes.len()];
        for (i, n) in nodes.iter().enumerate() {
            for a in n.operands() {
                let a = a as usize;
                if needs[a] {
                    last_use[a] = last_use[a].max(piece_of(i));
                }
            }
        }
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
    // Zero-fill each block with a constant zero output first, then write the remaining entries.
    for &blk in blocks {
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
            };
            entry_stmts.push(quote!(*#p = #zero;));
            entry_uses.out[block_slot(blk)] = true;
        }
    }
    for (k, o) in graph.outputs().iter().enumerate() {
        let (lv, blk) = &targets[k];
        match *o {
            Operand::Const(c) if c == 0.0 => {}
            Operand::Const(c) => {
                let v = float(c);
                entry_stmts.push(quote!(#lv = #v;));
                entry_uses.out[block_slot(*blk)] = true;
            }
            Operand::Node(id) if !nodes[id as usize].is_op() => {
                let mut u = Uses::default();
                let v = operand(
                    nodes,
                    id as usize,
                    usize::MAX,
                    &ord,
                    &slot,
                    split,
                    layout,
                    &mut u,
                );
                entry_stmts.push(quote!(#lv = #v;));
                entry_uses.merge(u);
                entry_uses.out[block_slot(*blk)] = true;
            }
            Operand::Node(id) => outputs_of[id as usize].push(k),
        }
    }

    // The pieces.
    let mut piece_stmts: Vec<Vec<TokenStream>> = vec![Vec::new(); pieces];
    let mut piece_uses = vec![Uses::default(); pieces];
    for (i, n) in nodes.iter().enumerate() {
        if !n.is_op() {
            continue;
        }
        let c = piece_of(i);
        let here = if single { usize::MAX } else { c };
        let uses = &mut piece_uses[c];
        let arg = |a: u32, uses: &mut Uses| {
            operand(nodes, a as usize, here, &ord, &slot, split, layout, uses)
        };
        let expr = match *n {
            Node::Unary(Unary::Neg, a) => {
                let a = arg(a, uses);
                quote!(-#a)
            }
            Node::Unary(op, a) => {
                let a = arg(a, uses);
                let m = format_ident!("{}", op.method().unwrap_or("neg"));
                quote!(#a.#m())
            }
            Node::Binary(op, a, b) => {
                let (a, b) = (arg(a, uses), arg(b, uses));
                match op {
                    Binary::Add => quote!(#a + #b),
                    Binary::Sub => quote!(#a - #b),
                    Binary::Mul => quote!(#a * #b),
                    Binary::Div => quote!(#a / #b),
                    Binary::Rem => quote!(#a % #b),
                    Binary::Atan2 => quote!(#a.atan2(#b)),
                }
            }
            Node::Powi(a, e) => {
                let a = arg(a, uses);
                let e = Literal::i32_unsuffixed(e);
                quote!(#a.powi(#e))
            }
            Node::Powf(a, e) => {
                let a = arg(a, uses);
                let e = float(f64::from_bits(e));
                quote!(#a.powf(#e))
            }
            Node::Log(a, base) => {
                let a = arg(a, uses);
                let base = float(f64::from_bits(base));
                quote!(#a.log(#base))
            }
            Node::Input(_) | Node::Const(_) => continue,
        };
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
    }

    let nxl = Literal::usize_unsuffixed(nx);
    let nul = Literal::usize_unsuffixed(layout.nu);
    let nwl = Literal::usize_unsuffixed(n_slots);
    let out_ty = |b: Block| match b {
        Block::F => quote!([f64; #nxl]),
        Block::A => quote!([[f64; #nxl]; #nxl]),
        Block::B => quote!([[f64; #nxl]; #nul]),
    };
    let fname = format_ident!("{}", name);
    let mut items = Vec::new();
    let mut all = entry_uses;
    let mut entry_body = entry_stmts;
    if single {
        all.merge(piece_uses[0]);
        entry_body.extend(piece_stmts.into_iter().flatten());
    } else {
        if n_slots > 0 {
            entry_body.push(quote!(let mut w = [0.0f64; #nwl];));
        }
        for (c, (stmts, uses)) in piece_stmts.into_iter().zip(&piece_uses).enumerate() {
            all.merge(*uses);
            let pname = format_ident!("{}_part_{}", name, c);
            let mut params = Vec::new();
            let mut args = Vec::new();
            if uses.x {
                params.push(quote!(x: &[f64; #nxl]));
                args.push(quote!(x));
            }
            if uses.u {
                params.push(quote!(u: &[f64; #nul]));
                args.push(quote!(u));
            }
            if uses.w_write {
                params.push(quote!(w: &mut [f64; #nwl]));
                args.push(quote!(&mut w));
            } else if uses.w_read {
                params.push(quote!(w: &[f64; #nwl]));
                args.push(quote!(&w));
            }
            for &blk in blocks {
                if uses.out[block_slot(blk)] {
                    let p = blk.param();
                    let ty = out_ty(blk);
                    params.push(quote!(#p: &mut #ty));
                    args.push(quote!(#p));
                }
            }
            let piece_doc = format!(" Piece {c} of `{name}` (statements in trace order).");
            items.push(quote! {
                #[doc = #piece_doc]
                #[inline(never)]
                #[allow(clippy::too_many_lines, clippy::excessive_precision, clippy::unreadable_literal)]
                fn #pname(#(#params),*) {
                    #(#stmts)*
                }
            });
            entry_body.push(quote!(#pname(#(#args),*);));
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
    for &blk in blocks {
        let p = blk.param();
        let ty = out_ty(blk);
        params.push(quote!(#p: &mut #ty));
    }
    items.insert(
        0,
        quote! {
            #[doc = #doc]
            #[allow(clippy::too_many_lines, clippy::excessive_precision, clippy::unreadable_literal)]
            pub fn #fname(#(#params),*) {
                #(#entry_body)*
            }
        },
    );
    (
        quote!(#(#items)*),
        FunctionStats {
            statements: n_ops,
            pieces,
            workspace: n_slots,
        },
    )
}

/// The expression reading node `id` from piece `here` (`usize::MAX`: the unsplit body or the entry).
#[allow(clippy::too_many_arguments)]
fn operand(
    nodes: &[Node],
    id: usize,
    here: usize,
    ord: &[usize],
    slot: &[usize],
    split: usize,
    layout: Layout,
    uses: &mut Uses,
) -> TokenStream {
    match nodes[id] {
        Node::Input(i) => {
            let i = i as usize;
            if i < layout.nx {
                uses.x = true;
                let l = Literal::usize_unsuffixed(i);
                quote!(x[#l])
            } else {
                uses.u = true;
                let l = Literal::usize_unsuffixed(i - layout.nx);
                quote!(u[#l])
            }
        }
        Node::Const(bits) => float(f64::from_bits(bits)),
        _ => {
            if here == usize::MAX || ord[id] / split == here {
                let v = format_ident!("v{}", ord[id]);
                quote!(#v)
            } else {
                uses.w_read = true;
                let s = Literal::usize_unsuffixed(slot[id]);
                quote!(w[#s])
            }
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
