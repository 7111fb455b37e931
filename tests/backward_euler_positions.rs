//! HyQ's backward-Euler sensitivities with the position rows pivoted first (the generated model
//! declares its 18 positions) against unrestricted partial pivoting of the same I - dt A_c, at the
//! settled stand (all four feet in the stiff soft contact) and at states pushed away from it, and
//! the factored form B = A G the solver's LQ data takes (same A, A G = B; one trot iteration with
//! and without it).

use gnms::generated::hyq::HyqModel;
use gnms::paper::trot::{self, pd_rollout, Control, State, TrotConfig, NU, NX};
use gnms_solver::{
    ContinuousModel, DiscreteDynamics, Integrated, IntegratorSettings, IterationOutcome,
    LineSearch, Problem, Scheme, Sensitivity, Settings, Solver, Variant,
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
        // The factored form: the same A bit for bit, G = dt B_c, A G = B.
        let (mut a_f, mut g) = (SMatrix::zeros(), SMatrix::zeros());
        assert!(declared.sensitivities_factored(0, &x, &u, &mut a_f, &mut g));
        assert_eq!(a_f, a, "state {k}");
        assert_eq!(g, b_c * dt, "state {k}");
        let db = (a_f * g - b).amax();
        assert!(db <= 1e-12 * b.amax(), "state {k}: |A G - B| {db:e}");
    }
}

/// The backward-Euler dynamics without their factored form: the solver's LQ data then holds B_n.
struct Unfactored(Integrated<HyqModel>);

impl DiscreteDynamics<NX, NU> for Unfactored {
    fn step(&self, n: usize, x: &State, u: &Control) -> State {
        self.0.step(n, x, u)
    }
    fn step_with_sensitivities(
        &self,
        n: usize,
        x: &State,
        u: &Control,
        a: &mut SMatrix<f64, NX, NX>,
        b: &mut SMatrix<f64, NX, NU>,
    ) -> State {
        self.0.step_with_sensitivities(n, x, u, a, b)
    }
    fn sensitivities(
        &self,
        n: usize,
        x: &State,
        u: &Control,
        a: &mut SMatrix<f64, NX, NX>,
        b: &mut SMatrix<f64, NX, NU>,
    ) {
        self.0.sensitivities(n, x, u, a, b)
    }
}

#[test]
fn a_trot_iteration_on_factored_lq_data_equals_one_on_formed_b() {
    let (dt, stages) = (0.004, 30);
    let robot = trot::robot().unwrap();
    let config = TrotConfig {
        duration: stages as f64 * dt,
        dt,
        substeps: 4,
        sensitivity: Sensitivity::Exact,
    };
    let t = trot::trot(&robot, HyqModel, config).unwrap();
    let integrated = || {
        let settings = IntegratorSettings {
            scheme: Scheme::Euler,
            substeps: 4,
            dt,
            sensitivity: Sensitivity::BackwardEulerApprox,
        };
        Integrated::new(HyqModel, settings).unwrap()
    };
    let guess = pd_rollout(&integrated(), &t.stand, stages).unwrap();
    let settings = |threads| Settings {
        variant: Variant::ilqr_gnms(5),
        max_iterations: 10,
        // As the NMPC controller and `gnms bench` run these inexact sensitivities.
        line_search: LineSearch::FullStep,
        threads,
        ..Settings::default()
    };
    for threads in [1, 2] {
        let mut factored = Solver::new(
            Problem {
                dynamics: integrated(),
                cost: t.problem.cost.clone(),
                x0: t.problem.x0,
                stages,
            },
            settings(threads),
        )
        .unwrap();
        let mut formed = Solver::new(
            Problem {
                dynamics: Unfactored(integrated()),
                cost: t.problem.cost.clone(),
                x0: t.problem.x0,
                stages,
            },
            settings(threads),
        )
        .unwrap();
        factored.initialize(&guess).unwrap();
        formed.initialize(&guess).unwrap();
        for _ in 0..2 {
            let a = factored.iterate().unwrap();
            let b = formed.iterate().unwrap();
            assert!(matches!(a, IterationOutcome::Continue(_)), "{a:?}");
            assert!(matches!(b, IterationOutcome::Continue(_)), "{b:?}");
        }
        // Same iterates up to the rounding of A G against the eliminated B.
        let worst = |p: &[State], q: &[State]| {
            p.iter()
                .zip(q)
                .map(|(p, q)| (p - q).amax() / q.amax())
                .fold(0.0, f64::max)
        };
        let dx = worst(factored.x(), formed.x());
        assert!(
            dx < 1e-9,
            "{threads} thread(s): states differ by {dx:e} relative"
        );
        let du = factored
            .u()
            .iter()
            .zip(formed.u())
            .map(|(p, q)| (p - q).amax() / q.amax().max(1.0))
            .fold(0.0, f64::max);
        assert!(
            du < 1e-9,
            "{threads} thread(s): controls differ by {du:e} relative"
        );
        // And the step was not nothing: the iterate moved off the guess.
        let moved = worst(factored.x(), &guess.x);
        assert!(moved > 1e-6, "the iterate moved by only {moved:e}");
    }
}
