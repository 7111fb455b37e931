//! Cost interface with a Gauss-Newton quadratic model per stage (eq. 6 of the paper), and a quadratic
//! tracking cost with time-varying references and weights.

use crate::error::SolverError;
use nalgebra::{SMatrix, SVector};

/// Quadratic model of the stage cost around (x_n, u_n), value and gradients: in the increments
/// (dx, du) it reads q + q_x' dx + q_u' du + 1/2 dx' Q dx + 1/2 du' R du + du' P dx, with Q, R, P
/// in a [`StageHessian`].
#[derive(Debug, Clone, PartialEq)]
pub struct StageQuadratic<const NX: usize, const NU: usize> {
    pub q: f64,
    pub q_x: SVector<f64, NX>,
    pub q_u: SVector<f64, NU>,
}

impl<const NX: usize, const NU: usize> Default for StageQuadratic<NX, NU> {
    fn default() -> Self {
        Self {
            q: 0.0,
            q_x: SVector::zeros(),
            q_u: SVector::zeros(),
        }
    }
}

/// The Hessian Q, R, P of a [`StageQuadratic`], apart because a time-invariant cost has one for all
/// stages (15 kB at 36 states and 12 controls, a third of the solver's memory per stage).
///
/// For a Gauss-Newton method Q, R, P are the Gauss-Newton Hessian (residual Jacobians squared), not the
/// exact Hessian: Q >= 0, R > 0 by construction.
#[derive(Debug, Clone, PartialEq)]
pub struct StageHessian<const NX: usize, const NU: usize> {
    pub hess_xx: SMatrix<f64, NX, NX>,
    pub hess_uu: SMatrix<f64, NU, NU>,
    pub hess_ux: SMatrix<f64, NU, NX>,
}

impl<const NX: usize, const NU: usize> Default for StageHessian<NX, NU> {
    fn default() -> Self {
        Self {
            hess_xx: SMatrix::zeros(),
            hess_uu: SMatrix::zeros(),
            hess_ux: SMatrix::zeros(),
        }
    }
}

/// Quadratic model of the terminal cost around x_N: q + q_x' dx + 1/2 dx' Q dx.
#[derive(Debug, Clone, PartialEq)]
pub struct TerminalQuadratic<const NX: usize> {
    pub q: f64,
    pub q_x: SVector<f64, NX>,
    pub hess_xx: SMatrix<f64, NX, NX>,
}

impl<const NX: usize> Default for TerminalQuadratic<NX> {
    fn default() -> Self {
        Self {
            q: 0.0,
            q_x: SVector::zeros(),
            hess_xx: SMatrix::zeros(),
        }
    }
}

/// J = Phi(x_N) + sum_{n<N} L_n(x_n, u_n): values and Gauss-Newton quadratic models.
///
/// `Sync` because stages are quadratised in parallel. The models are written into caller storage so that
/// the solver's per-iteration loop does not allocate.
pub trait Cost<const NX: usize, const NU: usize>: Sync {
    /// L_n(x, u).
    fn stage(&self, n: usize, x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> f64;
    /// The Gauss-Newton model of L_n around (x, u): value and gradients into `out`, the Hessian into
    /// `hess` when there is one. The solver passes `None` when it holds the Hessian already: for a
    /// cost with [`Cost::constant_hessian`], every stage after the first of each linearisation.
    fn stage_quadratic(
        &self,
        n: usize,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        out: &mut StageQuadratic<NX, NU>,
        hess: Option<&mut StageHessian<NX, NU>>,
    );
    /// Whether the Hessian of [`Cost::stage_quadratic`] is the same at every stage and point (a
    /// quadratic cost with constant weights). The solver then stores it once, not once per stage,
    /// and checks it once per linearisation. Asked once, when the solver is built. Default: `false`.
    fn constant_hessian(&self) -> bool {
        false
    }
    /// Phi(x_N).
    fn terminal(&self, x: &SVector<f64, NX>) -> f64;
    /// The Gauss-Newton model of Phi around x.
    fn terminal_quadratic(&self, x: &SVector<f64, NX>, out: &mut TerminalQuadratic<NX>);
    /// The number of stages this cost is defined for, if it is tied to one (the solver checks it).
    fn stages(&self) -> Option<usize> {
        None
    }
}

/// L_n = 1/2 (x - xr_n)' Q_n (x - xr_n) + 1/2 (u - ur_n)' R_n (u - ur_n),
/// Phi = 1/2 (x - xr_N)' Q_N (x - xr_N).
///
/// References and weights vary with the stage. The weights are used as given: a continuous-time running
/// cost integrated with step dt needs its Q_n, R_n multiplied by dt (see [`Self::time_invariant`]). Its
/// Gauss-Newton model is exact.
#[derive(Debug, Clone)]
pub struct QuadraticTrackingCost<const NX: usize, const NU: usize> {
    x_ref: Vec<SVector<f64, NX>>,
    u_ref: Vec<SVector<f64, NU>>,
    q: StageWeights<NX>,
    r: StageWeights<NU>,
    q_final: SMatrix<f64, NX, NX>,
}

/// The weights of all stages, held once when they are all equal: a time-invariant cost over a long
/// horizon would otherwise keep N copies of Q (10 kB per stage at 36 states), and every
/// quadratisation and cost evaluation would stream them through memory. Equal diagonal weights (the
/// usual tracking cost) are held as their diagonal, which makes W e an entrywise product instead of
/// a dense matrix-vector product (the same value: the off-diagonal terms are exact zeros).
#[derive(Debug, Clone)]
enum StageWeights<const N: usize> {
    Diagonal(SVector<f64, N>),
    Shared(SMatrix<f64, N, N>),
    PerStage(Vec<SMatrix<f64, N, N>>),
}

impl<const N: usize> StageWeights<N> {
    /// From one weight per stage (at least one).
    fn new(mut w: Vec<SMatrix<f64, N, N>>) -> Self {
        if w.windows(2).all(|p| p[0] == p[1]) {
            w.truncate(1);
            if let Some(m) = w.pop() {
                let off_diagonal_zero = m
                    .column_iter()
                    .enumerate()
                    .all(|(j, c)| c.iter().enumerate().all(|(i, v)| i == j || *v == 0.0));
                return if off_diagonal_zero {
                    StageWeights::Diagonal(SVector::from_fn(|i, _| m[(i, i)]))
                } else {
                    StageWeights::Shared(m)
                };
            }
        }
        StageWeights::PerStage(w)
    }

    /// out = W_n e.
    fn mul_to(&self, n: usize, e: &SVector<f64, N>, out: &mut SVector<f64, N>) {
        match self {
            StageWeights::Diagonal(d) => *out = e.component_mul(d),
            // `mul_to` reads the weights in place: `w * e` would copy the N x N matrix first.
            StageWeights::Shared(m) => m.mul_to(e, out),
            StageWeights::PerStage(w) => w[n].mul_to(e, out),
        }
    }

    /// out = W_n.
    fn copy_to(&self, n: usize, out: &mut SMatrix<f64, N, N>) {
        match self {
            StageWeights::Diagonal(d) => {
                out.fill(0.0);
                for (i, v) in d.iter().enumerate() {
                    out[(i, i)] = *v;
                }
            }
            StageWeights::Shared(m) => out.copy_from(m),
            StageWeights::PerStage(w) => out.copy_from(&w[n]),
        }
    }

    fn is_constant(&self) -> bool {
        !matches!(self, StageWeights::PerStage(_))
    }

    fn heap_bytes(&self) -> usize {
        match self {
            StageWeights::Diagonal(_) | StageWeights::Shared(_) => 0,
            StageWeights::PerStage(w) => std::mem::size_of_val(&w[..]),
        }
    }
}

impl<const NX: usize, const NU: usize> QuadraticTrackingCost<NX, NU> {
    /// `x_ref` has N + 1 entries (the last one is the terminal target), `u_ref`, `q`, `r` have N.
    /// Every R_n must be symmetric positive definite, Q_n and Q_N symmetric positive semidefinite (checked
    /// as symmetric and with a Cholesky factorisation of R_n).
    pub fn new(
        x_ref: Vec<SVector<f64, NX>>,
        u_ref: Vec<SVector<f64, NU>>,
        q: Vec<SMatrix<f64, NX, NX>>,
        r: Vec<SMatrix<f64, NU, NU>>,
        q_final: SMatrix<f64, NX, NX>,
    ) -> Result<Self, SolverError> {
        let n = u_ref.len();
        if n == 0 {
            return Err(SolverError::EmptyHorizon);
        }
        for (what, found, expected) in [
            ("x_ref", x_ref.len(), n + 1),
            ("q", q.len(), n),
            ("r", r.len(), n),
        ] {
            if found != expected {
                return Err(SolverError::WrongLength {
                    what,
                    expected,
                    found,
                });
            }
        }
        for (k, rk) in r.iter().enumerate() {
            if !rk.iter().all(|v| v.is_finite()) || rk.cholesky().is_none() {
                return Err(SolverError::RNotPositiveDefinite {
                    iteration: 0,
                    stage: k,
                });
            }
        }
        let finite_vec = |what, v: &[SVector<f64, NX>]| {
            v.iter()
                .position(|x| !x.iter().all(|e| e.is_finite()))
                .map_or(Ok(()), |stage| {
                    Err(SolverError::NonFiniteGuess { what, stage })
                })
        };
        finite_vec("x_ref", &x_ref)?;
        if let Some(stage) = u_ref.iter().position(|u| !u.iter().all(|e| e.is_finite())) {
            return Err(SolverError::NonFiniteGuess {
                what: "u_ref",
                stage,
            });
        }
        if let Some(stage) = q.iter().position(|m| !m.iter().all(|e| e.is_finite())) {
            return Err(SolverError::NonFiniteGuess { what: "q", stage });
        }
        if !q_final.iter().all(|e| e.is_finite()) {
            return Err(SolverError::NonFiniteGuess {
                what: "q_final",
                stage: n,
            });
        }
        Ok(Self {
            x_ref,
            u_ref,
            q: StageWeights::new(q),
            r: StageWeights::new(r),
            q_final,
        })
    }

    /// Constant references and weights over `stages` stages with running weights scaled by `dt`:
    /// L_n = dt/2 (|x - x_ref|_Q^2 + |u - u_ref|_R^2), Phi = 1/2 |x - x_final|_{Q_N}^2.
    #[allow(clippy::too_many_arguments)]
    pub fn time_invariant(
        stages: usize,
        dt: f64,
        x_ref: SVector<f64, NX>,
        u_ref: SVector<f64, NU>,
        q: SMatrix<f64, NX, NX>,
        r: SMatrix<f64, NU, NU>,
        x_final: SVector<f64, NX>,
        q_final: SMatrix<f64, NX, NX>,
    ) -> Result<Self, SolverError> {
        let mut xr = vec![x_ref; stages + 1];
        if let Some(last) = xr.last_mut() {
            *last = x_final;
        }
        Self::new(
            xr,
            vec![u_ref; stages],
            vec![q * dt; stages],
            vec![r * dt; stages],
            q_final,
        )
    }
}

impl<const NX: usize, const NU: usize> QuadraticTrackingCost<NX, NU> {
    /// Heap memory of the references and per-stage weights in bytes (linear in N).
    pub fn heap_bytes(&self) -> usize {
        std::mem::size_of_val(&self.x_ref[..])
            + std::mem::size_of_val(&self.u_ref[..])
            + self.q.heap_bytes()
            + self.r.heap_bytes()
    }
}

impl<const NX: usize, const NU: usize> Cost<NX, NU> for QuadraticTrackingCost<NX, NU> {
    fn stage(&self, n: usize, x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> f64 {
        let ex = x - self.x_ref[n];
        let eu = u - self.u_ref[n];
        let (mut qx, mut ru) = (SVector::<f64, NX>::zeros(), SVector::<f64, NU>::zeros());
        self.q.mul_to(n, &ex, &mut qx);
        self.r.mul_to(n, &eu, &mut ru);
        0.5 * (qx.dot(&ex) + ru.dot(&eu))
    }

    fn stage_quadratic(
        &self,
        n: usize,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        out: &mut StageQuadratic<NX, NU>,
        hess: Option<&mut StageHessian<NX, NU>>,
    ) {
        let ex = x - self.x_ref[n];
        let eu = u - self.u_ref[n];
        self.q.mul_to(n, &ex, &mut out.q_x);
        self.r.mul_to(n, &eu, &mut out.q_u);
        out.q = 0.5 * (out.q_x.dot(&ex) + out.q_u.dot(&eu));
        if let Some(h) = hess {
            self.q.copy_to(n, &mut h.hess_xx);
            self.r.copy_to(n, &mut h.hess_uu);
            h.hess_ux.fill(0.0);
        }
    }

    /// Equal weights at every stage (held once, see `StageWeights`).
    fn constant_hessian(&self) -> bool {
        self.q.is_constant() && self.r.is_constant()
    }

    fn terminal(&self, x: &SVector<f64, NX>) -> f64 {
        let e = x - self.x_ref[self.u_ref.len()];
        let mut qe = SVector::<f64, NX>::zeros();
        self.q_final.mul_to(&e, &mut qe);
        0.5 * qe.dot(&e)
    }

    fn terminal_quadratic(&self, x: &SVector<f64, NX>, out: &mut TerminalQuadratic<NX>) {
        let e = x - self.x_ref[self.u_ref.len()];
        self.q_final.mul_to(&e, &mut out.q_x);
        out.q = 0.5 * out.q_x.dot(&e);
        out.hess_xx.copy_from(&self.q_final);
    }

    fn stages(&self) -> Option<usize> {
        Some(self.u_ref.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tracking_cost_values_and_models_agree() {
        let q = SMatrix::<f64, 2, 2>::new(2.0, 0.5, 0.5, 1.0);
        let r = SMatrix::<f64, 1, 1>::new(0.3);
        let c = QuadraticTrackingCost::time_invariant(
            4,
            0.1,
            SVector::from([1.0, -1.0]),
            SVector::from([0.5]),
            q,
            r,
            SVector::from([0.0, 2.0]),
            q * 10.0,
        )
        .unwrap();
        let x = SVector::from([0.2, 0.4]);
        let u = SVector::from([-1.0]);
        // By hand: ex = (-0.8, 1.4), eu = -1.5.
        let ex = SVector::from([-0.8, 1.4]);
        let by_hand = 0.05 * ((q * ex).dot(&ex) + 0.3 * 2.25);
        assert!((c.stage(2, &x, &u) - by_hand).abs() < 1e-15);
        let (mut m, mut h) = (StageQuadratic::default(), StageHessian::default());
        c.stage_quadratic(2, &x, &u, &mut m, Some(&mut h));
        assert!((m.q - by_hand).abs() < 1e-15);
        // The model is exact: evaluate it at an increment and compare with the cost.
        let dx = SVector::from([0.3, -0.7]);
        let du = SVector::from([0.9]);
        let model = m.q
            + m.q_x.dot(&dx)
            + m.q_u.dot(&du)
            + 0.5 * (h.hess_xx * dx).dot(&dx)
            + 0.5 * (h.hess_uu * du).dot(&du)
            + (h.hess_ux * dx).dot(&du);
        assert!((model - c.stage(2, &(x + dx), &(u + du))).abs() < 1e-14);
        let mut t = TerminalQuadratic::default();
        c.terminal_quadratic(&x, &mut t);
        let tmodel = t.q + t.q_x.dot(&dx) + 0.5 * (t.hess_xx * dx).dot(&dx);
        assert!((tmodel - c.terminal(&(x + dx))).abs() < 1e-13);
    }

    #[test]
    fn equal_weights_are_held_once_and_per_stage_weights_per_stage() {
        let x_ref = vec![SVector::<f64, 2>::zeros(); 4];
        let u_ref = vec![SVector::<f64, 1>::zeros(); 3];
        let q = |k: f64| SMatrix::<f64, 2, 2>::new(1.0 + k, 0.0, 0.0, 2.0);
        let r = vec![SMatrix::<f64, 1, 1>::new(1.0); 3];
        let shared = QuadraticTrackingCost::new(
            x_ref.clone(),
            u_ref.clone(),
            vec![q(0.0); 3],
            r.clone(),
            q(0.0),
        )
        .unwrap();
        let varying =
            QuadraticTrackingCost::new(x_ref, u_ref, vec![q(0.0), q(1.0), q(2.0)], r, q(0.0))
                .unwrap();
        let refs = 4 * 16 + 3 * 8;
        assert_eq!(shared.heap_bytes(), refs);
        // R is equal at every stage in both.
        assert_eq!(varying.heap_bytes(), refs + 3 * 32);
        let (x, u) = (SVector::from([1.0, 0.0]), SVector::from([0.0]));
        for n in 0..3 {
            assert_eq!(shared.stage(n, &x, &u), 0.5);
            assert_eq!(varying.stage(n, &x, &u), 0.5 * (1.0 + n as f64));
        }
        // Only the shared weights make a constant Hessian.
        assert!(shared.constant_hessian());
        assert!(!varying.constant_hessian());
    }

    #[test]
    fn diagonal_weights_give_the_dense_products_exactly() {
        let q = SMatrix::<f64, 3, 3>::from_diagonal(&SVector::from([2.0, 0.3, 7.0]));
        let r = SMatrix::<f64, 2, 2>::from_diagonal(&SVector::from([0.1, 0.9]));
        let xr = SVector::from([0.3, -1.0, 0.25]);
        let ur = SVector::from([0.5, -0.5]);
        let c = QuadraticTrackingCost::time_invariant(4, 0.1, xr, ur, q, r, xr, q * 10.0).unwrap();
        assert!(matches!(c.q, StageWeights::Diagonal(_)) && c.constant_hessian());
        let (x, u) = (SVector::from([0.7, 0.1, -2.0]), SVector::from([0.2, 1.3]));
        // Dense products with the same (dt-scaled) weights.
        let (qd, rd) = (q * 0.1, r * 0.1);
        let (qe, re) = (qd * (x - xr), rd * (u - ur));
        assert_eq!(
            c.stage(1, &x, &u),
            0.5 * (qe.dot(&(x - xr)) + re.dot(&(u - ur)))
        );
        let (mut m, mut h) = (StageQuadratic::default(), StageHessian::default());
        c.stage_quadratic(1, &x, &u, &mut m, Some(&mut h));
        assert_eq!((m.q_x, m.q_u), (qe, re));
        assert_eq!((h.hess_xx, h.hess_uu), (qd, rd));
        assert_eq!(h.hess_ux, SMatrix::<f64, 2, 3>::zeros());
    }

    #[test]
    fn bad_weights_and_lengths_are_errors() {
        let z2 = SVector::<f64, 1>::zeros();
        let err = QuadraticTrackingCost::<1, 1>::new(
            vec![z2; 3],
            vec![z2; 2],
            vec![SMatrix::identity(); 2],
            vec![SMatrix::identity(), SMatrix::from([[-1.0]])],
            SMatrix::identity(),
        )
        .unwrap_err();
        assert_eq!(
            err,
            SolverError::RNotPositiveDefinite {
                iteration: 0,
                stage: 1
            }
        );
        let err = QuadraticTrackingCost::<1, 1>::new(
            vec![z2; 2],
            vec![z2; 2],
            vec![SMatrix::identity(); 2],
            vec![SMatrix::identity(); 2],
            SMatrix::identity(),
        )
        .unwrap_err();
        assert_eq!(
            err,
            SolverError::WrongLength {
                what: "x_ref",
                expected: 3,
                found: 2
            }
        );
    }
}
