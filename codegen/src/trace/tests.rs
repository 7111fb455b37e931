use super::*;
use num_dual::DualNum;

fn op_nodes(g: &Graph) -> Vec<Node> {
    g.nodes().iter().copied().filter(Node::is_op).collect()
}

#[test]
fn common_subexpressions_are_shared_and_commuted_operands_match() {
    let g = trace(&[2.0, 3.0], true, |v| {
        let (x, y) = (v[0], v[1]);
        vec![x * y + y * x, (x * y).sin() - (y * x).sin()]
    })
    .unwrap();
    // x*y (shared by both orders), +, sin, -: four operations.
    assert_eq!(g.op_count(), 4);
    assert_eq!(g.eval(&[2.0, 3.0]).unwrap(), vec![12.0, 0.0]);
}

#[test]
fn identities_with_constants_fold_away() {
    let g = trace(&[2.0], true, |v| {
        let x = v[0];
        vec![
            x * 0.0,
            x * 1.0 + 0.0,
            (x - 0.0) / 1.0,
            x * -1.0,
            -(-x),
            Tracer::constant(2.0) * 3.0 + x * 0.0,
            x.powi(1),
            x.powi(0),
        ]
    })
    .unwrap();
    let outs = g.outputs();
    assert_eq!(outs[0], Operand::Const(0.0));
    assert_eq!(outs[1], Operand::Node(0));
    assert_eq!(outs[2], Operand::Node(0));
    assert_eq!(outs[4], Operand::Node(0));
    assert_eq!(outs[5], Operand::Const(6.0));
    assert_eq!(outs[6], Operand::Node(0));
    assert_eq!(outs[7], Operand::Const(1.0));
    // Only the negation is left.
    assert_eq!(op_nodes(&g), vec![Node::Unary(Unary::Neg, 0)]);
}

#[test]
fn without_simplification_every_operation_is_a_node() {
    let g = trace(&[2.0], false, |v| vec![v[0] * 0.0 + v[0] * 0.0]).unwrap();
    assert_eq!(g.op_count(), 3);
    assert_eq!(g.recorded_ops(), 3);
    assert_eq!(g.eval(&[5.0]).unwrap(), vec![0.0]);
}

#[test]
fn dead_code_is_removed_and_inputs_kept() {
    let g = trace(&[1.0, 2.0], true, |v| {
        let unused = v[0].exp() * v[1];
        let _ = unused;
        vec![v[0].sin(), v[1].cos()]
    })
    .unwrap();
    assert_eq!(g.op_count(), 4);
    let p = g.pruned(&[1]);
    assert_eq!(p.op_count(), 1);
    assert_eq!(p.n_inputs(), 2);
    assert_eq!(p.eval(&[1.0, 2.0]).unwrap(), vec![2f64.cos()]);
}

#[test]
fn nan_constants_are_errors_but_infinite_ones_are_not() {
    let nan = trace(&[1.0], true, |v| vec![v[0] * f64::NAN]);
    assert_eq!(nan, Err(TraceError::NanConstant));
    let nan_out = trace(&[1.0], true, |_| vec![Tracer::constant(0.0) / 0.0]);
    assert_eq!(nan_out, Err(TraceError::NanConstant));
    let inf = trace(&[1.0], true, |v| vec![v[0] + f64::INFINITY]).unwrap();
    assert_eq!(inf.eval(&[1.0]).unwrap(), vec![f64::INFINITY]);
}

#[test]
fn traces_do_not_nest_and_stale_tracers_are_detected() {
    let nested = trace(&[1.0], true, |v| {
        let inner = trace(&[1.0], true, |w| vec![w[0]]);
        assert_eq!(inner, Err(TraceError::Nested));
        // The outer trace goes on recording after the refused inner one.
        vec![v[0].sin()]
    });
    assert!(nested.is_ok());
    let mut stale = Tracer::constant(0.0);
    trace(&[1.0], true, |v| {
        stale = v[0].sin();
        vec![stale]
    })
    .unwrap();
    // Outside any trace a tracer is only a number.
    assert_eq!((stale * 2.0).value(), 2.0 * 1f64.sin());
    let foreign = trace(&[1.0], true, |v| vec![v[0] + stale]);
    assert_eq!(foreign, Err(TraceError::ForeignTracer));
}

#[test]
fn comparisons_are_frozen_and_counted() {
    let g = trace(&[-1.0], true, |v| {
        let x = v[0];
        vec![if x > 0.0 { x } else { -x }]
    })
    .unwrap();
    assert_eq!(g.frozen_comparisons(), 1);
    // The branch taken at the trace point (-x) is what the graph computes everywhere.
    assert_eq!(g.eval(&[3.0]).unwrap(), vec![-3.0]);
}

#[test]
fn a_panicking_trace_closes_the_recorder() {
    let r = std::panic::catch_unwind(|| trace(&[1.0], true, |_| panic!("model bug")));
    assert!(r.is_err());
    assert!(trace(&[1.0], true, |v| vec![v[0]]).is_ok());
}

#[test]
fn a_tracer_from_another_threads_trace_is_foreign() {
    let other = std::thread::spawn(|| {
        let mut kept = Tracer::constant(0.0);
        trace(&[2.0], true, |v| {
            kept = v[0] * v[0];
            vec![kept]
        })
        .unwrap();
        kept
    })
    .join()
    .unwrap();
    let here = trace(&[1.0], true, |v| vec![v[0] + other]);
    assert_eq!(here, Err(TraceError::ForeignTracer));
}

#[test]
fn divisions_become_products_with_one_reciprocal_per_divisor() {
    let g = trace(&[2.0, 3.0, 5.0], true, |v| {
        let (x, y, d) = (v[0], v[1], v[2]);
        vec![x / d, y / d, Tracer::constant(1.0) / d, x / 4.0, y / 3.0]
    })
    .unwrap();
    let r = g.with_reciprocals();
    let ops = op_nodes(&r);
    // One reciprocal of d (shared by the three divisions by d), then products only.
    assert!(
        ops.iter()
            .all(|n| !matches!(n, Node::Binary(Binary::Div, ..))),
        "{ops:?}"
    );
    assert_eq!(
        ops.iter()
            .filter(|n| matches!(n, Node::Unary(Unary::Recip, _)))
            .count(),
        1
    );
    // x/d, y/d, x/4, y/3 are products; 1/d is the reciprocal itself.
    assert_eq!(ops.len(), 5, "{ops:?}");
    for p in [[2.0, 3.0, 5.0], [-1.5, 7.0, 0.3], [1e-3, -2e5, -11.0]] {
        let (a, b) = (g.eval(&p).unwrap(), r.eval(&p).unwrap());
        for (u, v) in a.iter().zip(&b) {
            // a * (1/d) rounds twice: within two units in the last place of a / d.
            assert!((u - v).abs() <= 2.0 * f64::EPSILON * u.abs(), "{u} vs {v}");
        }
        // Division by 4 is exact either way.
        assert_eq!(a[3], b[3]);
    }
}
