//! Padding the shifted warm start from the cost's guess ([`RecedingCost::tail_guess`]): on a linear
//! system tracking a dynamically consistent reference, the stages a shift brings in are the
//! reference's, so that a multiple-shooting iteration started on the reference stays there (no
//! defects), where holding the last entry leaves defects in the tail.

use gnms_solver::{
    Cost, DiscreteDynamics, InitialGuess, Nmpc, NmpcError, NmpcSettings, Problem, RecedingCost,
    SolverError, StageHessian, StageQuadratic, TerminalQuadratic, Variant,
};
use nalgebra::{SMatrix, SVector};

type X = SVector<f64, 2>;
type U = SVector<f64, 1>;
const N: usize = 12;

/// A damped oscillator, x+ = A x + B u.
struct Linear;

impl Linear {
    fn a() -> SMatrix<f64, 2, 2> {
        SMatrix::<f64, 2, 2>::new(1.0, 0.1, -0.2, 0.95)
    }
    fn b() -> SMatrix<f64, 2, 1> {
        SMatrix::<f64, 2, 1>::new(0.0, 0.1)
    }
}

impl DiscreteDynamics<2, 1> for Linear {
    fn step(&self, _n: usize, x: &X, u: &U) -> X {
        Self::a() * x + Self::b() * u
    }
    fn step_with_sensitivities(
        &self,
        n: usize,
        x: &X,
        u: &U,
        a: &mut SMatrix<f64, 2, 2>,
        b: &mut SMatrix<f64, 2, 1>,
    ) -> X {
        *a = Self::a();
        *b = Self::b();
        self.step(n, x, u)
    }
}

/// The reference at absolute stages 0..len: a rollout of a sinusoidal input from (1, 0).
fn reference(len: usize) -> (Vec<X>, Vec<U>) {
    let u: Vec<U> = (0..len).map(|j| U::new((0.3 * j as f64).sin())).collect();
    let mut x = vec![X::new(1.0, 0.0)];
    for j in 0..len {
        let next = Linear.step(j, &x[j], &u[j]);
        x.push(next);
    }
    (x, u)
}

/// Tracking of [`reference`] over a receding horizon; `offer` decides whether it offers the
/// reference as the tail guess.
struct Tracking {
    x: Vec<X>,
    u: Vec<U>,
    start: usize,
    offer: bool,
    wrong_length: bool,
}

impl Tracking {
    fn new(offer: bool) -> Self {
        let (x, u) = reference(200);
        Self {
            x,
            u,
            start: 0,
            offer,
            wrong_length: false,
        }
    }
}

impl Cost<2, 1> for Tracking {
    fn stage(&self, n: usize, x: &X, u: &U) -> f64 {
        let (ex, eu) = (x - self.x[self.start + n], u - self.u[self.start + n]);
        0.5 * (ex.norm_squared() + 0.1 * eu.norm_squared())
    }
    fn stage_quadratic(
        &self,
        n: usize,
        x: &X,
        u: &U,
        out: &mut StageQuadratic<2, 1>,
        hess: Option<&mut StageHessian<2, 1>>,
    ) {
        let (ex, eu) = (x - self.x[self.start + n], u - self.u[self.start + n]);
        out.q = self.stage(n, x, u);
        out.q_x = ex;
        out.q_u = eu * 0.1;
        if let Some(h) = hess {
            h.hess_xx = SMatrix::identity();
            h.hess_uu = SMatrix::identity() * 0.1;
            h.hess_ux.fill(0.0);
        }
    }
    fn constant_hessian(&self) -> bool {
        true
    }
    fn terminal(&self, x: &X) -> f64 {
        0.5 * (x - self.x[self.start + N]).norm_squared()
    }
    fn terminal_quadratic(&self, x: &X, out: &mut TerminalQuadratic<2>) {
        out.q_x = x - self.x[self.start + N];
        out.q = 0.5 * out.q_x.norm_squared();
        out.hess_xx = SMatrix::identity();
    }
    fn stages(&self) -> Option<usize> {
        Some(N)
    }
}

impl RecedingCost<2, 1> for Tracking {
    fn advance(&mut self, stages: usize) {
        self.start += stages;
    }
    fn tail_guess(&self) -> Option<(&[X], &[U])> {
        let s = self.start;
        let xn = if self.wrong_length { N } else { N + 1 };
        self.offer.then(|| (&self.x[s..s + xn], &self.u[s..s + N]))
    }
}

fn nmpc(offer: bool, variant: Variant) -> Nmpc<Linear, Tracking, 2, 1> {
    let cost = Tracking::new(offer);
    let guess = InitialGuess {
        x: cost.x[..=N].to_vec(),
        u: cost.u[..N].to_vec(),
        feedback: None,
    };
    let problem = Problem {
        dynamics: Linear,
        cost,
        x0: guess.x[0],
        stages: N,
    };
    let mut mpc = Nmpc::new(
        problem,
        NmpcSettings {
            variant,
            ..Default::default()
        },
    )
    .unwrap();
    mpc.warm_start(&guess).unwrap();
    mpc
}

#[test]
fn shift_pads_the_new_stages_from_the_tail_guess() {
    let (xr, ur) = reference(200);
    let s = 4;
    let mut with = nmpc(true, Variant::gnms());
    let mut held = nmpc(false, Variant::gnms());
    with.shift(s).unwrap();
    held.shift(s).unwrap();
    for i in 0..=N {
        // The kept stages are the old ones moved to the front; the new ones the reference's.
        assert_eq!(with.x()[i], xr[s + i], "x {i}");
        let old = xr[(s + i).min(N)];
        assert_eq!(held.x()[i], old, "held x {i}");
    }
    for i in 0..N {
        assert_eq!(with.u()[i], ur[s + i], "u {i}");
        assert_eq!(held.u()[i], ur[(s + i).min(N - 1)], "held u {i}");
    }
}

#[test]
fn an_iteration_started_on_the_reference_stays_on_it() {
    let (xr, ur) = reference(200);
    for variant in [Variant::gnms(), Variant::gnms_m(3), Variant::ilqr_gnms(3)] {
        let mut with = nmpc(true, variant);
        let mut held = nmpc(false, variant);
        for mpc in [&mut with, &mut held] {
            mpc.shift(5).unwrap();
            mpc.prepare().unwrap();
            mpc.feedback(&xr[5]).unwrap();
        }
        // On the reference the tracking problem's solution is the reference itself.
        let (_, _, d) = with.linearisation();
        let worst = d.iter().map(|v| v.amax()).fold(0.0, f64::max);
        assert!(worst < 1e-12, "{variant}: defect {worst}");
        for i in 0..N {
            assert!((with.u()[i] - ur[5 + i]).amax() < 1e-9, "{variant}: u {i}");
        }
        // Holding the last state and control does not: the tail starts off the reference.
        let (_, _, d) = held.linearisation();
        let worst = d.iter().map(|v| v.amax()).fold(0.0, f64::max);
        assert!(worst > 1e-3, "{variant}: held defect {worst}");
    }
}

#[test]
fn a_tail_guess_of_the_wrong_length_is_an_error() {
    let mut mpc = nmpc(true, Variant::gnms());
    mpc.cost_mut().wrong_length = true;
    match mpc.shift(2) {
        Err(NmpcError::Solver(SolverError::WrongLength {
            what,
            expected,
            found,
        })) => {
            assert_eq!((what, expected, found), ("tail guess x", N + 1, N));
        }
        other => panic!("{other:?}"),
    }
}
