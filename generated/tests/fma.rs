//! The two instances of every emitted function compute the same dynamics: `f` / `f_jac` (fused
//! multiply-adds on a CPU with FMA, picked at run time) against `f_plain` / `f_jac_plain` (separate
//! multiply and add, what a CPU without FMA runs). Fusing rounds once where the plain code rounds
//! twice, so they agree to rounding, not bit for bit; and on an FMA machine the fused instance must
//! really be the one that runs.

use gnms_generated::{arm6, cartpole, double_pendulum, hyq, scalar};

/// Deterministic test inputs: moderate angles and rates, `x[k]` overridden where a model needs it.
fn point<const NX: usize, const NU: usize>(fix: &[(usize, f64)]) -> ([f64; NX], [f64; NU]) {
    let mut x = [0.0; NX];
    let mut u = [0.0; NU];
    for (i, v) in x.iter_mut().enumerate() {
        *v = 0.3 * ((i as f64) * 0.7 + 0.2).sin();
    }
    for (i, v) in u.iter_mut().enumerate() {
        *v = 5.0 * ((i as f64) * 1.3).cos();
    }
    for &(k, v) in fix {
        x[k] = v;
    }
    (x, u)
}

/// Largest entry difference relative to the largest entry (at least 1).
fn rel_diff(a: &[f64], b: &[f64]) -> f64 {
    let scale = a.iter().fold(1.0f64, |m, v| m.max(v.abs()));
    a.iter()
        .zip(b)
        .map(|(p, q)| (p - q).abs())
        .fold(0.0, f64::max)
        / scale
}

/// f and f_jac of one model through both instances; returns whether any output differed in a bit.
macro_rules! compare {
    ($m:ident, $nx:expr, $nu:expr, $fix:expr, $tol:expr) => {{
        let (x, u) = point::<{ $nx }, { $nu }>($fix);
        let (mut f1, mut f2) = ([0.0; $nx], [0.0; $nx]);
        $m::f(&x, &u, &mut f1);
        $m::f_plain(&x, &u, &mut f2);
        assert!(f1.iter().all(|v| v.is_finite()), "{}: {f1:?}", $m::NAME);
        let e = rel_diff(&f1, &f2);
        assert!(e <= $tol, "{}: f instances differ by {e:e}", $m::NAME);
        let (mut g1, mut g2) = ([0.0; $nx], [0.0; $nx]);
        let (mut a1, mut a2) = ([[0.0; $nx]; $nx], [[0.0; $nx]; $nx]);
        let (mut b1, mut b2) = ([[0.0; $nx]; $nu], [[0.0; $nx]; $nu]);
        $m::f_jac(&x, &u, &mut g1, &mut a1, &mut b1);
        $m::f_jac_plain(&x, &u, &mut g2, &mut a2, &mut b2);
        // f_jac's f is f in either instance (one computation, emitted alike in both graphs).
        assert_eq!(g1, f1, "{}", $m::NAME);
        assert_eq!(g2, f2, "{}", $m::NAME);
        let (fa1, fa2) = (a1.as_flattened(), a2.as_flattened());
        let (fb1, fb2) = (b1.as_flattened(), b2.as_flattened());
        let e = rel_diff(fa1, fa2).max(rel_diff(fb1, fb2));
        assert!(
            e <= $tol,
            "{}: Jacobian instances differ by {e:e}",
            $m::NAME
        );
        f1 != f2 || fa1 != fa2 || fb1 != fb2
    }};
}

#[test]
fn fused_and_plain_instances_agree_to_rounding() {
    // Whether a small model's outputs show the fused rounding depends on the point: not asserted.
    let _ = compare!(scalar, 1, 1, &[], 1e-15);
    let _ = compare!(cartpole, 4, 1, &[], 1e-13);
    let _ = compare!(double_pendulum, 4, 2, &[], 1e-12);
    let _ = compare!(arm6, 12, 6, &[], 1e-11);
    // Trunk height 0.75 m: the feet touch the ground, so the contact terms are active. The
    // Jacobian's contact stiffness entries are ~1e7; the bound is relative to them.
    let differ = compare!(hyq, 36, 12, &[(5, 0.75)], 1e-11);
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // Tens of thousands of multiply-adds round once instead of twice: some output must show
        // it, or the dispatch did not pick the fused instance.
        assert!(
            differ,
            "hyq: f_jac ran the plain instance on an FMA machine"
        );
    }
    #[cfg(not(target_arch = "x86_64"))]
    assert!(!differ, "hyq: only the plain instance exists off x86-64");
}
