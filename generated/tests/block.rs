//! The block entry `f_jac_block` (four states at a time in the lanes of the lane instance, the rest
//! one by one) gives each state's `f_jac` (f, A_c, B_c) bit for bit, directly and through
//! `ContinuousModel::f_jac_block` and `ContinuousModel::f_jac_scattered` (scattered states), whose
//! blocks of four leave a remainder done one by one; and so the lockstep implicit Euler step
//! (`DiscreteDynamics::step_factored_lanes`) is the one-state step.

use gnms_generated::{arm6, cartpole_split, double_pendulum, hyq};
use gnms_solver::{
    ContinuousModel, DiscreteDynamics, Integrated, IntegratorSettings, Scheme, Sensitivity,
};
use nalgebra::{SMatrix, SVector};

/// State k of a set of test points: moderate angles and rates, different for every k, `x[z]` set to
/// `z_value` where a model needs it (HyQ's trunk height, so that the feet touch the ground).
fn point<const NX: usize, const NU: usize>(
    k: usize,
    z: Option<(usize, f64)>,
) -> (SVector<f64, NX>, SVector<f64, NU>) {
    let s = k as f64;
    let mut x = SVector::<f64, NX>::from_fn(|i, _| 0.3 * ((i as f64) * 0.7 + 0.9 * s).sin());
    let u = SVector::<f64, NU>::from_fn(|i, _| 5.0 * ((i as f64) * 1.3 - 0.4 * s).cos());
    if let Some((i, v)) = z {
        x[i] = v + 0.02 * s.sin();
    }
    (x, u)
}

fn bits<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> Vec<u64> {
    m.iter().map(|v| v.to_bits()).collect()
}

/// `model.f_jac_block` over `n` states against `f_jac` at each.
fn check<M, const NX: usize, const NU: usize>(model: &M, n: usize, z: Option<(usize, f64)>)
where
    M: ContinuousModel<NX, NU>,
{
    let (x, u): (Vec<_>, Vec<_>) = (0..n).map(|k| point::<NX, NU>(k, z)).unzip();
    let mut f = vec![SVector::<f64, NX>::from_element(f64::NAN); n];
    let mut a = vec![SMatrix::<f64, NX, NX>::from_element(f64::NAN); n];
    let mut b = vec![SMatrix::<f64, NX, NU>::from_element(f64::NAN); n];
    model.f_jac_block(&x, &u, &mut f, &mut a, &mut b);
    for k in 0..n {
        let (mut ak, mut bk) = (SMatrix::zeros(), SMatrix::zeros());
        let fk = model.f_jac(&x[k], &u[k], &mut ak, &mut bk);
        assert_eq!(bits(&f[k]), bits(&fk), "f of state {k} of {n}");
        assert!(
            ak.iter().any(|v| *v != 0.0),
            "state {k}: A_c is not all zero"
        );
        assert_eq!(bits(&a[k]), bits(&ak), "A_c of state {k} of {n}");
        assert_eq!(bits(&b[k]), bits(&bk), "B_c of state {k} of {n}");
    }
    // The same states scattered: inputs and outputs in reverse order of storage.
    let mut f2 = vec![SVector::<f64, NX>::from_element(f64::NAN); n];
    let mut a2 = vec![SMatrix::<f64, NX, NX>::from_element(f64::NAN); n];
    let mut b2 = vec![SMatrix::<f64, NX, NU>::from_element(f64::NAN); n];
    let (xr, ur): (Vec<_>, Vec<_>) = x.iter().zip(&u).rev().unzip();
    let mut fr: Vec<_> = f2.iter_mut().rev().collect();
    let mut ar: Vec<_> = a2.iter_mut().rev().collect();
    let mut br: Vec<_> = b2.iter_mut().rev().collect();
    model.f_jac_scattered(&xr, &ur, &mut fr, &mut ar, &mut br);
    for k in 0..n {
        assert_eq!(bits(&f2[k]), bits(&f[k]), "lanes: f of state {k} of {n}");
        assert_eq!(bits(&a2[k]), bits(&a[k]), "lanes: A_c of state {k} of {n}");
        assert_eq!(bits(&b2[k]), bits(&b[k]), "lanes: B_c of state {k} of {n}");
    }
}

#[test]
fn lockstep_implicit_euler_steps_of_hyq_are_the_one_state_steps_bit_for_bit() {
    let settings = IntegratorSettings {
        scheme: Scheme::LinearImplicitEuler,
        substeps: 1,
        dt: 0.004,
        sensitivity: Sensitivity::BackwardEulerApprox,
    };
    let d = Integrated::new(hyq::HyqModel, settings).unwrap();
    assert!(d.step_yields_sensitivities());
    let trunk = Some((5, 0.6));
    let mut finite_lanes = 0;
    for n in [1, 3, 4, 6] {
        let (mut x, u): (Vec<_>, Vec<_>) = (0..n).map(|k| point::<36, 12>(k, trunk)).unzip();
        // A lane that is not finite gives NaN there and leaves the others alone.
        if n == 6 {
            x[2][7] = f64::NAN;
        }
        let stages: Vec<usize> = (0..n).map(|k| 10 + 3 * k).collect();
        let mut a = vec![SMatrix::<f64, 36, 36>::zeros(); n];
        let mut g = vec![SMatrix::<f64, 36, 12>::zeros(); n];
        let mut out = vec![(SVector::<f64, 36>::zeros(), false); n];
        let (xr, ur): (Vec<_>, Vec<_>) = x.iter().zip(&u).unzip();
        let mut ar: Vec<_> = a.iter_mut().collect();
        let mut gr: Vec<_> = g.iter_mut().collect();
        d.step_factored_lanes(&stages, &xr, &ur, &mut ar, &mut gr, &mut out);
        for k in 0..n {
            let (mut ak, mut gk) = (SMatrix::zeros(), SMatrix::zeros());
            let (next, t) = d.step_factored(stages[k], &x[k], &u[k], &mut ak, &mut gk);
            assert!(out[k].1 && t, "lane {k} of {n}: G, not B");
            assert_eq!(bits(&out[k].0), bits(&next), "x+ of lane {k} of {n}");
            assert_eq!(bits(&a[k]), bits(&ak), "A of lane {k} of {n}");
            assert_eq!(bits(&g[k]), bits(&gk), "G of lane {k} of {n}");
            let finite = next.iter().all(|v| v.is_finite());
            assert!(!(n == 6 && k == 2 && finite), "the NaN lane's step");
            finite_lanes += finite as usize;
        }
    }
    assert!(finite_lanes >= 8, "{finite_lanes} lanes with a finite step");
}

#[test]
fn model_blocks_equal_one_state_at_a_time_bit_for_bit() {
    let trunk = Some((5, 0.6));
    for n in [0, 1, 4, 6, 9] {
        check(&hyq::HyqModel, n, trunk);
        check(&arm6::Arm6Model, n, None);
        check(&double_pendulum::DoublePendulumModel, n, None);
        check(&cartpole_split::CartpoleSplitModel, n, None);
    }
}

/// Seven inputs: the first four in the lanes of one `f_jac_lanes` call, the other three one by one.
#[test]
fn the_block_entry_writes_each_states_f_and_jacobians() {
    const K: usize = 7;
    let pts: Vec<_> = (0..K).map(|k| point::<36, 12>(k, Some((5, 0.6)))).collect();
    let xs: [[f64; 36]; K] = std::array::from_fn(|k| pts[k].0.data.0[0]);
    let us: [[f64; 12]; K] = std::array::from_fn(|k| pts[k].1.data.0[0]);
    let mut xdot = [[0.0; 36]; K];
    let mut a = [[[0.0; 36]; 36]; K];
    let mut b = [[[0.0; 36]; 12]; K];
    hyq::f_jac_block(
        xs.each_ref(),
        us.each_ref(),
        xdot.each_mut(),
        a.each_mut(),
        b.each_mut(),
    );
    for k in 0..K {
        let (mut xd, mut ak, mut bk) = ([0.0; 36], [[0.0; 36]; 36], [[0.0; 36]; 12]);
        hyq::f_jac(&xs[k], &us[k], &mut xd, &mut ak, &mut bk);
        assert_eq!(
            xdot[k].map(f64::to_bits),
            xd.map(f64::to_bits),
            "f of state {k}"
        );
        assert!(a[k] == ak && b[k] == bk, "Jacobians of state {k}");
    }
}
