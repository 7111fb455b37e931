//! Split code computes exactly what unsplit code computes: `cartpole_split` is the cart-pole emitted
//! in pieces of 16 statements with values carried through a workspace, `cartpole` in one function.

use gnms_generated::{cartpole, cartpole_split};

/// Deterministic points in the box the derivative checks use (|p| <= 2, |theta| <= pi, rates <= 3).
fn points() -> Vec<([f64; 4], [f64; 1])> {
    let mut s: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut next = || {
        s = s
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    };
    (0..50)
        .map(|_| {
            let x = [2.0 * next(), 3.2 * next(), 3.0 * next(), 3.0 * next()];
            (x, [5.0 * next()])
        })
        .collect()
}

#[test]
fn split_functions_match_unsplit_ones_bit_for_bit() {
    const _: () = assert!(cartpole_split::NX == cartpole::NX && cartpole_split::NU == cartpole::NU);
    for (x, u) in points() {
        let (mut f1, mut f2) = ([0.0; 4], [0.0; 4]);
        cartpole::f(&x, &u, &mut f1);
        cartpole_split::f(&x, &u, &mut f2);
        assert_eq!(f1, f2);
        let (mut a1, mut b1, mut a2, mut b2) =
            ([[0.0; 4]; 4], [[0.0; 4]; 1], [[9.0; 4]; 4], [[9.0; 4]; 1]);
        let f_alone = f1;
        cartpole::f_jac(&x, &u, &mut f1, &mut a1, &mut b1);
        // f_jac's f is f, bit for bit (so a step with and without sensitivities lands on one state).
        assert_eq!(f1, f_alone);
        cartpole_split::f_jac(&x, &u, &mut f2, &mut a2, &mut b2);
        assert_eq!((f1, a1, b1), (f2, a2, b2));
        let (mut a3, mut b3) = ([[7.0; 4]; 4], [[7.0; 4]; 1]);
        cartpole_split::jac(&x, &u, &mut a3, &mut b3);
        assert_eq!((a1, b1), (a3, b3));
    }
}
