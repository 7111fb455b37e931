//! The Riccati recursion with defects solves the LQ subproblem exactly: its forward sweep equals a dense
//! KKT solve of the same problem (random problems with defects, several sizes, 1e-9 relative), with
//! B_n given directly or as G_n with B_n = A_n G_n.

mod common;

use common::{dense_kkt, random_lq, rel_diff, Rng};
use gnms_solver::lq::{backward_sweep, forward_sweep, LqSolution};
use nalgebra::SVector;

fn check<const NX: usize, const NU: usize>(stages: usize, seed: u64) {
    check_forms::<NX, NU>(stages, seed, false);
    check_forms::<NX, NU>(stages, seed, true);
}

/// With `factored`, every other stage's `b` is read as G_n with B_n = A_n G_n (the backward-Euler
/// form); the dense KKT system is built from the B_n that means.
fn check_forms<const NX: usize, const NU: usize>(stages: usize, seed: u64, factored: bool) {
    let mut rng = Rng(seed);
    let mut p = random_lq::<NX, NU>(&mut rng, stages);
    if factored {
        for (n, t) in p.b_through_a.iter_mut().enumerate() {
            *t = n % 2 == 0;
        }
    }
    let mut sol = LqSolution::zeros(stages);
    backward_sweep(&p, &mut sol).unwrap();
    assert_eq!(
        sol.regularised, 0,
        "a convex LQ problem needs no regularisation"
    );
    forward_sweep(&p, &mut sol);
    let (dx, du) = dense_kkt(&p, &SVector::zeros());
    let ex = rel_diff(&sol.dx, &dx);
    let eu = rel_diff(&sol.du, &du);
    assert!(
        ex < 1e-9 && eu < 1e-9,
        "NX={NX} NU={NU} N={stages} factored {factored}: dx err {ex:e}, du err {eu:e}"
    );
    // The defects are really active: the solution is not the zero one.
    assert!(dx.iter().map(|v| v.norm()).sum::<f64>() > 1e-3);
}

#[test]
fn riccati_equals_dense_kkt_on_random_problems_with_defects() {
    check::<1, 1>(5, 1);
    check::<1, 1>(40, 2);
    check::<2, 1>(17, 3);
    check::<3, 2>(10, 4);
    check::<4, 4>(8, 5);
    check::<6, 3>(25, 6);
    check::<5, 7>(6, 7);
    check::<36, 12>(6, 8);
}

#[test]
fn value_function_gradient_is_the_multiplier_of_the_dynamics() {
    // With dx_0 free to vary, V_0(dx_0) = s_0' dx_0 + 1/2 dx_0' S_0 dx_0 + const is the optimal cost; its
    // gradient predicts how the dense optimum's cost changes with dx_0 (checked by central differences).
    let mut rng = Rng(11);
    let p = random_lq::<3, 2>(&mut rng, 12);
    let mut sol = LqSolution::zeros(12);
    backward_sweep(&p, &mut sol).unwrap();
    let cost = |dx0: &SVector<f64, 3>| {
        let (dx, du) = dense_kkt(&p, dx0);
        let mut j = p.terminal.q_x.dot(&dx[12]) + 0.5 * (p.terminal.hess_xx * dx[12]).dot(&dx[12]);
        for k in 0..12 {
            let (s, h) = (&p.stage[k], p.hessian.at(k));
            j += s.q_x.dot(&dx[k])
                + s.q_u.dot(&du[k])
                + 0.5 * (h.hess_xx * dx[k]).dot(&dx[k])
                + 0.5 * (h.hess_uu * du[k]).dot(&du[k])
                + (h.hess_ux * dx[k]).dot(&du[k]);
        }
        j
    };
    let h = 1e-5;
    for i in 0..3 {
        let mut e = SVector::<f64, 3>::zeros();
        e[i] = h;
        let g = (cost(&e) - cost(&-e)) / (2.0 * h);
        assert!(
            (g - sol.value_grad[0][i]).abs() < 1e-6 * (1.0 + g.abs()),
            "{g} vs {}",
            sol.value_grad[0][i]
        );
    }
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(48))]

    /// The same equality over random seeds and horizons, N = 1 included.
    #[test]
    fn riccati_equals_dense_kkt_for_random_seeds(seed in 1u64..u64::MAX, stages in 1usize..16) {
        check::<3, 2>(stages, seed);
        check::<2, 3>(stages, seed ^ 0x9E37_79B9_7F4A_7C15);
    }
}
