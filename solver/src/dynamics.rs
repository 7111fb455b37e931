//! The two ways a model reaches the solver.
//!
//! The solver only ever consumes [`DiscreteDynamics`]: the end state of one control interval and its exact
//! Jacobians. A continuous-time model ([`ContinuousModel`], hand-written or generated) becomes one through
//! an integrator that also integrates the sensitivity ODE (see `integrator`).

use nalgebra::{SMatrix, SVector};

/// A run of `count` states that are exactly the rates of as many others: x'_(first + i) =
/// x_(source + i), so that rows first..first + count of A_c are the unit rows e_(source + i)'. A
/// mechanical model's joint angles and their velocities (q_j' = v_j) are such a run. Solving
/// (I - h A_c) y = g, those rows say y_(first + i) = g_(first + i) + h y_(source + i): what remains
/// is the Schur complement of the other NX - count states, and the backward-Euler elimination
/// solves only that (HyQ: 24 of its 36 states).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RateRows {
    pub first: usize,
    pub count: usize,
    pub source: usize,
}

impl RateRows {
    /// No rate rows.
    pub const NONE: Self = Self {
        first: 0,
        count: 0,
        source: 0,
    };

    /// Whether both runs lie within `nx` states and do not overlap (the source states are among
    /// the ones the reduced system solves for).
    pub const fn fits(&self, nx: usize) -> bool {
        self.count == 0
            || self.first + self.count <= nx
                && self.source + self.count <= nx
                && (self.source + self.count <= self.first
                    || self.first + self.count <= self.source)
    }

    /// Whether A_c's declared rows are exactly their unit rows.
    pub fn hold<const NX: usize>(&self, a_c: &SMatrix<f64, NX, NX>) -> bool {
        let cols = a_c.data.0.iter().enumerate();
        self.fits(NX) && cols.fold(true, |hold, (j, col)| hold & self.hold_in_column(j, col))
    }

    /// Whether column j of A_c is that of the unit rows in the declared rows (1 where j is
    /// source + i, else 0); the declaration must fit.
    #[inline(always)]
    pub(crate) fn hold_in_column<const NX: usize>(&self, j: usize, col: &[f64; NX]) -> bool {
        let mut hold = true;
        for (i, v) in col[self.first..self.first + self.count].iter().enumerate() {
            hold &= *v == if j == self.source + i { 1.0 } else { 0.0 };
        }
        hold
    }
}

/// A continuous-time model x' = f(x, u) with its Jacobians A_c = df/dx and B_c = df/du.
///
/// `Sync` because rollouts of the shooting intervals run on several threads at once.
pub trait ContinuousModel<const NX: usize, const NU: usize>: Sync {
    /// x' = f(x, u).
    fn f(&self, x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> SVector<f64, NX>;

    /// f(x, u) together with A_c and B_c, written into the caller's matrices (no allocation).
    fn f_jac(
        &self,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        a_c: &mut SMatrix<f64, NX, NX>,
        b_c: &mut SMatrix<f64, NX, NU>,
    ) -> SVector<f64, NX>;

    /// How many leading states are the positions q of a mechanical model x = (q, v) whose rates q' =
    /// G(q) v depend on the state alone. Their rows of I - dt A_c are sparse and near the identity for
    /// a small dt, and the backward-Euler sensitivities pivot on them first, which skips most of their
    /// elimination. 0, the default, declares nothing; any value gives the same A_n, B_n up to round-off.
    fn positions(&self) -> usize {
        0
    }

    /// The states that are rates of others ([`RateRows`]), which the backward-Euler elimination
    /// then leaves out of the system it solves; [`RateRows::NONE`], the default, declares none.
    /// A declaration must fit the states (else the elimination's instance fails to compile) and
    /// is tested on every A_c the elimination sees: where a declared row is not its unit row, the
    /// full elimination runs, so a wrong declaration costs time, not accuracy. An associated
    /// constant rather than a method so that the reduced elimination's loops have trip counts
    /// known at compile time; that makes the trait not `dyn`-compatible (the solver only uses it
    /// generically).
    const RATE_ROWS: RateRows = RateRows::NONE;

    /// f, A_c and B_c at several states, input i's into `xdot[i]`, `a_c[i]`, `b_c[i]` (the five
    /// slices have one length): the solver linearises blocks of stages. By default [`Self::f_jac`]
    /// one after the other; generated models run each four states in the lanes of their emitted
    /// lane instance, one state per lane of every value (the same values bit for bit).
    fn f_jac_block(
        &self,
        x: &[SVector<f64, NX>],
        u: &[SVector<f64, NU>],
        xdot: &mut [SVector<f64, NX>],
        a_c: &mut [SMatrix<f64, NX, NX>],
        b_c: &mut [SMatrix<f64, NX, NU>],
    ) {
        let out = xdot.iter_mut().zip(a_c).zip(b_c);
        for ((x, u), ((f, a), b)) in x.iter().zip(u).zip(out) {
            *f = self.f_jac(x, u, a, b);
        }
    }

    /// [`Self::f_jac_block`] for states scattered over the caller's storage: input i is `*x[i]`,
    /// `*u[i]`, its outputs go to `*xdot[i]`, `*a_c[i]`, `*b_c[i]` (the five slices have one
    /// length; the solver passes up to four). The solver's lockstep rollouts step several shooting
    /// intervals side by side, each stage writing its sensitivities into its own slot. By default
    /// [`Self::f_jac`] one after the other; generated models run every four inputs in the lanes of
    /// their emitted lane instance (the same values bit for bit). Slices of references rather than a
    /// const-generic method: one compiled instance in the model's crate, which the contiguous
    /// [`Self::f_jac_block`] shares.
    fn f_jac_scattered(
        &self,
        x: &[&SVector<f64, NX>],
        u: &[&SVector<f64, NU>],
        xdot: &mut [&mut SVector<f64, NX>],
        a_c: &mut [&mut SMatrix<f64, NX, NX>],
        b_c: &mut [&mut SMatrix<f64, NX, NU>],
    ) {
        let out = xdot.iter_mut().zip(a_c).zip(b_c);
        for ((x, u), ((f, a), b)) in x.iter().zip(u).zip(out) {
            **f = self.f_jac(x, u, a, b);
        }
    }
}

/// The discrete map of one control interval, F(x_n, u_n), and its sensitivities A_n, B_n: what the solver
/// consumes.
pub trait DiscreteDynamics<const NX: usize, const NU: usize>: Sync {
    /// F(x_n, u_n): the state at the end of control interval n.
    fn step(&self, n: usize, x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> SVector<f64, NX>;

    /// F(x_n, u_n) with A_n = dF/dx and B_n = dF/du written into the caller's matrices.
    fn step_with_sensitivities(
        &self,
        n: usize,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        a: &mut SMatrix<f64, NX, NX>,
        b: &mut SMatrix<f64, NX, NU>,
    ) -> SVector<f64, NX>;

    /// A_n and B_n alone, for a caller that already has F(x_n, u_n): the solver linearises the
    /// iterate its rollout has just produced. By default [`Self::step_with_sensitivities`] with the
    /// state dropped; an implementation whose Jacobians do not come out of the state's integration (an
    /// approximation at (x_n, u_n)) overrides it and skips the integration.
    fn sensitivities(
        &self,
        n: usize,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        a: &mut SMatrix<f64, NX, NX>,
        b: &mut SMatrix<f64, NX, NU>,
    ) {
        self.step_with_sensitivities(n, x, u, a, b);
    }

    /// A_n and either B_n (returns false) or a G_n with B_n = A_n G_n (returns true), for the
    /// solver's LQ data, whose sweeps use G_n without forming B_n. By default
    /// [`Self::sensitivities`]; the backward-Euler approximation, B_n = A_n dt B_c, overrides it
    /// and skips the NU right-hand sides of its elimination.
    fn sensitivities_factored(
        &self,
        n: usize,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        a: &mut SMatrix<f64, NX, NX>,
        b: &mut SMatrix<f64, NX, NU>,
    ) -> bool {
        self.sensitivities(n, x, u, a, b);
        false
    }

    /// Whether [`Self::step_factored`] gets the state and the sensitivities out of one computation
    /// (the linearly implicit Euler's elimination is the backward-Euler one; exact sensitivities
    /// integrate the state with them): the solver's rollouts then keep them, and the next
    /// iteration linearises only the cost. False by default.
    fn step_yields_sensitivities(&self) -> bool {
        false
    }

    /// Whether [`Self::step_factored`] costs clearly more than [`Self::step`] even when the steps
    /// yield the sensitivities (exact sensitivities: the sensitivity recursion besides the state).
    /// The solver then keeps them only on one thread, and asks for them only in a line search's
    /// first trial, the full step, which is accepted most often; a shorter trial rolls out the
    /// state alone. False by default (the linearly implicit Euler's state needs its elimination
    /// anyway).
    fn yielded_sensitivities_cost_more(&self) -> bool {
        false
    }

    /// F(x_n, u_n) with [`Self::sensitivities_factored`]'s A_n and B_n or G_n (true for G_n). By
    /// default the two one after the other.
    fn step_factored(
        &self,
        n: usize,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        a: &mut SMatrix<f64, NX, NX>,
        b: &mut SMatrix<f64, NX, NU>,
    ) -> (SVector<f64, NX>, bool) {
        let t = self.sensitivities_factored(n, x, u, a, b);
        (self.step(n, x, u), t)
    }

    /// [`Self::step_factored`] for several stages side by side, typically of different shooting
    /// intervals (lane i: stage `n[i]` from `*x[i]`, `*u[i]`, its sensitivities into `*a[i]`,
    /// `*b[i]`, its return value into `out[i]`; the slices have one length, up to four from the
    /// solver). Every lane's results are bit for bit those of [`Self::step_factored`]. By default
    /// one lane after the other; [`crate::Integrated`], when its steps yield the sensitivities,
    /// takes the lanes' f, A_c, B_c from one [`ContinuousModel::f_jac_scattered`]. The solver's
    /// rollouts call it only when [`Self::step_yields_sensitivities`].
    fn step_factored_lanes(
        &self,
        n: &[usize],
        x: &[&SVector<f64, NX>],
        u: &[&SVector<f64, NU>],
        a: &mut [&mut SMatrix<f64, NX, NX>],
        b: &mut [&mut SMatrix<f64, NX, NU>],
        out: &mut [(SVector<f64, NX>, bool)],
    ) {
        lanes_one_by_one(self, n, x, u, a, b, out);
    }

    /// [`Self::sensitivities_factored`] for the stages n0, n0 + 1, ... of a block (stage n0 + i
    /// from `x[i]`, `u[i]` into `a[i]`, `b[i]`, `factored[i]`; the slices have one length). By
    /// default one stage after the other; [`crate::Integrated`]'s backward Euler takes the
    /// model's A_c, B_c for the whole block in one [`ContinuousModel::f_jac_block`].
    fn sensitivities_factored_block(
        &self,
        n0: usize,
        x: &[SVector<f64, NX>],
        u: &[SVector<f64, NU>],
        a: &mut [SMatrix<f64, NX, NX>],
        b: &mut [SMatrix<f64, NX, NU>],
        factored: &mut [bool],
    ) {
        factored_one_by_one(self, n0, x, u, a, b, factored);
    }
}

/// [`DiscreteDynamics::sensitivities_factored_block`] as one [`DiscreteDynamics::sensitivities_factored`]
/// per stage.
pub(crate) fn factored_one_by_one<D, const NX: usize, const NU: usize>(
    d: &D,
    n0: usize,
    x: &[SVector<f64, NX>],
    u: &[SVector<f64, NU>],
    a: &mut [SMatrix<f64, NX, NX>],
    b: &mut [SMatrix<f64, NX, NU>],
    factored: &mut [bool],
) where
    D: DiscreteDynamics<NX, NU> + ?Sized,
{
    let models = a.iter_mut().zip(b.iter_mut()).zip(factored.iter_mut());
    for (i, ((x, u), ((a, b), t))) in x.iter().zip(u).zip(models).enumerate() {
        *t = d.sensitivities_factored(n0 + i, x, u, a, b);
    }
}

/// [`DiscreteDynamics::step_factored_lanes`] as one [`DiscreteDynamics::step_factored`] per lane.
pub(crate) fn lanes_one_by_one<D, const NX: usize, const NU: usize>(
    d: &D,
    n: &[usize],
    x: &[&SVector<f64, NX>],
    u: &[&SVector<f64, NU>],
    a: &mut [&mut SMatrix<f64, NX, NX>],
    b: &mut [&mut SMatrix<f64, NX, NU>],
    out: &mut [(SVector<f64, NX>, bool)],
) where
    D: DiscreteDynamics<NX, NU> + ?Sized,
{
    let lanes = a.iter_mut().zip(b.iter_mut()).zip(out.iter_mut());
    for (((n, x), u), ((a, b), out)) in n.iter().zip(x).zip(u).zip(lanes) {
        *out = d.step_factored(*n, x, u, a, b);
    }
}
