//! The paper's illustrative one-dimensional system (Sec. IV-A): x' = (1 + x) x + u, slightly nonlinear and
//! unstable, with x(0) = 1.5, dt = 0.01 s, N = 300, and the cost
//! J = sum_{n<N} 1/2 R u_n^2 dt + 1/2 Q_N x_N^2, R = 0.01, Q_N = 10 (target x_N = 0).

use gnms_solver::{
    ContinuousModel, InitialGuess, Integrated, IntegratorSettings, Problem, QuadraticTrackingCost,
    Sensitivity, SolverError,
};
use nalgebra::{SMatrix, SVector};

/// x' = (1 + x) x + u.
#[derive(Debug, Clone, Copy, Default)]
pub struct Scalar;

impl ContinuousModel<1, 1> for Scalar {
    fn f(&self, x: &SVector<f64, 1>, u: &SVector<f64, 1>) -> SVector<f64, 1> {
        SVector::from([(1.0 + x[0]) * x[0] + u[0]])
    }

    fn f_jac(
        &self,
        x: &SVector<f64, 1>,
        u: &SVector<f64, 1>,
        a_c: &mut SMatrix<f64, 1, 1>,
        b_c: &mut SMatrix<f64, 1, 1>,
    ) -> SVector<f64, 1> {
        a_c[0] = 1.0 + 2.0 * x[0];
        b_c[0] = 1.0;
        self.f(x, u)
    }
}

/// Initial state x(0).
pub const X0: f64 = 1.5;
/// Control interval.
pub const DT: f64 = 0.01;
/// Number of stages.
pub const STAGES: usize = 300;
/// Control weight of the running cost (multiplied by dt).
pub const R: f64 = 0.01;
/// Terminal weight.
pub const Q_FINAL: f64 = 10.0;
/// Gain of the stabilising feedback u = u_guess + K (x - x_guess) used by every variant's first rollout.
///
/// Frozen at x_guess = 1.5, the closed loop x' = (1 + x) x + K (x - 1.5) has an equilibrium (a stable
/// one) only if (1 + K)^2 + 6 K > 0, i.e. K < -4 - sqrt(15) = -7.87; K = -10 has its stable equilibrium
/// at 2.2, and near the target (x_guess = 0) at x = 0, so every initial rollout stays bounded.
pub const FEEDBACK_GAIN: f64 = -10.0;

/// The discrete problem of Sec. IV-A: one RK4 step per zero-order-hold control interval, exact
/// sensitivities.
pub type ScalarProblem = Problem<Integrated<Scalar>, QuadraticTrackingCost<1, 1>, 1, 1>;

/// The problem exactly as stated in the paper, with the exact sensitivities of the RK4 map.
pub fn problem() -> Result<ScalarProblem, SolverError> {
    problem_with(Sensitivity::Exact)
}

/// The problem with a chosen sensitivity model: [`Sensitivity::ForwardEulerApprox`] is what the authors'
/// toolbox uses by default (A = I + dt A_c, B = dt B_c), so it shows how the paper's rates come about.
pub fn problem_with(sensitivity: Sensitivity) -> Result<ScalarProblem, SolverError> {
    let settings = IntegratorSettings {
        sensitivity,
        ..IntegratorSettings::rk4(DT)
    };
    let dynamics = Integrated::new(Scalar, settings)?;
    let cost = QuadraticTrackingCost::time_invariant(
        STAGES,
        DT,
        SVector::zeros(),
        SVector::zeros(),
        SMatrix::zeros(),
        SMatrix::from([[R]]),
        SVector::zeros(),
        SMatrix::from([[Q_FINAL]]),
    )?;
    Ok(Problem {
        dynamics,
        cost,
        x0: SVector::from([X0]),
        stages: STAGES,
    })
}

/// The initial guess shared by every variant: states interpolated linearly from x(0) = 1.5 to the target
/// x_N = 0 (dynamically inconsistent), zero controls, and the feedback K = [`FEEDBACK_GAIN`] for the first
/// rollout of each shooting interval.
pub fn initial_guess() -> InitialGuess<1, 1> {
    let x = (0..=STAGES)
        .map(|n| SVector::from([X0 * (1.0 - n as f64 / STAGES as f64)]))
        .collect();
    InitialGuess {
        x,
        u: vec![SVector::zeros(); STAGES],
        feedback: Some(vec![SMatrix::from([[FEEDBACK_GAIN]]); STAGES]),
    }
}
