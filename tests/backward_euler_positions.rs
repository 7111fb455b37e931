//! HyQ's backward-Euler sensitivities with the position rows pivoted first (the generated model
//! declares its 18 positions) against unrestricted partial pivoting of the same I - dt A_c, at the
//! settled stand (all four feet in the stiff soft contact) and at states pushed away from it.

use gnms::generated::hyq::HyqModel;
use gnms::paper::trot::{self, Control, State, NU, NX};
use gnms_solver::{
    ContinuousModel, DiscreteDynamics, Integrated, IntegratorSettings, Scheme, Sensitivity,
};
use nalgebra::SMatrix;

/// HyQ without its declaration of positions.
struct Undeclared;

impl ContinuousModel<NX, NU> for Undeclared {
    fn f(&self, x: &State, u: &Control) -> State {
        HyqModel.f(x, u)
    }
    fn f_jac(
        &self,
        x: &State,
        u: &Control,
        a_c: &mut SMatrix<f64, NX, NX>,
        b_c: &mut SMatrix<f64, NX, NU>,
    ) -> State {
        HyqModel.f_jac(x, u, a_c, b_c)
    }
}

#[test]
fn position_rows_first_give_the_sensitivities_of_full_pivoting() {
    assert_eq!(HyqModel.positions(), 18);
    let dt = 0.004;
    let settings = IntegratorSettings {
        scheme: Scheme::Euler,
        substeps: 4,
        dt,
        sensitivity: Sensitivity::BackwardEulerApprox,
    };
    let declared = Integrated::new(HyqModel, settings).unwrap();
    let undeclared = Integrated::new(Undeclared, settings).unwrap();
    let robot = trot::robot().unwrap();
    let stand = trot::settle(&robot, &HyqModel, dt, 3).unwrap();
    for k in 0..6 {
        // Stand, then growing pushes: base tilt and rates, joint angles and rates.
        let s = k as f64 / 5.0;
        let x = State::from_fn(|i, _| stand.x[i] + s * 0.2 * ((i * 7 % 11) as f64 / 5.0 - 1.0));
        let u = stand.u + Control::from_fn(|i, _| s * 20.0 * ((i % 3) as f64 - 1.0));
        let (mut a, mut b) = (SMatrix::zeros(), SMatrix::zeros());
        let (mut a_ref, mut b_ref) = (SMatrix::zeros(), SMatrix::zeros());
        declared.sensitivities(0, &x, &u, &mut a, &mut b);
        undeclared.sensitivities(0, &x, &u, &mut a_ref, &mut b_ref);
        let (da, db) = ((a - a_ref).amax(), (b - b_ref).amax());
        assert!(
            da <= 1e-11 * a_ref.amax() && db <= 1e-11 * b_ref.amax(),
            "state {k}: |dA| {da:e} of {:e}, |dB| {db:e} of {:e}",
            a_ref.amax(),
            b_ref.amax()
        );
        // Both solve (I - dt A_c) [A B] = [I dt B_c].
        let (mut a_c, mut b_c) = (SMatrix::zeros(), SMatrix::zeros());
        HyqModel.f_jac(&x, &u, &mut a_c, &mut b_c);
        let e = SMatrix::<f64, NX, NX>::identity() - a_c * dt;
        let r = (e * a - SMatrix::<f64, NX, NX>::identity()).amax();
        assert!(r < 1e-12 * e.amax() * a.amax(), "state {k}: residual {r:e}");
        assert!((e * b - b_c * dt).amax() < 1e-12 * e.amax() * b.amax().max(1.0));
    }
}
