//! Property tests of the tracer's simplifications: on random programs, the simplified (folded,
//! hash-consed, pruned) graph evaluates to exactly what the unsimplified graph and plain `f64`
//! evaluation give, wherever the computation stays finite.

use gnms_codegen::trace::{trace, TraceError, Tracer};
use gnms_codegen::Scalar;
use proptest::prelude::*;

/// Constants chosen to trigger every rule (0, 1, -1, -0) plus ordinary ones.
const CONSTS: [f64; 6] = [0.0, 1.0, -1.0, -0.0, 2.0, 0.5];

#[derive(Debug, Clone)]
enum Op {
    Add(usize, usize),
    Sub(usize, usize),
    Mul(usize, usize),
    Div(usize, usize),
    Neg(usize),
    Sin(usize),
    Exp(usize),
    Powi(usize, i32),
    Const(usize),
}

/// Runs the program on any scalar: value k of the program reads values before k (inputs first).
fn run<T: Scalar>(prog: &[Op], inputs: &[T]) -> Vec<T> {
    let mut v: Vec<T> = inputs.to_vec();
    for op in prog {
        let n = v.len();
        let at = |i: usize| v[i % n];
        let r = match *op {
            Op::Add(a, b) => at(a) + at(b),
            Op::Sub(a, b) => at(a) - at(b),
            Op::Mul(a, b) => at(a) * at(b),
            Op::Div(a, b) => at(a) / at(b),
            Op::Neg(a) => -at(a),
            Op::Sin(a) => at(a).sin(),
            Op::Exp(a) => (at(a) * 0.1).exp(),
            Op::Powi(a, e) => at(a).powi(e),
            Op::Const(c) => {
                T::from(CONSTS[c % CONSTS.len()]) + at(c) * CONSTS[(c / 7) % CONSTS.len()]
            }
        };
        v.push(r);
    }
    v
}

fn op() -> impl Strategy<Value = Op> {
    let i = 0usize..64;
    prop_oneof![
        (i.clone(), i.clone()).prop_map(|(a, b)| Op::Add(a, b)),
        (i.clone(), i.clone()).prop_map(|(a, b)| Op::Sub(a, b)),
        (i.clone(), i.clone()).prop_map(|(a, b)| Op::Mul(a, b)),
        (i.clone(), i.clone()).prop_map(|(a, b)| Op::Div(a, b)),
        i.clone().prop_map(Op::Neg),
        i.clone().prop_map(Op::Sin),
        i.clone().prop_map(Op::Exp),
        (i.clone(), -2i32..4).prop_map(|(a, e)| Op::Powi(a, e)),
        i.prop_map(Op::Const),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn simplified_graph_equals_unsimplified(
        prog in prop::collection::vec(op(), 1..40),
        point in prop::collection::vec(-2.0f64..2.0, 3),
        at in prop::collection::vec(-2.0f64..2.0, 3),
    ) {
        let outputs = |v: &[Tracer]| {
            let all = run(&prog, v);
            all[all.len().saturating_sub(4)..].to_vec()
        };
        // Constant arithmetic may make a NaN (0 / 0): the tracer refuses it, a case with nothing to compare.
        let (full, simple) = match (trace(&point, false, outputs), trace(&point, true, outputs)) {
            (Ok(f), Ok(s)) => (f, s),
            (f, s) => {
                for r in [f, s] {
                    if let Err(e) = r {
                        prop_assert_eq!(e, TraceError::NanConstant);
                    }
                }
                return Ok(());
            }
        };
        let n = simple.outputs().len();
        let pruned = simple.pruned(&(0..n).collect::<Vec<_>>());
        prop_assert!(pruned.op_count() <= full.op_count());

        let direct = run(&prog, &at);
        prop_assume!(direct.iter().all(|v| v.is_finite()));
        let expected = &direct[direct.len() - n..];
        let a = full.eval(&at).unwrap();
        let b = pruned.eval(&at).unwrap();
        // Exact equality: every rule is exact for finite values (`-0.0 == 0.0`).
        prop_assert_eq!(&a[..], expected);
        prop_assert_eq!(&b[..], expected);
    }
}
