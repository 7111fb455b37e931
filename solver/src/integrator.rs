//! From a continuous-time model to the discrete map the solver consumes.
//!
//! [`Integrated`] wraps any [`ContinuousModel`] into a [`DiscreteDynamics`]: one control interval of length
//! `dt` is integrated with `substeps` steps of an explicit scheme (Euler or classical RK4) under a
//! zero-order-hold control; or with steps of the linearly implicit Euler, whose elimination is that
//! of the backward-Euler sensitivities below. The sensitivities A_n = dF/dx, B_n = dF/du come either
//!
//! - [`Sensitivity::Exact`]: from the sensitivity ODE dPhi_x/dt = A_c Phi_x, dPhi_u/dt = A_c Phi_u + B_c,
//!   Phi_x(0) = I, Phi_u(0) = 0, integrated with the *same* scheme and sub-steps as the state, with A_c, B_c
//!   evaluated at the scheme's own stage points. Differentiating the discrete scheme by hand gives exactly
//!   these recursions, so A_n, B_n are the exact Jacobians of the discrete map F (not an approximation of the
//!   continuous flow's Jacobian). This is what the Gauss-Newton model of the paper needs.
//! - [`Sensitivity::ForwardEulerApprox`]: A_n = I + dt A_c(x_n, u_n), B_n = dt B_c(x_n, u_n), with the full
//!   `dt` regardless of the sub-steps. This is the default of the authors' Control Toolbox and is needed to
//!   reproduce the paper's numbers; it is *not* the Jacobian of F, so Gauss-Newton converges more slowly.
//! - [`Sensitivity::BackwardEulerApprox`]: A_n = (I - dt A_c)^-1, B_n = A_n dt B_c at (x_n, u_n), again
//!   with the full `dt`. The toolbox's documented default discretisation (ct-notes: `BACKWARD_EULER`,
//!   `useSensitivityIntegrator false`): one Jacobian per interval, like the forward-Euler one, but its
//!   linear model stays stable for stiff contacts where I + dt A_c has eigenvalues outside the unit circle.
//!   With one step of [`Scheme::LinearImplicitEuler`] per interval it is that step's Jacobian up to
//!   the terms in the second derivatives of f, and it comes out of the step's own elimination
//!   ([`DiscreteDynamics::step_factored`]).
//!
//! Everything lives on the stack in fixed-size nalgebra types: no allocation per step.

use crate::dynamics::{
    factored_one_by_one, lanes_one_by_one, ContinuousModel, DiscreteDynamics, RateRows,
};
use crate::kernels::{add_scaled_plus, madd, mul_nn, rk4_final, scaled_plus, Accum, Isa};
use nalgebra::{SMatrix, SVector};

/// The explicit one-step scheme used for each sub-step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Scheme {
    /// Explicit (forward) Euler, order 1.
    Euler,
    /// Classical fourth-order Runge-Kutta.
    Rk4,
    /// Linearly implicit (Rosenbrock) Euler, x + h (I - h A_c)^-1 f with A_c, f at the sub-step's
    /// start, order 1: one f_jac and one elimination per sub-step. Exact on linear dynamics' stiff
    /// decays where explicit steps blow up: HyQ's contact dampers (d = 1000 N s/m on feet of a few
    /// hundred grams) need 1 ms Euler steps, and one 4 ms step of this keeps the trot. Its exact
    /// sensitivities would need the second derivatives of f, so it takes the approximations.
    LinearImplicitEuler,
}

/// How the sensitivities A_n, B_n of one control interval are obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Sensitivity {
    /// Exact Jacobians of the discrete map (sensitivity ODE integrated with the same scheme).
    Exact,
    /// A = I + dt A_c, B = dt B_c at (x_n, u_n): the toolbox's `FORWARD_EULER` approximation.
    ForwardEulerApprox,
    /// A = (I - dt A_c)^-1, B = A dt B_c at (x_n, u_n): the toolbox's default `BACKWARD_EULER`.
    BackwardEulerApprox,
}

/// Discretisation settings of one control interval.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct IntegratorSettings {
    pub scheme: Scheme,
    /// Sub-steps per control interval (at least 1); each has length `dt / substeps`.
    pub substeps: usize,
    /// Length of one control interval in seconds (finite, > 0).
    pub dt: f64,
    pub sensitivity: Sensitivity,
}

impl IntegratorSettings {
    /// One RK4 step per interval with exact sensitivities: the paper's 1-D example.
    pub fn rk4(dt: f64) -> Self {
        Self {
            scheme: Scheme::Rk4,
            substeps: 1,
            dt,
            sensitivity: Sensitivity::Exact,
        }
    }
}

/// Bad integrator settings.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IntegratorError {
    #[error("integrator time step dt = {0} must be finite and positive")]
    InvalidDt(f64),
    #[error("integrator needs at least one sub-step per control interval")]
    ZeroSubsteps,
    #[error(
        "exact sensitivities of the linearly implicit Euler need second derivatives of f; \
         use the backward-Euler approximation (its Jacobian up to those terms)"
    )]
    ExactImplicitEuler,
}

/// A continuous-time model integrated over control intervals of length `dt` (zero-order-hold control).
#[derive(Debug, Clone)]
pub struct Integrated<M> {
    model: M,
    settings: IntegratorSettings,
}

impl<M> Integrated<M> {
    /// Wraps `model`; rejects a non-positive or non-finite `dt`, zero sub-steps and exact
    /// sensitivities of the linearly implicit Euler.
    pub fn new(model: M, settings: IntegratorSettings) -> Result<Self, IntegratorError> {
        if !(settings.dt.is_finite() && settings.dt > 0.0) {
            return Err(IntegratorError::InvalidDt(settings.dt));
        }
        if settings.substeps == 0 {
            return Err(IntegratorError::ZeroSubsteps);
        }
        if settings.scheme == Scheme::LinearImplicitEuler
            && settings.sensitivity == Sensitivity::Exact
        {
            return Err(IntegratorError::ExactImplicitEuler);
        }
        Ok(Self { model, settings })
    }

    pub fn model(&self) -> &M {
        &self.model
    }

    pub fn settings(&self) -> &IntegratorSettings {
        &self.settings
    }

    fn h(&self) -> f64 {
        self.settings.dt / self.settings.substeps as f64
    }
}

/// One sub-step of the state only.
#[inline]
fn substep<M: ContinuousModel<NX, NU>, const NX: usize, const NU: usize>(
    m: &M,
    scheme: Scheme,
    x: &SVector<f64, NX>,
    u: &SVector<f64, NU>,
    h: f64,
) -> SVector<f64, NX> {
    match scheme {
        Scheme::Euler => x + m.f(x, u) * h,
        Scheme::Rk4 => {
            let k1 = m.f(x, u);
            let k2 = m.f(&(x + k1 * (0.5 * h)), u);
            let k3 = m.f(&(x + k2 * (0.5 * h)), u);
            let k4 = m.f(&(x + k3 * h), u);
            x + (k1 + (k2 + k3) * 2.0 + k4) * (h / 6.0)
        }
        Scheme::LinearImplicitEuler => {
            let mut a = SMatrix::<f64, NX, NX>::zeros();
            let mut b = SMatrix::<f64, NX, NU>::zeros();
            implicit_euler(m, x, u, h, &mut a, &mut b)
        }
    }
}

/// One linearly implicit Euler step of length h: x + h (I - h A_c)^-1 f, leaving (I - h A_c)^-1 in
/// `a` and h B_c in `b` (with h = dt, the backward-Euler A_n and G_n, bit for bit those of
/// [`Integrated::eliminate`]: the pivots depend on the matrix alone, not on the right-hand side).
/// As there, the position rows are pivoted first and, if that fails, without the restriction; a
/// singular I - h A_c gives NaN everywhere.
fn implicit_euler<M: ContinuousModel<NX, NU>, const NX: usize, const NU: usize>(
    m: &M,
    x: &SVector<f64, NX>,
    u: &SVector<f64, NU>,
    h: f64,
    a: &mut SMatrix<f64, NX, NX>,
    b: &mut SMatrix<f64, NX, NU>,
) -> SVector<f64, NX> {
    let f = m.f_jac(x, u, a, b);
    implicit_euler_from(m, x, u, h, a, b, f)
}

/// [`implicit_euler`] from `f` = f(x, u) and A_c, B_c at (x, u) in `a`, `b`: what it does after
/// its f_jac, the retry's f_jac included (a failed full elimination has overwritten A_c, and B_c
/// has been scaled by h either way).
fn implicit_euler_from<M: ContinuousModel<NX, NU>, const NX: usize, const NU: usize>(
    m: &M,
    x: &SVector<f64, NX>,
    u: &SVector<f64, NU>,
    h: f64,
    a: &mut SMatrix<f64, NX, NX>,
    b: &mut SMatrix<f64, NX, NU>,
    mut f: SVector<f64, NX>,
) -> SVector<f64, NX> {
    let lead = m.positions();
    for (retry, lead) in [lead, 0]
        .into_iter()
        .take(1 + (lead > 0) as usize)
        .enumerate()
    {
        if retry > 0 {
            f = m.f_jac(x, u, a, b);
        }
        *b *= h;
        let mut r = f;
        if shifted_inverse::<M, NX, NU, 1>(a, &mut r, lead, h) {
            return x + r * h;
        }
    }
    a.fill(f64::NAN);
    b.fill(f64::NAN);
    SVector::from_element(f64::NAN)
}

/// States whose exact sensitivities [`Integrated`] integrates side by side (the solver's blocks of
/// stages have four), each f_jac of a sub-step's stages one [`ContinuousModel::f_jac_block`] call.
const LOCKSTEP: usize = 4;

/// Whether four states' sub-step temporaries (A_c, B_c and three sensitivity matrices each, all
/// NX x (NX + NU)) fit in 256 kB of stack: HyQ's 36 x 48 take 221 kB; larger models go one state
/// at a time.
const fn lockstep_fits(nx: usize, nu: usize) -> bool {
    LOCKSTEP * 4 * nx * (nx + nu) * 8 <= 256 << 10
}

/// One sub-step of the state and of the sensitivities (Phi_x, Phi_u) with respect to the interval's
/// initial state and control, for up to L states side by side (state i: `x[i]`, `u[i]`, `phi_x[i]`,
/// `phi_u[i]`), every f_jac of a stage point taken for all of them in one
/// [`ContinuousModel::f_jac_block`]. Each stage derivative of the scheme is differentiated by the
/// chain rule: for k_i = f(y_i, u) with y_i = x + c_i h k_{i-1}, dk_i = A_c(y_i) dy_i + B_c(y_i) du.
/// A state's operations do not depend on L or on the other states: one lane gives the same bits.
#[allow(clippy::too_many_arguments)] // private helper; bundling the state would only obscure the recursion
fn substep_sens_lockstep<
    M: ContinuousModel<NX, NU>,
    const NX: usize,
    const NU: usize,
    const L: usize,
>(
    m: &M,
    scheme: Scheme,
    x: &mut [SVector<f64, NX>],
    u: &[SVector<f64, NU>],
    h: f64,
    phi_x: &mut [SMatrix<f64, NX, NX>],
    phi_u: &mut [SMatrix<f64, NX, NU>],
    first: bool,
) {
    debug_assert!(x.len() <= L, "{} states for {L} lanes", x.len());
    let n = x.len().min(L);
    let mut k = [SVector::<f64, NX>::zeros(); L];
    let mut a = [SMatrix::<f64, NX, NX>::zeros(); L];
    let mut b = [SMatrix::<f64, NX, NU>::zeros(); L];
    match scheme {
        Scheme::LinearImplicitEuler => {
            unreachable!("`Integrated::new` rejects exact sensitivities of the implicit Euler")
        }
        Scheme::Euler => {
            m.f_jac_block(&x[..n], &u[..n], &mut k[..n], &mut a[..n], &mut b[..n]);
            for i in 0..n {
                // On the first sub-step Phi_x = I and Phi_u = 0: the stage derivatives are A_c
                // and B_c themselves (A I = A and A 0 + B = B exactly).
                let (dkx, dku) = if first {
                    (a[i], b[i])
                } else {
                    (prod_x(&a[i], &phi_x[i]), prod_u(&a[i], &phi_u[i], &b[i]))
                };
                phi_x[i] += dkx * h;
                phi_u[i] += dku * h;
                x[i] += k[i] * h;
            }
        }
        Scheme::Rk4 => {
            // Each stage derivative's product goes into its own matrix (k1; k2, to which k3 is
            // added, in acc; k3, then k4), and the elementwise steps around it run in one fused pass
            // each ([`kernels::scaled_plus`] and its kin): as nalgebra operators on values,
            // compiled for the baseline, the stage points, sums and copies were about a fifth of
            // an RK4 iteration. Every entry sees the same operations in the same order as
            // Phi + (k1 + (k2 + k3) 2 + k4) h/6 with the stage points Phi + c h k_i, so the
            // results are bit for bit those of the operator form.
            let mut yx = [SMatrix::<f64, NX, NX>::zeros(); L];
            let mut yu = [SMatrix::<f64, NX, NU>::zeros(); L];
            let mut acc_x = [SMatrix::<f64, NX, NX>::zeros(); L];
            let mut acc_u = [SMatrix::<f64, NX, NU>::zeros(); L];
            let mut k3x = [SMatrix::<f64, NX, NX>::zeros(); L];
            let mut k3u = [SMatrix::<f64, NX, NU>::zeros(); L];
            let mut ks = [[SVector::<f64, NX>::zeros(); L]; 3];
            let mut y = [SVector::<f64, NX>::zeros(); L];
            m.f_jac_block(&x[..n], &u[..n], &mut k[..n], &mut a[..n], &mut b[..n]);
            // k1 of the sensitivities: A_c, B_c themselves on the first sub-step (see Euler),
            // kept in a and b, whose next f_jac then goes to a second pair of matrices.
            let (mut a2, mut b2, mut own_x, mut own_u);
            let (k1x, k1u, a, b) = if first {
                a2 = [SMatrix::<f64, NX, NX>::zeros(); L];
                b2 = [SMatrix::<f64, NX, NU>::zeros(); L];
                (&a, &b, &mut a2, &mut b2)
            } else {
                own_x = [SMatrix::<f64, NX, NX>::zeros(); L];
                own_u = [SMatrix::<f64, NX, NU>::zeros(); L];
                for i in 0..n {
                    prod_x_into(&a[i], &phi_x[i], &mut own_x[i]);
                    prod_u_into(&a[i], &phi_u[i], &b[i], &mut own_u[i]);
                }
                (&own_x, &own_u, &mut a, &mut b)
            };
            for i in 0..n {
                point(&mut yx[i], &k1x[i], 0.5 * h, &phi_x[i]);
                point(&mut yu[i], &k1u[i], 0.5 * h, &phi_u[i]);
                ks[0][i] = k[i];
                y[i] = x[i] + k[i] * (0.5 * h);
            }
            m.f_jac_block(&y[..n], &u[..n], &mut k[..n], &mut a[..n], &mut b[..n]);
            for i in 0..n {
                prod_x_into(&a[i], &yx[i], &mut acc_x[i]);
                prod_u_into(&a[i], &yu[i], &b[i], &mut acc_u[i]);
                point(&mut yx[i], &acc_x[i], 0.5 * h, &phi_x[i]);
                point(&mut yu[i], &acc_u[i], 0.5 * h, &phi_u[i]);
                ks[1][i] = k[i];
                y[i] = x[i] + k[i] * (0.5 * h);
            }
            m.f_jac_block(&y[..n], &u[..n], &mut k[..n], &mut a[..n], &mut b[..n]);
            for i in 0..n {
                prod_x_into(&a[i], &yx[i], &mut k3x[i]);
                prod_u_into(&a[i], &yu[i], &b[i], &mut k3u[i]);
                add_point(&mut acc_x[i], &mut yx[i], &k3x[i], h, &phi_x[i]);
                add_point(&mut acc_u[i], &mut yu[i], &k3u[i], h, &phi_u[i]);
                ks[2][i] = k[i];
                y[i] = x[i] + k[i] * h;
            }
            m.f_jac_block(&y[..n], &u[..n], &mut k[..n], &mut a[..n], &mut b[..n]);
            let w = h / 6.0;
            for i in 0..n {
                // k4 into k3's matrices, which are read no more.
                prod_x_into(&a[i], &yx[i], &mut k3x[i]);
                prod_u_into(&a[i], &yu[i], &b[i], &mut k3u[i]);
                final_sum(&mut phi_x[i], &acc_x[i], &k1x[i], &k3x[i], w);
                final_sum(&mut phi_u[i], &acc_u[i], &k1u[i], &k3u[i], w);
                let (k1, k2, k3) = (ks[0][i], ks[1][i], ks[2][i]);
                x[i] += (k1 + (k2 + k3) * 2.0 + k[i]) * w;
            }
        }
    }
}

/// The stage point of the sensitivities, y = Phi + c k, in one pass ([`scaled_plus`]).
#[inline]
fn point<const R: usize, const C: usize>(
    y: &mut SMatrix<f64, R, C>,
    k: &SMatrix<f64, R, C>,
    c: f64,
    phi: &SMatrix<f64, R, C>,
) {
    scaled_plus(y.as_mut_slice(), k.as_slice(), c, phi.as_slice());
}

/// acc += k and y = Phi + c k in one pass ([`add_scaled_plus`]).
#[inline]
fn add_point<const R: usize, const C: usize>(
    acc: &mut SMatrix<f64, R, C>,
    y: &mut SMatrix<f64, R, C>,
    k: &SMatrix<f64, R, C>,
    c: f64,
    phi: &SMatrix<f64, R, C>,
) {
    add_scaled_plus(
        acc.as_mut_slice(),
        y.as_mut_slice(),
        k.as_slice(),
        c,
        phi.as_slice(),
    );
}

/// Phi += (acc 2 + k1 + k4) w in one pass ([`rk4_final`]).
#[inline]
fn final_sum<const R: usize, const C: usize>(
    phi: &mut SMatrix<f64, R, C>,
    acc: &SMatrix<f64, R, C>,
    k1: &SMatrix<f64, R, C>,
    k4: &SMatrix<f64, R, C>,
    w: f64,
) {
    rk4_final(
        phi.as_mut_slice(),
        acc.as_slice(),
        k1.as_slice(),
        k4.as_slice(),
        w,
    );
}

/// From this many states on, the sensitivity products go to the register-blocked kernels of
/// [`crate::kernels`] (several times faster than nalgebra's fixed-size operators at 36 states); below it
/// nalgebra's inlined code is faster than a dispatched call.
const KERNEL_MIN_NX: usize = 8;

/// A_c P for the state sensitivities.
#[inline]
fn prod_x<const NX: usize>(
    a: &SMatrix<f64, NX, NX>,
    p: &SMatrix<f64, NX, NX>,
) -> SMatrix<f64, NX, NX> {
    let mut c = SMatrix::zeros();
    prod_x_into(a, p, &mut c);
    c
}

/// [`prod_x`] into `out`.
#[inline]
fn prod_x_into<const NX: usize>(
    a: &SMatrix<f64, NX, NX>,
    p: &SMatrix<f64, NX, NX>,
    out: &mut SMatrix<f64, NX, NX>,
) {
    if NX >= KERNEL_MIN_NX {
        mul_nn(a, p, out, Accum::Set);
    } else {
        *out = a * p;
    }
}

/// A_c P + B_c for the control sensitivities.
#[inline]
fn prod_u<const NX: usize, const NU: usize>(
    a: &SMatrix<f64, NX, NX>,
    p: &SMatrix<f64, NX, NU>,
    b: &SMatrix<f64, NX, NU>,
) -> SMatrix<f64, NX, NU> {
    let mut c = SMatrix::zeros();
    prod_u_into(a, p, b, &mut c);
    c
}

/// [`prod_u`] into `out`.
#[inline]
fn prod_u_into<const NX: usize, const NU: usize>(
    a: &SMatrix<f64, NX, NX>,
    p: &SMatrix<f64, NX, NU>,
    b: &SMatrix<f64, NX, NU>,
    out: &mut SMatrix<f64, NX, NU>,
) {
    if NX >= KERNEL_MIN_NX {
        *out = *b;
        mul_nn(a, p, out, Accum::Add);
    } else {
        *out = a * p + b;
    }
}

/// Gauss-Jordan elimination with threshold partial pivoting ([`PIVOT_THRESHOLD`]): `m` := m^-1 in
/// place and `rhs` := m^-1 rhs, false when m is numerically singular (a pivot not above NX eps
/// max|m_ij|) or not finite; then the contents are unspecified.
///
/// Why Gauss-Jordan and this loop order: with column-major storage every update is a full-length
/// column operation, col_j -= f t_j with the multiplier column f, so each of the NX pivots costs
/// (NX - 1 + NU) contiguous axpys of length NX that vectorise completely (no triangular loop bounds),
/// NX^2 (NX + NU) multiply-adds in all, as many as LU with two triangular solves. The inverse is built
/// in place (column k of m, which elimination turns into e_k, holds column k of the inverse), and the
/// row interchanges are undone at the end as column interchanges in reverse order. The right-hand
/// sides need no unscrambling: their rows were interchanged with the system's.
///
/// The pivots are taken [`GJ_BLOCK`] at a time (see [`gauss_jordan_block`]): one pass over the other
/// columns per block instead of one per pivot, the same operations in the same order, so the result
/// is bit for bit that of one pivot at a time.
///
/// With `n` < NX the system is the leading n x n block of `m` and of every column's first n rows
/// (the rest of each column is not read, `largest` aside): its n pivots turn columns 0..n into
/// the inverse, and the other NX - n columns of `m` are right-hand sides like those of `rhs`
/// ([`shifted_inverse`]'s reduced system). A constant of the monomorphised caller, n makes every
/// loop's trip count known: counted at run time, the loops compiled to half-width and scalar code.
#[inline(always)]
fn gauss_jordan_body<const NX: usize, const NU: usize, const FMA: bool>(
    m: &mut [[f64; NX]; NX],
    rhs: &mut [[f64; NX]; NU],
    lead: usize,
    n: usize,
    largest: f64,
) -> bool {
    // Pivots at or below round-off of the largest entry, `largest` = max |m_ij| (NaN skipped),
    // mean a (numerically) singular m; a NaN entry still ends in a non-finite pivot.
    let tiny = n as f64 * f64::EPSILON * largest;
    let mut perm = [0usize; NX];
    let lead = lead.min(n);
    let mut k0 = 0;
    while k0 < n {
        // The leading rows are pivoted among themselves: a block never straddles `lead`.
        let end = if k0 < lead { lead } else { n };
        let sparse = k0 < lead;
        let ok = match end - k0 {
            1 => gauss_jordan_block::<NX, NU, 1, FMA>(m, rhs, k0, end, n, sparse, tiny, &mut perm),
            2 => gauss_jordan_block::<NX, NU, 2, FMA>(m, rhs, k0, end, n, sparse, tiny, &mut perm),
            3 => gauss_jordan_block::<NX, NU, 3, FMA>(m, rhs, k0, end, n, sparse, tiny, &mut perm),
            _ => gauss_jordan_block::<NX, NU, GJ_BLOCK, FMA>(
                m, rhs, k0, end, n, sparse, tiny, &mut perm,
            ),
        };
        if !ok {
            return false;
        }
        k0 += GJ_BLOCK.min(end - k0);
    }
    for k in (0..n).rev() {
        if perm[k] != k {
            m.swap(k, perm[k]);
        }
    }
    true
}

/// max |v| over `v`, NaN skipped (never larger), 0 for an empty slice, in L running maxima so that
/// the loop vectorises, merged pairwise at the end. L = 32 (four AVX-512 registers) for a long slice,
/// which one register's chain of dependent maxima would make several times slower; L = 8 for a column.
#[inline(always)]
fn largest_abs<const L: usize>(v: &[f64]) -> f64 {
    let mut lanes = [0.0f64; L];
    let mut chunks = v.chunks_exact(L);
    for c in &mut chunks {
        for (l, x) in lanes.iter_mut().zip(c) {
            *l = if x.abs() > *l { x.abs() } else { *l };
        }
    }
    let mut w = L / 2;
    while w > 0 {
        for l in 0..w {
            lanes[l] = if lanes[l + w] > lanes[l] {
                lanes[l + w]
            } else {
                lanes[l]
            };
        }
        w /= 2;
    }
    // The rest after the merge, into the one maximum (a maximum does not depend on the order):
    // merged into the lanes first, it was a masked store that the merge's full load then waited
    // for (store forwarding fails across a masked store), about a tenth of HyQ's elimination.
    let mut best = lanes[0];
    for x in chunks.remainder() {
        best = if x.abs() > best { x.abs() } else { best };
    }
    best
}

/// Pivots per block of [`gauss_jordan_body`]: every other column is read and written once per
/// block, and carries the block's panel rows through a chain of B^2 scalar steps. Three was the
/// fastest at HyQ's 36 states (criterion `hyq/step/backward_euler_sensitivities`, f_jac and the
/// elimination with B's 12 columns, builds alternated at 06:27-06:36 on 2026-12-14): 10.92-11.08 us
/// against 11.24-11.68 us with four and 11.44-12.21 us with two; six was slower on the one-thread
/// iteration (1.96-1.97 against 1.83-1.93 ms).
const GJ_BLOCK: usize = 3;

/// The elimination keeps the diagonal entry as the pivot unless it is below this fraction of the
/// largest entry in its column (threshold partial pivoting, as in sparse LU codes; 1 is plain
/// partial pivoting): multipliers stay within 1 / 0.5, and rows move only where the diagonal is
/// weak. A row interchange is scalar loads and stores across every column, on the pivots' chain
/// (each pivot waits for the one before). At HyQ's states along the bench's trot, plain partial
/// pivoting moved the rows of 14 of the 24 pivots, 0.5 moves 6, 0.1 moves 4 and 0.01 none; the
/// largest |(I - h A_c) A - I| was 1.8e-12 for 1 and 1.6e-12 for 0.5 (the right-hand side's
/// relative residual 9e-15 and 5e-15). The tests' stiff mechanical system keeps its residual at
/// 0.5 (1.8e-13, against 1.7e-13) but not at 0.1 (1.1e-12). The implicit-Euler iteration against
/// plain partial pivoting (alternated 2 s rounds, p10 / median of the paired ratios, 2026-12-15,
/// a slow host): one thread 0.969x / 0.963x; two threads 0.993x / 0.998x and 1.016x / 0.991x,
/// within the rounds' spread (the rollouts it shortens are off the sweeping thread's path). With
/// the threshold read at run time in one binary, 0.1 was about a percent and 0.01 about three
/// below 0.5 on one thread: what 0.5's margin costs.
const PIVOT_THRESHOLD: f64 = 0.5;

/// Pivots k0..k0 + B of Gauss-Jordan elimination, each the diagonal entry or, where that is below
/// [`PIVOT_THRESHOLD`] times the largest entry of its column in rows below it up to `end`, that
/// largest entry. First the panel, columns k0..k0 + B, is eliminated
/// one pivot after the other, recording each pivot's multiplier column f_i and 1 / pivot. Then every
/// other column (of m and rhs) takes the B steps in one pass: the step-i factor t_i = col[k0 + i] /
/// pivot_i needs only the panel rows of the column, which are carried along as scalars through the
/// steps before it, and the full-length update col -= f_0 t_0 + ... + f_(B-1) t_(B-1) follows, row
/// by row in step order, before the panel rows take their carried values. A row interchange of step
/// i is applied at once to every column and to the multiplier columns already recorded, whose
/// pending updates then meet the rows where the one-pivot-at-a-time order would have put them.
/// In the blocks of the leading (`sparse`) rows, a column whose panel rows are all zero has nothing
/// to take and is skipped: with the sparse position rows of a mechanical model pivoted first, that is
/// most columns in those blocks. The other blocks (all of them with `lead` 0) test nothing: fill-in
/// has made their columns dense, and there the test cost more than it saved (HyQ's velocity blocks,
/// the dense benchmark).
#[inline(always)]
#[allow(clippy::too_many_arguments)] // the elimination's private step; its state is the body's loop
fn gauss_jordan_block<const NX: usize, const NU: usize, const B: usize, const FMA: bool>(
    m: &mut [[f64; NX]; NX],
    rhs: &mut [[f64; NX]; NU],
    k0: usize,
    end: usize,
    n: usize,
    sparse: bool,
    tiny: f64,
    perm: &mut [usize; NX],
) -> bool {
    let mut f = [[0.0f64; NX]; B];
    let mut inv = [0.0f64; B];
    for i in 0..B {
        let k = k0 + i;
        // The diagonal, unless it is below the threshold of the largest |m_rk|, r >= k: then the
        // first row of that, found in a second vectorisable pass (a running arg-max is a serial
        // chain). A NaN on the diagonal fails as the pivot it would stay.
        if m[k][k].is_nan() {
            return false;
        }
        let best = largest_abs::<8>(&m[k][k..end]);
        let p = if m[k][k].abs() >= PIVOT_THRESHOLD * best {
            k
        } else {
            k + m[k][k..end]
                .iter()
                .position(|v| v.abs() == best)
                .unwrap_or(0)
        };
        perm[k] = p;
        if p != k {
            m.iter_mut().for_each(|c| c.swap(k, p));
            rhs.iter_mut().for_each(|c| c.swap(k, p));
            f[..i].iter_mut().for_each(|c| c.swap(k, p));
        }
        let pivot = m[k][k];
        if !(pivot.is_finite() && pivot.abs() > tiny) {
            return false;
        }
        inv[i] = 1.0 / pivot;
        f[i][..n].copy_from_slice(&m[k][..n]);
        f[i][k] = 0.0;
        for j in (k0..k0 + B).filter(|&j| j != k) {
            let col = &mut m[j];
            // In the sparse blocks most panel columns have nothing to take either (see below);
            // their update would only delay the next pivot's search.
            if sparse && col[k] == 0.0 {
                continue;
            }
            let t = col[k] * inv[i];
            for r in 0..n {
                col[r] = madd::<FMA>(-f[i][r], t, col[r]);
            }
            col[k] = t;
        }
        for (c, fr) in m[k][..n].iter_mut().zip(&f[i][..n]) {
            *c = -fr * inv[i];
        }
        m[k][k] = inv[i];
    }
    // Plain loops: a closure handed to an iterator adaptor would be compiled outside this function's
    // target features, with `mul_add` a library call.
    let (before, rest) = m.split_at_mut(k0);
    for col in before
        .iter_mut()
        .chain(&mut rest[B..])
        .chain(rhs.iter_mut())
    {
        // v != 0.0 (NaN included) is (bits << 1) != 0: one test of the panel rows' OR instead of a
        // branch per row.
        if !sparse
            || col[k0..k0 + B]
                .iter()
                .fold(0u64, |a, v| a | v.to_bits() << 1)
                != 0
        {
            gauss_jordan_update::<NX, B, FMA>(col, &f, &inv, k0, n);
        }
    }
    true
}

/// The B steps of one [`gauss_jordan_block`] on one column outside its panel.
#[inline(always)]
fn gauss_jordan_update<const NX: usize, const B: usize, const FMA: bool>(
    col: &mut [f64; NX],
    f: &[[f64; NX]; B],
    inv: &[f64; B],
    k0: usize,
    n: usize,
) {
    let mut carried = [0.0f64; B];
    carried.copy_from_slice(&col[k0..k0 + B]);
    let mut t = [0.0f64; B];
    for i in 0..B {
        t[i] = carried[i] * inv[i];
        for i2 in 0..B {
            if i2 != i {
                carried[i2] = madd::<FMA>(-f[i][k0 + i2], t[i], carried[i2]);
            }
        }
        carried[i] = t[i];
    }
    for r in 0..n {
        let mut v = col[r];
        for i in 0..B {
            v = madd::<FMA>(-f[i][r], t[i], v);
        }
        col[r] = v;
    }
    col[k0..k0 + B].copy_from_slice(&carried);
}

/// m := I - h m: the matrix of a backward-Euler step from h and A_c, the same products as
/// nalgebra's `*m *= -h` (then 1 added on the diagonal), but in the elimination's vector width
/// (the generic code around it is compiled for the baseline).
#[inline(always)]
fn identity_minus<const NX: usize>(m: &mut [[f64; NX]; NX], h: f64) {
    let minus_h = -h;
    for (j, c) in m.iter_mut().enumerate() {
        for v in c.iter_mut() {
            *v *= minus_h;
        }
        c[j] += 1.0;
    }
}

/// `dst`'s first NX - count rows := c `col` over the states other than the rate rows, in order.
#[inline(always)]
fn gather_others<const NX: usize>(dst: &mut [f64; NX], col: &[f64; NX], c: f64, rates: RateRows) {
    let RateRows { first, count, .. } = rates;
    for k in 0..first {
        dst[k] = c * col[k];
    }
    for k in first..NX - count {
        dst[k] = c * col[k + count];
    }
}

/// m := (I - h m)^-1 and rhs := (I - h m)^-1 rhs through the rate rows' Schur complement (see
/// [`RateRows`]; they must hold in m). With o the other n = NX - count states, r the rate rows and
/// C = -h A_c[o, r], the reduced system is S = (I - h A_c)[o, o] + h C P, where P moves column i to
/// source i's, with right-hand sides -C (for the inverse's r columns) and g_o - C g_r. S is built
/// packed in the leading rows and columns of a copy, C's columns after its n; the leading rows'
/// restriction counts only the other states among them. Then row first + i of the solution is
/// its g row plus h times row source + i (the identity's row for the inverse). False when S is
/// singular, and so is I - h A_c (det(I - h A_c) = det S); `m` and `rhs` are then untouched.
/// None, with both untouched, when the rate rows do not hold in m (tested here, in the vector
/// width of the variant and in the pass that packs the columns: compiled for the baseline before
/// it, the test took a tenth of the step; as a pass of its own, 0-7 % in alternated runs).
#[inline(always)]
fn rate_rows_body<const NX: usize, const NU: usize, const FMA: bool>(
    m: &mut [[f64; NX]; NX],
    rhs: &mut [[f64; NX]; NU],
    lead: usize,
    h: f64,
    rates: RateRows,
) -> Option<bool> {
    let RateRows {
        first,
        count,
        source,
    } = rates;
    let (n, end) = (NX - count, first + count);
    let packed = |state: usize| if state < first { state } else { state - count };
    let mut s = [[0.0f64; NX]; NX];
    let mut r = [[0.0f64; NX]; NU];
    // The rate rows are tested in the same pass over A_c's columns.
    let mut hold = true;
    for (l, col) in s[..n].iter_mut().enumerate() {
        let j = if l < first { l } else { l + count };
        hold &= rates.hold_in_column(j, &m[j]);
        gather_others(col, &m[j], -h, rates);
        col[l] += 1.0;
    }
    let (sys, minus_c) = s.split_at_mut(n);
    for (i, c) in minus_c.iter_mut().enumerate() {
        hold &= rates.hold_in_column(first + i, &m[first + i]);
        gather_others(c, &m[first + i], h, rates);
        let col = &mut sys[packed(source + i)];
        for k in 0..n {
            col[k] = madd::<FMA>(-h, c[k], col[k]);
        }
    }
    for (rq, g) in r.iter_mut().zip(rhs.iter()) {
        gather_others(rq, g, 1.0, rates);
        for (c, gi) in minus_c.iter().zip(&g[first..end]) {
            for k in 0..n {
                rq[k] = madd::<FMA>(c[k], *gi, rq[k]);
            }
        }
    }
    if !hold {
        return None;
    }
    // max |S_ij| and |C_ij|, the unused rows' zeros included: a running maximum per row of the
    // n in use compiled to scalars reassembled into vectors every column, 3 times slower; in
    // chunks of eight rows of the n, the step took 3.09-3.16 against 2.62-2.71 us.
    let largest = largest_abs::<32>(s.as_flattened());
    let lead = lead.min(first) + lead.saturating_sub(end);
    if !gauss_jordan_body::<NX, NU, FMA>(&mut s, &mut r, lead, n, largest) {
        return Some(false);
    }
    // Each entry stored once, from the packed solution alone: rows read back from stores of
    // another width just before wait for them (store forwarding fails), a tenth of the step.
    let src = packed(source);
    for (j, dst) in m.iter_mut().enumerate() {
        let l = if j < first {
            j
        } else if j < end {
            n + j - first
        } else {
            j - count
        };
        let col = &s[l];
        dst[..first].copy_from_slice(&col[..first]);
        for i in 0..count {
            dst[first + i] = h * col[src + i];
        }
        dst[end..].copy_from_slice(&col[first..n]);
        if (first..end).contains(&j) {
            dst[j] += 1.0;
        }
    }
    for (g, rq) in rhs.iter_mut().zip(&r) {
        for i in 0..count {
            g[first + i] = madd::<FMA>(h, rq[src + i], g[first + i]);
        }
        g[..first].copy_from_slice(&rq[..first]);
        g[end..].copy_from_slice(&rq[first..n]);
    }
    Some(true)
}

/// The compiled variants of [`gauss_jordan_body`], as in [`crate::kernels`]: baseline, AVX2 + FMA and
/// AVX-512, chosen at run time; with `shift` = Some(h), m := I - h m first ([`identity_minus`]).
/// And those of [`rate_rows_body`] with a model's [`ContinuousModel::RATE_ROWS`], a constant in
/// each instance.
macro_rules! gauss_jordan_variant {
    ($name:ident, $rates:ident, $fma:literal $(, $feat:literal)?) => {
        $(#[target_feature(enable = $feat)])?
        fn $name<const NX: usize, const NU: usize>(
            m: &mut [[f64; NX]; NX],
            rhs: &mut [[f64; NX]; NU],
            lead: usize,
            shift: Option<f64>,
        ) -> bool {
            if let Some(h) = shift {
                identity_minus(m, h);
            }
            let largest = largest_abs::<32>(m.as_flattened());
            gauss_jordan_body::<NX, NU, $fma>(m, rhs, lead, NX, largest)
        }

        $(#[target_feature(enable = $feat)])?
        fn $rates<M, const NX: usize, const MU: usize, const NU: usize>(
            m: &mut [[f64; NX]; NX],
            rhs: &mut [[f64; NX]; NU],
            lead: usize,
            h: f64,
        ) -> Option<bool>
        where
            M: ContinuousModel<NX, MU>,
        {
            rate_rows_body::<NX, NU, $fma>(m, rhs, lead, h, M::RATE_ROWS)
        }
    };
}
gauss_jordan_variant!(gauss_jordan_baseline, rate_rows_baseline, false);
#[cfg(target_arch = "x86_64")]
gauss_jordan_variant!(gauss_jordan_avx2, rate_rows_avx2, true, "avx2,fma");
#[cfg(target_arch = "x86_64")]
gauss_jordan_variant!(
    gauss_jordan_avx512,
    rate_rows_avx512,
    true,
    "avx512f,avx2,fma"
);

/// A_c := (I - h A_c)^-1 and rhs := (I - h A_c)^-1 rhs, the first `lead` pivots among the first
/// `lead` rows; false when the matrix (or with `lead` > 0 its leading block) is singular. Where
/// the model's [`ContinuousModel::RATE_ROWS`] hold in this A_c, through their Schur complement
/// ([`rate_rows_body`]: at HyQ's 36 states a 24-state system), else by [`gauss_jordan`].
fn shifted_inverse<M, const NX: usize, const MU: usize, const NU: usize>(
    a: &mut SMatrix<f64, NX, NX>,
    rhs: &mut SMatrix<f64, NX, NU>,
    lead: usize,
    h: f64,
) -> bool
where
    M: ContinuousModel<NX, MU>,
{
    const {
        assert!(
            M::RATE_ROWS.fits(NX),
            "ContinuousModel::RATE_ROWS must lie within the states and not overlap its sources"
        )
    };
    if M::RATE_ROWS.count > 0 {
        let (m, rhs) = (&mut a.data.0, &mut rhs.data.0);
        let reduced = match Isa::detect() {
            // SAFETY: as in [`gauss_jordan`].
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => unsafe { rate_rows_avx512::<M, NX, MU, NU>(m, rhs, lead, h) },
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => unsafe { rate_rows_avx2::<M, NX, MU, NU>(m, rhs, lead, h) },
            _ => rate_rows_baseline::<M, NX, MU, NU>(m, rhs, lead, h),
        };
        if let Some(solved) = reduced {
            return solved;
        }
    }
    gauss_jordan(a, rhs, lead, Some(h))
}

/// m := m^-1 and rhs := m^-1 rhs (see [`gauss_jordan_body`]) with the best variant of this CPU, the
/// first `lead` pivots taken among the first `lead` rows; false when m is singular or, with `lead` > 0,
/// its leading block is. With `shift` = Some(h), of I - h m instead of m.
fn gauss_jordan<const NX: usize, const NU: usize>(
    m: &mut SMatrix<f64, NX, NX>,
    rhs: &mut SMatrix<f64, NX, NU>,
    lead: usize,
    shift: Option<f64>,
) -> bool {
    let (m, rhs) = (&mut m.data.0, &mut rhs.data.0);
    match Isa::detect() {
        // SAFETY: `Isa::detect` returns these only after `is_x86_feature_detected!` confirmed every
        // feature the variant is compiled with.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { gauss_jordan_avx512(m, rhs, lead, shift) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { gauss_jordan_avx2(m, rhs, lead, shift) },
        _ => gauss_jordan_baseline(m, rhs, lead, shift),
    }
}

impl<M> Integrated<M> {
    /// A_n, B_n by the chosen [`Sensitivity`], with the end state when it comes out of the same
    /// computation (`Exact`: the state is integrated with the sensitivities) and `None` for the
    /// one-Jacobian approximations at (x_n, u_n) with the full dt, which never integrate the state.
    /// With `factored`, the backward-Euler approximation leaves G = dt B_c in `b` (B = A G) instead
    /// of eliminating it too.
    fn sensitivities_with_state<const NX: usize, const NU: usize>(
        &self,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        a: &mut SMatrix<f64, NX, NX>,
        b: &mut SMatrix<f64, NX, NU>,
        factored: bool,
    ) -> Option<SVector<f64, NX>>
    where
        M: ContinuousModel<NX, NU>,
    {
        let dt = self.settings.dt;
        match self.settings.sensitivity {
            Sensitivity::Exact => {
                let mut y = [*x];
                let (x, u) = (std::slice::from_ref(x), std::slice::from_ref(u));
                let (a, b) = (std::slice::from_mut(a), std::slice::from_mut(b));
                self.exact_lanes::<NX, NU, 1>(x, u, a, b, &mut y);
                return Some(y[0]);
            }
            Sensitivity::ForwardEulerApprox => {
                self.model.f_jac(x, u, a, b);
                *a *= dt;
                for i in 0..NX {
                    a[(i, i)] += 1.0;
                }
                *b *= dt;
            }
            Sensitivity::BackwardEulerApprox => {
                // Position rows first, where pivoting among them fails only if I - dt dq'/dq is
                // singular; then without that restriction, which decides.
                let lead = self.model.positions();
                if !(self.backward_euler(x, u, a, b, lead, factored)
                    || lead > 0 && self.backward_euler(x, u, a, b, 0, factored))
                {
                    // A singular I - dt A_c (an eigenvalue of A_c at 1/dt) leaves the linear model
                    // undefined: NaN makes the solver report a non-finite model at this stage.
                    a.fill(f64::NAN);
                    b.fill(f64::NAN);
                }
            }
        }
        None
    }

    /// A = (I - dt A_c)^-1 and B = A dt B_c in one elimination (with `factored`, B left as dt B_c),
    /// A built in place, the first `lead` pivots among the first `lead` rows; false when that
    /// elimination finds a singular matrix.
    fn backward_euler<const NX: usize, const NU: usize>(
        &self,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        a: &mut SMatrix<f64, NX, NX>,
        b: &mut SMatrix<f64, NX, NU>,
        lead: usize,
        factored: bool,
    ) -> bool
    where
        M: ContinuousModel<NX, NU>,
    {
        self.model.f_jac(x, u, a, b);
        self.eliminate(a, b, lead, factored)
    }

    /// From A_c, B_c in `a`, `b` to [`Self::backward_euler`]'s A and B (or G).
    fn eliminate<const NX: usize, const NU: usize>(
        &self,
        a: &mut SMatrix<f64, NX, NX>,
        b: &mut SMatrix<f64, NX, NU>,
        lead: usize,
        factored: bool,
    ) -> bool
    where
        M: ContinuousModel<NX, NU>,
    {
        let dt = self.settings.dt;
        *b *= dt;
        if factored {
            shifted_inverse::<M, NX, NU, 0>(a, &mut SMatrix::zeros(), lead, dt)
        } else {
            shifted_inverse::<M, NX, NU, NU>(a, b, lead, dt)
        }
    }

    /// The exact sensitivities of up to L stages side by side (stage i from `x[i]`, `u[i]` into
    /// `a[i]`, `b[i]`, its end state into `end[i]`), through [`substep_sens_lockstep`].
    fn exact_lanes<const NX: usize, const NU: usize, const L: usize>(
        &self,
        x: &[SVector<f64, NX>],
        u: &[SVector<f64, NU>],
        a: &mut [SMatrix<f64, NX, NX>],
        b: &mut [SMatrix<f64, NX, NU>],
        end: &mut [SVector<f64, NX>],
    ) where
        M: ContinuousModel<NX, NU>,
    {
        let h = self.h();
        end.copy_from_slice(x);
        a.iter_mut().for_each(|a| a.fill_with_identity());
        b.iter_mut().for_each(|b| b.fill(0.0));
        let scheme = self.settings.scheme;
        for i in 0..self.settings.substeps {
            let (a, b) = (&mut *a, &mut *b);
            substep_sens_lockstep::<M, NX, NU, L>(&self.model, scheme, end, u, h, a, b, i == 0);
        }
    }

    /// Whether the settings are one linearly implicit Euler step per interval with the
    /// backward-Euler sensitivities, whose elimination is the step's.
    fn implicit_step_yields(&self) -> bool {
        self.settings.scheme == Scheme::LinearImplicitEuler
            && self.settings.substeps == 1
            && self.settings.sensitivity == Sensitivity::BackwardEulerApprox
    }

    /// [`DiscreteDynamics::step_factored_lanes`] with exact sensitivities: [`Self::exact_lanes`]
    /// on each [`LOCKSTEP`] lanes, copied in and out of the caller's scattered storage (at HyQ's
    /// size 14 kB per lane each way, against the f_jac calls and 36 x 48 products of every
    /// stage point).
    fn exact_scattered<const NX: usize, const NU: usize>(
        &self,
        x: &[&SVector<f64, NX>],
        u: &[&SVector<f64, NU>],
        a: &mut [&mut SMatrix<f64, NX, NX>],
        b: &mut [&mut SMatrix<f64, NX, NU>],
        out: &mut [(SVector<f64, NX>, bool)],
    ) where
        M: ContinuousModel<NX, NU>,
    {
        let mut xs = [SVector::<f64, NX>::zeros(); LOCKSTEP];
        let mut us = [SVector::<f64, NU>::zeros(); LOCKSTEP];
        let mut am = [SMatrix::<f64, NX, NX>::zeros(); LOCKSTEP];
        let mut bm = [SMatrix::<f64, NX, NU>::zeros(); LOCKSTEP];
        let mut end = [SVector::<f64, NX>::zeros(); LOCKSTEP];
        let outputs = a.chunks_mut(LOCKSTEP).zip(b.chunks_mut(LOCKSTEP));
        let chunks = x.chunks(LOCKSTEP).zip(u.chunks(LOCKSTEP)).zip(outputs);
        for (((x, u), (a, b)), out) in chunks.zip(out.chunks_mut(LOCKSTEP)) {
            let k = x.len();
            (xs.iter_mut().zip(x)).for_each(|(s, x)| *s = **x);
            (us.iter_mut().zip(u)).for_each(|(s, u)| *s = **u);
            let (am, bm, end) = (&mut am[..k], &mut bm[..k], &mut end[..k]);
            self.exact_lanes::<NX, NU, LOCKSTEP>(&xs[..k], &us[..k], am, bm, end);
            for ((((a, b), out), am), (bm, end)) in (a.iter_mut().zip(b.iter_mut()))
                .zip(out)
                .zip(am.iter())
                .zip(bm.iter().zip(end.iter()))
            {
                (**a, **b, *out) = (*am, *bm, (*end, false));
            }
        }
    }

    /// Exact sensitivities of the stages of a block, [`LOCKSTEP`] at a time: A_n, B_n bit for bit
    /// those of one stage at a time (one lane of the same recursion).
    fn exact_lockstep<const NX: usize, const NU: usize>(
        &self,
        x: &[SVector<f64, NX>],
        u: &[SVector<f64, NU>],
        a: &mut [SMatrix<f64, NX, NX>],
        b: &mut [SMatrix<f64, NX, NU>],
    ) where
        M: ContinuousModel<NX, NU>,
    {
        let mut end = [SVector::<f64, NX>::zeros(); LOCKSTEP];
        let chunks = (a.chunks_mut(LOCKSTEP)).zip(b.chunks_mut(LOCKSTEP));
        for ((x, u), (a, b)) in x.chunks(LOCKSTEP).zip(u.chunks(LOCKSTEP)).zip(chunks) {
            self.exact_lanes::<NX, NU, LOCKSTEP>(x, u, a, b, &mut end[..x.len()]);
        }
    }
}

impl<M, const NX: usize, const NU: usize> DiscreteDynamics<NX, NU> for Integrated<M>
where
    M: ContinuousModel<NX, NU>,
{
    fn step(&self, _n: usize, x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> SVector<f64, NX> {
        let h = self.h();
        let mut y = *x;
        for _ in 0..self.settings.substeps {
            y = substep(&self.model, self.settings.scheme, &y, u, h);
        }
        y
    }

    fn step_with_sensitivities(
        &self,
        n: usize,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        a: &mut SMatrix<f64, NX, NX>,
        b: &mut SMatrix<f64, NX, NU>,
    ) -> SVector<f64, NX> {
        self.sensitivities_with_state(x, u, a, b, false)
            .unwrap_or_else(|| self.step(n, x, u))
    }

    /// The approximations skip the state: one f_jac (and for backward Euler one elimination) instead
    /// of that plus the sub-steps' 4 f each.
    fn sensitivities(
        &self,
        _n: usize,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        a: &mut SMatrix<f64, NX, NX>,
        b: &mut SMatrix<f64, NX, NU>,
    ) {
        self.sensitivities_with_state(x, u, a, b, false);
    }

    /// Backward Euler: A = (I - dt A_c)^-1 and G = dt B_c, so that B = A G (the elimination without
    /// its NU right-hand sides).
    fn sensitivities_factored(
        &self,
        _n: usize,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        a: &mut SMatrix<f64, NX, NX>,
        b: &mut SMatrix<f64, NX, NU>,
    ) -> bool {
        self.sensitivities_with_state(x, u, a, b, true);
        self.settings.sensitivity == Sensitivity::BackwardEulerApprox
    }

    /// One linearly implicit Euler step per interval with the backward-Euler sensitivities (the
    /// step's elimination is theirs), and the exact sensitivities, whose recursion integrates the
    /// state (bit for bit [`Self::step`]'s).
    fn step_yields_sensitivities(&self) -> bool {
        self.implicit_step_yields() || self.settings.sensitivity == Sensitivity::Exact
    }

    /// The exact sensitivities: f_jac and the sensitivity products at every stage point, where
    /// the state alone takes f.
    fn yielded_sensitivities_cost_more(&self) -> bool {
        self.settings.sensitivity == Sensitivity::Exact
    }

    fn step_factored(
        &self,
        n: usize,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        a: &mut SMatrix<f64, NX, NX>,
        b: &mut SMatrix<f64, NX, NU>,
    ) -> (SVector<f64, NX>, bool) {
        if self.implicit_step_yields() {
            return (
                implicit_euler(&self.model, x, u, self.settings.dt, a, b),
                true,
            );
        }
        if self.settings.sensitivity == Sensitivity::Exact {
            return (self.step_with_sensitivities(n, x, u, a, b), false);
        }
        let t = self.sensitivities_factored(n, x, u, a, b);
        (self.step(n, x, u), t)
    }

    /// When the steps yield the sensitivities: the lanes' f, A_c, B_c from one
    /// [`ContinuousModel::f_jac_scattered`] per [`LOCKSTEP`] lanes, then each lane's elimination as
    /// [`Self::step_factored`] does it (its retry and NaN on failure included), so every lane is
    /// bit for bit that step.
    fn step_factored_lanes(
        &self,
        n: &[usize],
        x: &[&SVector<f64, NX>],
        u: &[&SVector<f64, NU>],
        a: &mut [&mut SMatrix<f64, NX, NX>],
        b: &mut [&mut SMatrix<f64, NX, NU>],
        out: &mut [(SVector<f64, NX>, bool)],
    ) {
        if self.settings.sensitivity == Sensitivity::Exact && lockstep_fits(NX, NU) {
            return self.exact_scattered(x, u, a, b, out);
        }
        if !self.implicit_step_yields() {
            return lanes_one_by_one(self, n, x, u, a, b, out);
        }
        let h = self.settings.dt;
        let mut f = [SVector::<f64, NX>::zeros(); LOCKSTEP];
        let outputs = a.chunks_mut(LOCKSTEP).zip(b.chunks_mut(LOCKSTEP));
        let chunks = x.chunks(LOCKSTEP).zip(u.chunks(LOCKSTEP)).zip(outputs);
        for (((x, u), (a, b)), out) in chunks.zip(out.chunks_mut(LOCKSTEP)) {
            let k = x.len();
            self.model
                .f_jac_scattered(x, u, &mut f.each_mut()[..k], a, b);
            let lanes = a.iter_mut().zip(b.iter_mut()).zip(out).zip(f);
            for ((x, u), (((a, b), out), f)) in x.iter().zip(u).zip(lanes) {
                *out = (implicit_euler_from(&self.model, x, u, h, a, b, f), true);
            }
        }
    }

    /// Backward Euler: the block's A_c, B_c from one [`ContinuousModel::f_jac_block`], then each
    /// stage's elimination as in [`Self::sensitivities_factored`] (the same A_n, G_n bit for bit).
    fn sensitivities_factored_block(
        &self,
        n0: usize,
        x: &[SVector<f64, NX>],
        u: &[SVector<f64, NU>],
        a: &mut [SMatrix<f64, NX, NX>],
        b: &mut [SMatrix<f64, NX, NU>],
        factored: &mut [bool],
    ) {
        match self.settings.sensitivity {
            Sensitivity::BackwardEulerApprox => {}
            Sensitivity::Exact if lockstep_fits(NX, NU) => {
                factored.fill(false);
                return self.exact_lockstep(x, u, a, b);
            }
            _ => return factored_one_by_one(self, n0, x, u, a, b, factored),
        }
        let mut f = [SVector::<f64, NX>::zeros(); LOCKSTEP];
        let chunks = (a.chunks_mut(LOCKSTEP)).zip(b.chunks_mut(LOCKSTEP));
        for ((x, u), (a, b)) in x.chunks(LOCKSTEP).zip(u.chunks(LOCKSTEP)).zip(chunks) {
            self.model.f_jac_block(x, u, &mut f[..x.len()], a, b);
        }
        let lead = self.model.positions();
        let models = a.iter_mut().zip(b.iter_mut()).zip(factored.iter_mut());
        for ((x, u), ((a, b), t)) in x.iter().zip(u).zip(models) {
            // The single-stage path's retry without the position rows first recomputes A_c, B_c,
            // which the failed elimination has overwritten.
            if !(self.eliminate(a, b, lead, true)
                || lead > 0 && self.backward_euler(x, u, a, b, 0, true))
            {
                a.fill(f64::NAN);
                b.fill(f64::NAN);
            }
            *t = true;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A damped pendulum with a nonlinear input channel: x = (angle, rate), u = (torque, gain).
    #[derive(Debug)]
    struct Pendulum;

    impl ContinuousModel<2, 2> for Pendulum {
        fn f(&self, x: &SVector<f64, 2>, u: &SVector<f64, 2>) -> SVector<f64, 2> {
            SVector::<f64, 2>::new(
                x[1],
                -9.81 * x[0].sin() - 0.3 * x[1] + u[0] * (1.0 + u[1] * x[0]),
            )
        }

        fn f_jac(
            &self,
            x: &SVector<f64, 2>,
            u: &SVector<f64, 2>,
            a_c: &mut SMatrix<f64, 2, 2>,
            b_c: &mut SMatrix<f64, 2, 2>,
        ) -> SVector<f64, 2> {
            *a_c = SMatrix::<f64, 2, 2>::new(0.0, 1.0, -9.81 * x[0].cos() + u[0] * u[1], -0.3);
            *b_c = SMatrix::<f64, 2, 2>::new(0.0, 0.0, 1.0 + u[1] * x[0], u[0] * x[0]);
            self.f(x, u)
        }
    }

    fn central_differences<D: DiscreteDynamics<2, 2>>(
        d: &D,
        x: &SVector<f64, 2>,
        u: &SVector<f64, 2>,
    ) -> (SMatrix<f64, 2, 2>, SMatrix<f64, 2, 2>) {
        let eps = 1e-6;
        let mut a = SMatrix::<f64, 2, 2>::zeros();
        let mut b = SMatrix::<f64, 2, 2>::zeros();
        for j in 0..2 {
            let mut e = SVector::<f64, 2>::zeros();
            e[j] = eps;
            a.set_column(
                j,
                &((d.step(0, &(x + e), u) - d.step(0, &(x - e), u)) / (2.0 * eps)),
            );
            b.set_column(
                j,
                &((d.step(0, x, &(u + e)) - d.step(0, x, &(u - e))) / (2.0 * eps)),
            );
        }
        (a, b)
    }

    #[test]
    fn exact_sensitivities_match_central_differences_of_step() {
        let x = SVector::<f64, 2>::new(0.7, -1.3);
        let u = SVector::<f64, 2>::new(0.4, 2.0);
        for scheme in [Scheme::Euler, Scheme::Rk4] {
            for substeps in [1, 3] {
                let d = Integrated::new(
                    Pendulum,
                    IntegratorSettings {
                        scheme,
                        substeps,
                        dt: 0.05,
                        sensitivity: Sensitivity::Exact,
                    },
                )
                .unwrap();
                let mut a = SMatrix::zeros();
                let mut b = SMatrix::zeros();
                let xn = d.step_with_sensitivities(0, &x, &u, &mut a, &mut b);
                assert_eq!(
                    xn,
                    d.step(0, &x, &u),
                    "{scheme:?}/{substeps}: same end state"
                );
                let (a_fd, b_fd) = central_differences(&d, &x, &u);
                assert!(
                    (a - a_fd).amax() < 1e-8,
                    "{scheme:?}/{substeps}: A {a} vs {a_fd}"
                );
                assert!(
                    (b - b_fd).amax() < 1e-8,
                    "{scheme:?}/{substeps}: B {b} vs {b_fd}"
                );
            }
        }
    }

    /// x' = tanh(W x) + B u with 10 states: large enough for the kernel path of the products.
    #[derive(Debug, Clone)]
    struct Tanh10 {
        w: SMatrix<f64, 10, 10>,
        b: SMatrix<f64, 10, 3>,
    }

    impl ContinuousModel<10, 3> for Tanh10 {
        fn f(&self, x: &SVector<f64, 10>, u: &SVector<f64, 3>) -> SVector<f64, 10> {
            (self.w * x).map(f64::tanh) + self.b * u
        }
        fn f_jac(
            &self,
            x: &SVector<f64, 10>,
            u: &SVector<f64, 3>,
            a_c: &mut SMatrix<f64, 10, 10>,
            b_c: &mut SMatrix<f64, 10, 3>,
        ) -> SVector<f64, 10> {
            let z = self.w * x;
            for i in 0..10 {
                let s = 1.0 - z[i].tanh().powi(2);
                for j in 0..10 {
                    a_c[(i, j)] = s * self.w[(i, j)];
                }
            }
            *b_c = self.b;
            self.f(x, u)
        }
    }

    #[test]
    fn exact_sensitivities_of_a_ten_state_model_match_central_differences() {
        let w = SMatrix::<f64, 10, 10>::from_fn(|i, j| ((i * 7 + j * 3) % 11) as f64 / 5.0 - 1.0);
        let b = SMatrix::<f64, 10, 3>::from_fn(|i, j| ((i + 2 * j) % 5) as f64 / 4.0 - 0.5);
        let x = SVector::<f64, 10>::from_fn(|i, _| (i as f64 * 0.37).sin());
        let u = SVector::<f64, 3>::new(0.3, -0.7, 1.1);
        for (scheme, substeps) in [(Scheme::Rk4, 1), (Scheme::Rk4, 2), (Scheme::Euler, 3)] {
            let d = Integrated::new(
                Tanh10 { w, b },
                IntegratorSettings {
                    scheme,
                    substeps,
                    dt: 0.05,
                    sensitivity: Sensitivity::Exact,
                },
            )
            .unwrap();
            let mut a = SMatrix::zeros();
            let mut bm = SMatrix::zeros();
            d.step_with_sensitivities(0, &x, &u, &mut a, &mut bm);
            let eps = 1e-6;
            for j in 0..10 {
                let mut e = SVector::<f64, 10>::zeros();
                e[j] = eps;
                let col = (d.step(0, &(x + e), &u) - d.step(0, &(x - e), &u)) / (2.0 * eps);
                assert!(
                    (a.column(j) - col).amax() < 1e-8,
                    "{scheme:?}/{substeps}: A column {j}"
                );
            }
            for j in 0..3 {
                let mut e = SVector::<f64, 3>::zeros();
                e[j] = eps;
                let col = (d.step(0, &x, &(u + e)) - d.step(0, &x, &(u - e))) / (2.0 * eps);
                assert!(
                    (bm.column(j) - col).amax() < 1e-8,
                    "{scheme:?}/{substeps}: B column {j}"
                );
            }
        }
    }

    /// The in-place RK4 sensitivity recursion gives bit for bit the operator form
    /// Phi + (k1 + (k2 + k3) 2 + k4) h/6 with stage points Phi + c h k (same products).
    #[test]
    fn in_place_rk4_sensitivities_equal_the_operator_form_bit_for_bit() {
        let w = SMatrix::<f64, 10, 10>::from_fn(|i, j| ((i * 7 + j * 3) % 11) as f64 / 5.0 - 1.0);
        let b = SMatrix::<f64, 10, 3>::from_fn(|i, j| ((i + 2 * j) % 5) as f64 / 4.0 - 0.5);
        let m = Tanh10 { w, b };
        let x0 = SVector::<f64, 10>::from_fn(|i, _| (i as f64 * 0.37).sin());
        let u = SVector::<f64, 3>::new(0.3, -0.7, 1.1);
        let (dt, substeps) = (0.05, 3);
        let d = Integrated::new(
            Tanh10 { w, b },
            IntegratorSettings {
                scheme: Scheme::Rk4,
                substeps,
                dt,
                sensitivity: Sensitivity::Exact,
            },
        )
        .unwrap();
        let (mut a, mut bm) = (SMatrix::zeros(), SMatrix::zeros());
        let xn = d.step_with_sensitivities(0, &x0, &u, &mut a, &mut bm);

        let h = dt / substeps as f64;
        let (mut px, mut pu) = (
            SMatrix::<f64, 10, 10>::identity(),
            SMatrix::<f64, 10, 3>::zeros(),
        );
        let mut x = x0;
        let (mut ac, mut bc) = (SMatrix::zeros(), SMatrix::zeros());
        for i in 0..substeps {
            let k1 = m.f_jac(&x, &u, &mut ac, &mut bc);
            let (k1x, k1u) = if i == 0 {
                (ac, bc)
            } else {
                (prod_x(&ac, &px), prod_u(&ac, &pu, &bc))
            };
            let k2 = m.f_jac(&(x + k1 * (0.5 * h)), &u, &mut ac, &mut bc);
            let k2x = prod_x(&ac, &(px + k1x * (0.5 * h)));
            let k2u = prod_u(&ac, &(pu + k1u * (0.5 * h)), &bc);
            let k3 = m.f_jac(&(x + k2 * (0.5 * h)), &u, &mut ac, &mut bc);
            let k3x = prod_x(&ac, &(px + k2x * (0.5 * h)));
            let k3u = prod_u(&ac, &(pu + k2u * (0.5 * h)), &bc);
            let k4 = m.f_jac(&(x + k3 * h), &u, &mut ac, &mut bc);
            let k4x = prod_x(&ac, &(px + k3x * h));
            let k4u = prod_u(&ac, &(pu + k3u * h), &bc);
            let wt = h / 6.0;
            px += (k1x + (k2x + k3x) * 2.0 + k4x) * wt;
            pu += (k1u + (k2u + k3u) * 2.0 + k4u) * wt;
            x += (k1 + (k2 + k3) * 2.0 + k4) * wt;
        }
        assert_eq!(xn, x);
        assert_eq!(a, px);
        assert_eq!(bm, pu);
    }

    /// Exact sensitivities come out of the step (bit for bit `step` and `step_with_sensitivities`),
    /// and the lanes' steps are the one-by-one steps.
    #[test]
    fn exact_steps_yield_their_sensitivities_bit_for_bit() {
        let w = SMatrix::<f64, 10, 10>::from_fn(|i, j| ((i * 7 + j * 3) % 11) as f64 / 5.0 - 1.0);
        let b = SMatrix::<f64, 10, 3>::from_fn(|i, j| ((i + 2 * j) % 5) as f64 / 4.0 - 0.5);
        let xs: Vec<SVector<f64, 10>> = (0..5)
            .map(|k| SVector::from_fn(|i, _| (i as f64 * 0.37 + k as f64).sin()))
            .collect();
        let us: Vec<SVector<f64, 3>> = (0..5)
            .map(|k| SVector::from_fn(|i, _| 0.3 * (i + k) as f64 - 0.7))
            .collect();
        for (scheme, substeps) in [(Scheme::Rk4, 3), (Scheme::Euler, 2)] {
            let settings = IntegratorSettings {
                scheme,
                substeps,
                dt: 0.05,
                sensitivity: Sensitivity::Exact,
            };
            let d = Integrated::new(Tanh10 { w, b }, settings).unwrap();
            assert!(d.step_yields_sensitivities() && d.yielded_sensitivities_cost_more());
            let mut one = Vec::new();
            for (x, u) in xs.iter().zip(&us) {
                let (mut a, mut bm) = (SMatrix::zeros(), SMatrix::zeros());
                let (next, factored) = d.step_factored(0, x, u, &mut a, &mut bm);
                let (mut a2, mut b2) = (SMatrix::zeros(), SMatrix::zeros());
                let next2 = d.step_with_sensitivities(0, x, u, &mut a2, &mut b2);
                assert!(!factored);
                assert_eq!((next, a, bm), (next2, a2, b2));
                assert_eq!(next, d.step(0, x, u));
                one.push((next, a, bm));
            }
            let (mut a, mut bm) = ([SMatrix::zeros(); 5], [SMatrix::zeros(); 5]);
            let mut out = [(SVector::zeros(), true); 5];
            let (xr, ur): (Vec<_>, Vec<_>) = xs.iter().zip(&us).unzip();
            d.step_factored_lanes(
                &[0; 5],
                &xr,
                &ur,
                &mut a.each_mut(),
                &mut bm.each_mut(),
                &mut out,
            );
            for (i, (next, a1, b1)) in one.iter().enumerate() {
                assert_eq!(
                    (out[i], a[i], bm[i]),
                    ((*next, false), *a1, *b1),
                    "lane {i}"
                );
            }
        }
    }

    #[test]
    fn forward_euler_approximation_is_identity_plus_dt_times_continuous_jacobian() {
        let x = SVector::<f64, 2>::new(0.7, -1.3);
        let u = SVector::<f64, 2>::new(0.4, 2.0);
        let dt = 0.05;
        let d = Integrated::new(
            Pendulum,
            IntegratorSettings {
                scheme: Scheme::Rk4,
                substeps: 4,
                dt,
                sensitivity: Sensitivity::ForwardEulerApprox,
            },
        )
        .unwrap();
        let mut a = SMatrix::zeros();
        let mut b = SMatrix::zeros();
        d.step_with_sensitivities(0, &x, &u, &mut a, &mut b);
        // Hand-evaluated A_c, B_c of the pendulum at (x, u).
        let a_c = SMatrix::<f64, 2, 2>::new(0.0, 1.0, -9.81 * 0.7f64.cos() + 0.8, -0.3);
        let b_c = SMatrix::<f64, 2, 2>::new(0.0, 0.0, 1.0 + 2.0 * 0.7, 0.4 * 0.7);
        assert!((a - (SMatrix::identity() + a_c * dt)).amax() < 1e-15);
        assert!((b - b_c * dt).amax() < 1e-15);
    }

    #[test]
    fn backward_euler_approximation_solves_identity_minus_dt_times_continuous_jacobian() {
        let x = SVector::<f64, 2>::new(0.7, -1.3);
        let u = SVector::<f64, 2>::new(0.4, 2.0);
        let dt = 0.05;
        let d = Integrated::new(
            Pendulum,
            IntegratorSettings {
                scheme: Scheme::Rk4,
                substeps: 4,
                dt,
                sensitivity: Sensitivity::BackwardEulerApprox,
            },
        )
        .unwrap();
        let mut a = SMatrix::zeros();
        let mut b = SMatrix::zeros();
        let xn = d.step_with_sensitivities(0, &x, &u, &mut a, &mut b);
        assert_eq!(xn, d.step(0, &x, &u));
        let a_c = SMatrix::<f64, 2, 2>::new(0.0, 1.0, -9.81 * 0.7f64.cos() + 0.8, -0.3);
        let b_c = SMatrix::<f64, 2, 2>::new(0.0, 0.0, 1.0 + 2.0 * 0.7, 0.4 * 0.7);
        let lhs = SMatrix::<f64, 2, 2>::identity() - a_c * dt;
        assert!((lhs * a - SMatrix::<f64, 2, 2>::identity()).amax() < 1e-14);
        assert!((lhs * b - b_c * dt).amax() < 1e-14);
    }

    /// A 10x10 matrix with a zero diagonal (a row interchange at the first pivot and more after) and
    /// a dominant superdiagonal, and 3 right-hand sides.
    fn pivoting_system() -> (SMatrix<f64, 10, 10>, SMatrix<f64, 10, 3>) {
        let m = SMatrix::<f64, 10, 10>::from_fn(|i, j| {
            if i == j {
                0.0
            } else {
                ((i * 7 + j * 3) % 11) as f64 / 5.0 - 1.0
                    + if (i + 1) % 10 == j { 4.0 } else { 0.0 }
            }
        });
        let rhs = SMatrix::<f64, 10, 3>::from_fn(|i, j| ((i + 2 * j) % 5) as f64 - 2.0);
        (m, rhs)
    }

    #[test]
    fn gauss_jordan_inverts_and_solves_with_row_interchanges() {
        let (m, rhs) = pivoting_system();
        // nalgebra's LU-based inverse as the independent reference.
        let inv = m.try_inverse().expect("regular test matrix");
        type Variant = fn(&mut [[f64; 10]; 10], &mut [[f64; 10]; 3]) -> bool;
        let solve = |f: Variant| {
            let (mut a, mut b) = (m, rhs);
            assert!(f(&mut a.data.0, &mut b.data.0));
            (a, b)
        };
        let dispatched = |a: &mut [[f64; 10]; 10], b: &mut [[f64; 10]; 3]| {
            let (mut am, mut bm) = (
                SMatrix::from_data(nalgebra::ArrayStorage(*a)),
                SMatrix::from_data(nalgebra::ArrayStorage(*b)),
            );
            let ok = gauss_jordan(&mut am, &mut bm, 0, None);
            (*a, *b) = (am.data.0, bm.data.0);
            ok
        };
        for (name, (a, b)) in [
            (
                "baseline",
                solve(|a, b| gauss_jordan_baseline(a, b, 0, None)),
            ),
            ("detected", solve(dispatched)),
        ] {
            assert!(
                (a - inv).amax() < 1e-12 * inv.amax(),
                "{name}: inverse {a} vs {inv}"
            );
            assert!((m * b - rhs).amax() < 1e-12, "{name}: m x = rhs");
        }
    }

    /// Gauss-Jordan one pivot at a time, the order [`gauss_jordan_block`] reproduces with
    /// `threshold` = [`PIVOT_THRESHOLD`], the first `lead` pivots among the first `lead` rows: the
    /// diagonal is the pivot unless it is below `threshold` times the column's largest entry (0: no
    /// row ever moves; 1: plain partial pivoting).
    fn one_pivot_at_a_time<const NX: usize, const NU: usize, const FMA: bool>(
        m: &mut [[f64; NX]; NX],
        rhs: &mut [[f64; NX]; NU],
        lead: usize,
        threshold: f64,
    ) -> bool {
        let tiny =
            NX as f64 * f64::EPSILON * m.iter().flatten().fold(0.0f64, |s, v| s.max(v.abs()));
        let mut perm = [0usize; NX];
        for k in 0..NX {
            let end = if k < lead { lead } else { NX };
            let (mut p, mut best) = (k, m[k][k].abs());
            for (i, v) in m[k].iter().enumerate().take(end).skip(k + 1) {
                if v.abs() > best {
                    (p, best) = (i, v.abs());
                }
            }
            if m[k][k].abs() >= threshold * best {
                p = k;
            }
            perm[k] = p;
            m.iter_mut().for_each(|c| c.swap(k, p));
            rhs.iter_mut().for_each(|c| c.swap(k, p));
            let pivot = m[k][k];
            if !(pivot.is_finite() && pivot.abs() > tiny) {
                return false;
            }
            let inv = 1.0 / pivot;
            let mut f = m[k];
            f[k] = 0.0;
            let others = m
                .iter_mut()
                .enumerate()
                .filter(|(j, _)| *j != k)
                .map(|(_, c)| c);
            for col in others.chain(rhs.iter_mut()) {
                let t = col[k] * inv;
                for i in 0..NX {
                    col[i] = madd::<FMA>(-f[i], t, col[i]);
                }
                col[k] = t;
            }
            for (c, fi) in m[k].iter_mut().zip(&f) {
                *c = -fi * inv;
            }
            m[k][k] = inv;
        }
        for k in (0..NX).rev() {
            m.swap(k, perm[k]);
        }
        true
    }

    /// The bits of every entry, with -0 read as +0: skipping a column whose factors are all zero
    /// leaves a -0 that adding the zero products would have made +0.
    fn bits<const R: usize, const C: usize>(m: &[[f64; R]; C]) -> Vec<u64> {
        m.iter().flatten().map(|v| (v + 0.0).to_bits()).collect()
    }

    #[test]
    fn blocked_gauss_jordan_equals_one_pivot_at_a_time_bit_for_bit() {
        // 37 states: nine blocks of four and a last pivot alone; rows interchanged at most pivots
        // (a weak diagonal against a strong band below it).
        let m = SMatrix::<f64, 37, 37>::from_fn(|i, j| {
            let w = ((i * 13 + j * 29) % 17) as f64 / 8.0 - 1.0;
            match i as isize - j as isize {
                0 => 0.1 * w,
                1..=3 => 5.0 + w,
                _ => w,
            }
        });
        let rhs = SMatrix::<f64, 37, 5>::from_fn(|i, j| ((i + 3 * j) % 7) as f64 - 3.0);
        for (fma, lead) in [(false, 0), (true, 0), (false, 11), (true, 11)] {
            let (mut a, mut b) = (m.data.0, rhs.data.0);
            let (mut a_ref, mut b_ref) = (m.data.0, rhs.data.0);
            if fma {
                let largest = largest_abs::<32>(a.as_flattened());
                assert!(gauss_jordan_body::<37, 5, true>(
                    &mut a, &mut b, lead, 37, largest
                ));
                assert!(one_pivot_at_a_time::<37, 5, true>(
                    &mut a_ref,
                    &mut b_ref,
                    lead,
                    PIVOT_THRESHOLD
                ));
            } else {
                let largest = largest_abs::<32>(a.as_flattened());
                assert!(gauss_jordan_body::<37, 5, false>(
                    &mut a, &mut b, lead, 37, largest
                ));
                assert!(one_pivot_at_a_time::<37, 5, false>(
                    &mut a_ref,
                    &mut b_ref,
                    lead,
                    PIVOT_THRESHOLD
                ));
            }
            assert_eq!(
                (bits(&a), bits(&b)),
                (bits(&a_ref), bits(&b_ref)),
                "fma {fma}, lead {lead}"
            );
            // And it is the inverse.
            let inv = SMatrix::<f64, 37, 37>::from_data(nalgebra::ArrayStorage(a));
            assert!((m * inv - SMatrix::<f64, 37, 37>::identity()).amax() < 1e-10);
        }
    }

    #[test]
    fn a_diagonal_within_the_pivot_threshold_stays_the_pivot() {
        // 2 x 2 blocks whose first column's diagonal entry is about two thirds of the one below it,
        // and a small coupling: plain partial pivoting moves a row at every other pivot, the
        // threshold none.
        let m = SMatrix::<f64, 20, 20>::from_fn(|i, j| {
            let w = ((i * 13 + j * 29) % 17) as f64 / 8.0 - 1.0;
            if i == j {
                1.0 + 0.05 * w
            } else if i == j + 1 && j % 2 == 0 {
                1.5 + 0.05 * w
            } else {
                0.01 * w
            }
        });
        let rhs = SMatrix::<f64, 20, 2>::from_fn(|i, j| ((i + 3 * j) % 7) as f64 - 3.0);
        let reference = |threshold: f64| {
            let (mut a, mut b) = (m.data.0, rhs.data.0);
            assert!(one_pivot_at_a_time::<20, 2, true>(
                &mut a, &mut b, 0, threshold
            ));
            (bits(&a), bits(&b))
        };
        let (mut a, mut b) = (m.data.0, rhs.data.0);
        let largest = largest_abs::<32>(a.as_flattened());
        assert!(gauss_jordan_body::<20, 2, true>(
            &mut a, &mut b, 0, 20, largest
        ));
        assert_eq!((bits(&a), bits(&b)), reference(0.0), "no row moved");
        assert_ne!(
            reference(0.0),
            reference(1.0),
            "partial pivoting would move rows"
        );
        let inv = SMatrix::<f64, 20, 20>::from_data(nalgebra::ArrayStorage(a));
        assert!((m * inv - SMatrix::<f64, 20, 20>::identity()).amax() < 1e-12);
        let x = SMatrix::<f64, 20, 2>::from_data(nalgebra::ArrayStorage(b));
        assert!((m * x - rhs).amax() < 1e-12);
    }

    /// A mechanical model's I - dt A_c, x = (q, v) with 8 positions: q' = v + a little coupling, so the
    /// position rows are sparse, and stiff accelerations whose columns dwarf the position pivots.
    fn mechanical_system() -> (SMatrix<f64, 16, 16>, SMatrix<f64, 16, 4>) {
        let dt = 4e-3;
        let a_c = SMatrix::<f64, 16, 16>::from_fn(|i, j| {
            let w = ((i * 7 + j * 11) % 13) as f64 / 6.0 - 1.0;
            match (i < 8, j < 8) {
                (true, true) => {
                    if i % 3 == 0 && j == 2 {
                        0.5 * w
                    } else {
                        0.0
                    }
                }
                (true, false) => {
                    if j == i + 8 {
                        1.0
                    } else {
                        0.0
                    }
                }
                (false, true) => 4e4 * w,
                (false, false) => 300.0 * w,
            }
        });
        let b_c = SMatrix::<f64, 16, 4>::from_fn(|i, j| {
            if i < 8 {
                0.0
            } else {
                ((i + j) % 5) as f64 - 2.0
            }
        });
        (SMatrix::identity() - a_c * dt, b_c * dt)
    }

    #[test]
    fn the_shifted_elimination_is_that_of_i_minus_h_a_formed_with_nalgebra_bit_for_bit() {
        let (m, rhs) = mechanical_system();
        let h = 4e-3;
        // An A_c to shift: m read as one, so that I - h A_c has the same structure.
        for lead in [0, 8] {
            let (mut a, mut b) = (m, rhs);
            let mut shifted = -a * h;
            for i in 0..16 {
                shifted[(i, i)] += 1.0;
            }
            let mut b_ref = b;
            assert!(gauss_jordan(&mut shifted, &mut b_ref, lead, None));
            assert!(gauss_jordan(&mut a, &mut b, lead, Some(h)));
            assert_eq!(
                (bits(&a.data.0), bits(&b.data.0)),
                (bits(&shifted.data.0), bits(&b_ref.data.0)),
                "lead {lead}"
            );
        }
    }

    #[test]
    fn position_rows_first_solve_a_mechanical_system_as_accurately_as_full_pivoting() {
        let (e, rhs) = mechanical_system();
        let residual = |lead| {
            let (mut a, mut b) = (e, rhs);
            assert!(gauss_jordan(&mut a, &mut b, lead, None));
            let i = SMatrix::<f64, 16, 16>::identity();
            ((e * a - i).amax(), (e * b - rhs).amax(), a, b)
        };
        let (ra, rb, a, b) = residual(8);
        let (ra_full, rb_full, a_full, b_full) = residual(0);
        assert!(ra < 1e-12 && rb < 1e-12, "residuals {ra:e} {rb:e}");
        assert!(ra_full < 1e-12 && rb_full < 1e-12);
        assert!((a - a_full).amax() < 1e-12 * a_full.amax());
        assert!((b - b_full).amax() < 1e-12 * b_full.amax());
    }

    /// A linear mechanical model with rate rows: x = (q_b (2), q_j (6), v_b (2), v_j (6)), q_j' =
    /// v_j exactly, the base's rates mixing its velocities and depending on q_b, stiff velocity
    /// rows (as HyQ's contacts).
    fn rated_a_c() -> SMatrix<f64, 16, 16> {
        SMatrix::from_fn(|i, j| {
            let w = ((i * 7 + j * 11) % 13) as f64 / 6.0 - 1.0;
            match (i, j) {
                (0..2, 0..8) => (i == 0 && j == 1) as u8 as f64 * 0.5 * w,
                (0..2, _) => w,
                (2..8, _) => (j == i + 8) as u8 as f64,
                (_, 0..8) => 4e4 * w,
                _ => 300.0 * w,
            }
        })
    }

    /// [`rated_a_c`]'s model, declaring its rate rows when `RATED`.
    struct Rated16<const RATED: bool>;

    impl<const RATED: bool> ContinuousModel<16, 4> for Rated16<RATED> {
        fn f(&self, x: &SVector<f64, 16>, u: &SVector<f64, 4>) -> SVector<f64, 16> {
            rated_a_c() * x + mechanical_system().1 * u
        }
        fn f_jac(
            &self,
            x: &SVector<f64, 16>,
            u: &SVector<f64, 4>,
            a_c: &mut SMatrix<f64, 16, 16>,
            b_c: &mut SMatrix<f64, 16, 4>,
        ) -> SVector<f64, 16> {
            (*a_c, *b_c) = (rated_a_c(), mechanical_system().1);
            self.f(x, u)
        }
        fn positions(&self) -> usize {
            8
        }
        const RATE_ROWS: RateRows = if RATED {
            RateRows {
                first: 2,
                count: 6,
                source: 10,
            }
        } else {
            RateRows::NONE
        };
    }

    #[test]
    fn rate_rows_declare_what_they_must_and_are_tested_on_every_a_c() {
        let r = Rated16::<true>::RATE_ROWS;
        assert!(r.fits(16) && !r.fits(15) && RateRows::NONE.fits(0));
        let overlapping = RateRows { source: 7, ..r };
        assert!(!overlapping.fits(16));
        let mut a_c = rated_a_c();
        assert!(r.hold(&a_c) && !overlapping.hold(&a_c));
        a_c[(5, 0)] = 1e-300;
        assert!(!r.hold(&a_c));
        a_c[(5, 0)] = 0.0;
        a_c[(5, 13)] = 1.0 + f64::EPSILON;
        assert!(!r.hold(&a_c));
    }

    #[test]
    fn the_rate_rows_schur_complement_gives_the_full_eliminations_inverse_and_solutions() {
        let h = 4e-3;
        let g = mechanical_system().1 * 0.7 + SMatrix::<f64, 16, 4>::repeat(0.1);
        let shifted = SMatrix::<f64, 16, 16>::identity() - rated_a_c() * h;
        for lead in [0, 3, 8] {
            let (mut a, mut b) = (rated_a_c(), g);
            assert!(shifted_inverse::<Rated16<true>, 16, 4, 4>(
                &mut a, &mut b, lead, h
            ));
            let (mut a_full, mut b_full) = (rated_a_c(), g);
            assert!(shifted_inverse::<Rated16<false>, 16, 4, 4>(
                &mut a_full,
                &mut b_full,
                lead,
                h
            ));
            let residual = (shifted * a - SMatrix::<f64, 16, 16>::identity()).amax();
            assert!(residual < 1e-12, "lead {lead}: residual {residual:e}");
            assert!((shifted * b - g).amax() < 1e-12 * g.amax(), "lead {lead}");
            assert!((a - a_full).amax() < 1e-12 * a_full.amax(), "lead {lead}");
            assert!((b - b_full).amax() < 1e-12 * b_full.amax(), "lead {lead}");
            // One right-hand side and none: the same inverse bit for bit (pivots depend on the
            // matrix alone).
            let (mut a1, mut f) = (rated_a_c(), g.column(2).into_owned());
            assert!(shifted_inverse::<Rated16<true>, 16, 4, 1>(
                &mut a1, &mut f, lead, h
            ));
            let (mut a0, mut none) = (rated_a_c(), SMatrix::<f64, 16, 0>::zeros());
            assert!(shifted_inverse::<Rated16<true>, 16, 4, 0>(
                &mut a0, &mut none, lead, h
            ));
            assert_eq!(bits(&a1.data.0), bits(&a.data.0));
            assert_eq!(bits(&a0.data.0), bits(&a.data.0));
            assert_eq!(bits(&f.data.0), bits(&[b.column(2).into_owned().data.0[0]]));
        }
    }

    #[test]
    fn a_declared_rate_row_that_does_not_hold_takes_the_full_elimination() {
        let h = 4e-3;
        // In a rate row's column, in another state's and in the unit entry's.
        for (i, j, v) in [(4, 3, 0.25), (4, 0, 1e-300), (4, 12, 0.5)] {
            let mut a_c = rated_a_c();
            a_c[(i, j)] = v;
            let (mut a, mut b) = (a_c, mechanical_system().1);
            assert!(shifted_inverse::<Rated16<true>, 16, 4, 4>(
                &mut a, &mut b, 8, h
            ));
            let (mut a_full, mut b_full) = (a_c, mechanical_system().1);
            assert!(gauss_jordan(&mut a_full, &mut b_full, 8, Some(h)));
            assert_eq!(bits(&a.data.0), bits(&a_full.data.0), "({i}, {j})");
            assert_eq!(bits(&b.data.0), bits(&b_full.data.0), "({i}, {j})");
        }
    }

    #[test]
    fn a_singular_reduced_system_fails_and_leaves_its_inputs_untouched() {
        // Velocity row 9 := row 8 of I - h A_c (their A_c rows equal, the diagonal's 1 excepted).
        let h = 4e-3;
        let mut a_c = rated_a_c();
        for j in 0..16 {
            a_c[(9, j)] = a_c[(8, j)];
        }
        a_c[(9, 8)] -= 1.0 / h;
        a_c[(9, 9)] += 1.0 / h;
        let b = mechanical_system().1;
        for lead in [0, 8] {
            let (mut a, mut bb) = (a_c, b);
            assert!(!shifted_inverse::<Rated16<true>, 16, 4, 4>(
                &mut a, &mut bb, lead, h
            ));
            assert_eq!(
                (bits(&a.data.0), bits(&bb.data.0)),
                (bits(&a_c.data.0), bits(&b.data.0))
            );
            let (mut a, mut bb) = (a_c, b);
            assert!(!gauss_jordan(&mut a, &mut bb, lead, Some(h)), "lead {lead}");
        }
    }

    /// A leading block that is singular while the whole matrix is not: the restricted elimination
    /// fails, which the integrator answers with unrestricted pivoting.
    #[test]
    fn a_singular_leading_block_fails_the_restricted_elimination_only() {
        let (mut e, rhs) = mechanical_system();
        e[(0, 0)] = 0.0;
        e[(0, 2)] = 0.0;
        let (mut a, mut b) = (e, rhs);
        assert!(!gauss_jordan(&mut a, &mut b, 8, None));
        let (mut a, mut b) = (e, rhs);
        assert!(gauss_jordan(&mut a, &mut b, 0, None));
        let r = (e * a - SMatrix::<f64, 16, 16>::identity()).amax();
        assert!(r < 1e-14 * e.amax() * a.amax(), "residual {r:e}");
    }

    #[test]
    fn gauss_jordan_reports_singular_and_non_finite_matrices() {
        let (mut m, rhs) = pivoting_system();
        // Row 3 = row 1 + row 2: singular.
        for j in 0..10 {
            m[(3, j)] = m[(1, j)] + m[(2, j)];
        }
        let (mut a, mut b) = (m, rhs);
        assert!(!gauss_jordan(&mut a, &mut b, 0, None));
        let (mut a, mut b) = (pivoting_system().0, rhs);
        a[(4, 4)] = f64::NAN;
        assert!(!gauss_jordan(&mut a, &mut b, 0, None));
    }

    #[test]
    fn backward_euler_approximation_of_a_ten_state_model_inverts_identity_minus_dt_a_c() {
        let w = SMatrix::<f64, 10, 10>::from_fn(|i, j| ((i * 7 + j * 3) % 11) as f64 / 5.0 - 1.0);
        let bc = SMatrix::<f64, 10, 3>::from_fn(|i, j| ((i + 2 * j) % 5) as f64 / 4.0 - 0.5);
        let m = Tanh10 { w, b: bc };
        let x = SVector::<f64, 10>::from_fn(|i, _| (i as f64 * 0.37).sin());
        let u = SVector::<f64, 3>::new(0.3, -0.7, 1.1);
        // dt large enough that I - dt A_c is far from the identity.
        let dt = 0.8;
        let (mut a_c, mut b_c) = (SMatrix::zeros(), SMatrix::zeros());
        m.f_jac(&x, &u, &mut a_c, &mut b_c);
        let d = Integrated::new(
            m,
            IntegratorSettings {
                scheme: Scheme::Rk4,
                substeps: 2,
                dt,
                sensitivity: Sensitivity::BackwardEulerApprox,
            },
        )
        .unwrap();
        let (mut a, mut b) = (SMatrix::zeros(), SMatrix::zeros());
        let xn = d.step_with_sensitivities(0, &x, &u, &mut a, &mut b);
        assert_eq!(xn, d.step(0, &x, &u));
        let lhs = SMatrix::<f64, 10, 10>::identity() - a_c * dt;
        assert!((lhs * a - SMatrix::<f64, 10, 10>::identity()).amax() < 1e-13);
        assert!((lhs * b - b_c * dt).amax() < 1e-13);
        // `sensitivities` gives the same matrices without the state.
        let (mut a2, mut b2) = (SMatrix::zeros(), SMatrix::zeros());
        d.sensitivities(0, &x, &u, &mut a2, &mut b2);
        assert_eq!((a2, b2), (a, b));
        // The factored form: the same A (bit for bit: the right-hand sides never feed back into
        // the pivots), and G = dt B_c with A G = B.
        let (mut a3, mut g) = (SMatrix::zeros(), SMatrix::zeros());
        assert!(d.sensitivities_factored(0, &x, &u, &mut a3, &mut g));
        assert_eq!(a3, a);
        assert_eq!(g, b_c * dt);
        assert!((a3 * g - b).amax() < 1e-13 * b.amax());
        // The other sensitivities are not factored: B as `sensitivities` gives it.
        for sensitivity in [Sensitivity::Exact, Sensitivity::ForwardEulerApprox] {
            let e = Integrated::new(
                d.model.clone(),
                IntegratorSettings {
                    sensitivity,
                    ..d.settings
                },
            )
            .unwrap();
            let (mut a4, mut b4) = (SMatrix::zeros(), SMatrix::zeros());
            let (mut a5, mut b5) = (SMatrix::zeros(), SMatrix::zeros());
            assert!(!e.sensitivities_factored(0, &x, &u, &mut a4, &mut b4));
            e.sensitivities(0, &x, &u, &mut a5, &mut b5);
            assert_eq!((a4, b4), (a5, b5));
        }
    }

    /// x = (q0, q1, v0, v1) with q0' = v0 (1 + q0): the leading block of I - dt A_c, 1 - dt v0 on
    /// its diagonal, is singular at v0 = 1 / dt while the whole matrix is not.
    #[derive(Debug, Clone)]
    struct Mech4;

    impl ContinuousModel<4, 1> for Mech4 {
        fn f(&self, x: &SVector<f64, 4>, u: &SVector<f64, 1>) -> SVector<f64, 4> {
            SVector::<f64, 4>::new(
                x[2] * (1.0 + x[0]),
                x[3],
                -x[0].sin() - 0.2 * x[2] + u[0],
                -x[1] + 0.3 * x[2] * x[3] + u[0] * x[0],
            )
        }

        fn f_jac(
            &self,
            x: &SVector<f64, 4>,
            u: &SVector<f64, 1>,
            a_c: &mut SMatrix<f64, 4, 4>,
            b_c: &mut SMatrix<f64, 4, 1>,
        ) -> SVector<f64, 4> {
            #[rustfmt::skip]
            let rows = [
                x[2],        0.0,  1.0 + x[0], 0.0,
                0.0,         0.0,  0.0,        1.0,
                -x[0].cos(), 0.0,  -0.2,       0.0,
                u[0],        -1.0, 0.3 * x[3], 0.3 * x[2],
            ];
            *a_c = SMatrix::<f64, 4, 4>::from_row_slice(&rows);
            *b_c = SMatrix::<f64, 4, 1>::new(0.0, 0.0, 1.0, x[0]);
            self.f(x, u)
        }

        fn positions(&self) -> usize {
            2
        }
    }

    #[test]
    fn block_sensitivities_equal_stage_by_stage_ones_bit_for_bit() {
        let dt = 0.1;
        // Ordinary states, one where the position rows' block is singular (v0 = 1 / dt: the
        // retry with unrestricted pivoting), and one that is not finite (NaN A and G).
        let x: Vec<SVector<f64, 4>> = vec![
            SVector::<f64, 4>::new(0.3, -0.2, 0.5, 1.0),
            SVector::<f64, 4>::new(0.1, 0.4, 1.0 / dt, -0.3),
            SVector::<f64, 4>::new(-0.7, 0.0, -1.2, 0.8),
            SVector::<f64, 4>::new(f64::NAN, 0.0, 0.0, 0.0),
            SVector::<f64, 4>::new(1.1, 0.9, 0.2, -2.0),
        ];
        let u: Vec<SVector<f64, 1>> = (0..x.len())
            .map(|i| SVector::<f64, 1>::new(0.5 - 0.3 * i as f64))
            .collect();
        let restricted = |i: usize| {
            let d = Integrated::new(
                Mech4,
                IntegratorSettings {
                    scheme: Scheme::Euler,
                    substeps: 1,
                    dt,
                    sensitivity: Sensitivity::BackwardEulerApprox,
                },
            )
            .unwrap();
            let (mut a, mut b) = (SMatrix::zeros(), SMatrix::zeros());
            d.backward_euler(&x[i], &u[i], &mut a, &mut b, 2, true)
        };
        assert!(!restricted(1), "the leading block of state 1 is singular");
        assert!(restricted(0));
        let kinds = [
            (Sensitivity::BackwardEulerApprox, Scheme::Rk4),
            (Sensitivity::Exact, Scheme::Rk4),
            (Sensitivity::Exact, Scheme::Euler),
            (Sensitivity::ForwardEulerApprox, Scheme::Rk4),
        ];
        for (sensitivity, scheme) in kinds {
            let d = Integrated::new(
                Mech4,
                IntegratorSettings {
                    scheme,
                    substeps: 2,
                    dt,
                    sensitivity,
                },
            )
            .unwrap();
            let n = x.len();
            let (mut a, mut b) = (vec![SMatrix::zeros(); n], vec![SMatrix::zeros(); n]);
            let mut t = vec![false; n];
            d.sensitivities_factored_block(7, &x, &u, &mut a, &mut b, &mut t);
            for i in 0..n {
                let (mut ai, mut bi) = (SMatrix::zeros(), SMatrix::zeros());
                let ti = d.sensitivities_factored(7 + i, &x[i], &u[i], &mut ai, &mut bi);
                assert_eq!(t[i], ti, "{sensitivity:?} stage {i}");
                // Bit for bit, and NaN where it is NaN (its sign and payload are not specified:
                // LLVM may commute the operands of an addition).
                let bits = |m: &[f64]| {
                    let bits = |v: &f64| if v.is_nan() { u64::MAX } else { v.to_bits() };
                    m.iter().map(bits).collect::<Vec<_>>()
                };
                assert_eq!(
                    bits(a[i].as_slice()),
                    bits(ai.as_slice()),
                    "{sensitivity:?} A {i}"
                );
                assert_eq!(
                    bits(b[i].as_slice()),
                    bits(bi.as_slice()),
                    "{sensitivity:?} B {i}"
                );
            }
            assert!(a[1].iter().all(|v| v.is_finite()), "{sensitivity:?}");
            if sensitivity == Sensitivity::BackwardEulerApprox {
                assert!(a[3].iter().all(|v| v.is_nan()), "the non-finite state");
            }
        }
    }

    #[test]
    fn backward_euler_model_of_a_stiff_decay_is_stable_where_forward_euler_is_not() {
        // x' = -1000 x over dt = 10 ms: the true factor is exp(-10); forward Euler's linear model says
        // 1 - 10 = -9, backward Euler's 1 / 11.
        let settings = |sensitivity| IntegratorSettings {
            scheme: Scheme::Rk4,
            substeps: 40,
            dt: 0.01,
            sensitivity,
        };
        let factor = |sensitivity| {
            let d = Integrated::new(Linear1(-1000.0), settings(sensitivity)).unwrap();
            let (mut a, mut b) = (SMatrix::zeros(), SMatrix::zeros());
            d.step_with_sensitivities(
                0,
                &SVector::from([1.0]),
                &SVector::from([0.0]),
                &mut a,
                &mut b,
            );
            (a[0], b[0])
        };
        let (a_fwd, _) = factor(Sensitivity::ForwardEulerApprox);
        let (a_bwd, b_bwd) = factor(Sensitivity::BackwardEulerApprox);
        assert!((a_fwd + 9.0).abs() < 1e-12);
        assert!((a_bwd - 1.0 / 11.0).abs() < 1e-15);
        assert!((b_bwd - 0.01 / 11.0).abs() < 1e-15);
    }

    /// x' = lambda x + u: the exact flow over dt is exp(lambda dt) x + (exp(lambda dt) - 1)/lambda u.
    struct Linear1(f64);

    impl ContinuousModel<1, 1> for Linear1 {
        fn f(&self, x: &SVector<f64, 1>, u: &SVector<f64, 1>) -> SVector<f64, 1> {
            x * self.0 + u
        }
        fn f_jac(
            &self,
            x: &SVector<f64, 1>,
            u: &SVector<f64, 1>,
            a_c: &mut SMatrix<f64, 1, 1>,
            b_c: &mut SMatrix<f64, 1, 1>,
        ) -> SVector<f64, 1> {
            a_c[0] = self.0;
            b_c[0] = 1.0;
            self.f(x, u)
        }
    }

    #[test]
    fn rk4_is_fourth_order_and_euler_first_order_on_a_linear_flow() {
        let lambda: f64 = -2.0;
        let dt = 0.5;
        let exact = (lambda * dt).exp();
        let err = |scheme, substeps| {
            let d = Integrated::new(
                Linear1(lambda),
                IntegratorSettings {
                    scheme,
                    substeps,
                    dt,
                    sensitivity: Sensitivity::Exact,
                },
            )
            .unwrap();
            (d.step(0, &SVector::from([1.0]), &SVector::from([0.0]))[0] - exact).abs()
        };
        // Halving h divides the error by about 2^order.
        let rk4_ratio = err(Scheme::Rk4, 10) / err(Scheme::Rk4, 20);
        let euler_ratio = err(Scheme::Euler, 40) / err(Scheme::Euler, 80);
        assert!((rk4_ratio - 16.0).abs() < 1.0, "rk4 ratio {rk4_ratio}");
        assert!((euler_ratio - 2.0).abs() < 0.1, "euler ratio {euler_ratio}");
    }

    fn implicit(substeps: usize, dt: f64) -> IntegratorSettings {
        IntegratorSettings {
            scheme: Scheme::LinearImplicitEuler,
            substeps,
            dt,
            sensitivity: Sensitivity::BackwardEulerApprox,
        }
    }

    #[test]
    fn implicit_euler_is_stable_on_a_stiff_decay_and_first_order() {
        // x' = -1000 x + u over 10 ms in one step: (x + h u) / (1 + 1000 h), where forward Euler's
        // factor is 1 - 10.
        let d = Integrated::new(Linear1(-1000.0), implicit(1, 0.01)).unwrap();
        let y = d.step(0, &SVector::from([1.0]), &SVector::from([0.5]))[0];
        assert!((y - 1.005 / 11.0).abs() < 1e-15, "{y}");
        let lambda: f64 = -2.0;
        let exact = (lambda * 0.5).exp();
        let err = |substeps| {
            let d = Integrated::new(Linear1(lambda), implicit(substeps, 0.5)).unwrap();
            (d.step(0, &SVector::from([1.0]), &SVector::from([0.0]))[0] - exact).abs()
        };
        let ratio = err(40) / err(80);
        assert!((ratio - 2.0).abs() < 0.1, "ratio {ratio}");
    }

    #[test]
    fn implicit_euler_step_solves_its_linear_system() {
        let (x, u) = (SVector::from([0.3, -0.2, 0.9, 0.4]), SVector::from([0.7]));
        let h = 0.05;
        let d = Integrated::new(Mech4, implicit(2, 2.0 * h)).unwrap();
        let (mut a_c, mut b_c) = (SMatrix::zeros(), SMatrix::zeros());
        let mut y = x;
        for _ in 0..2 {
            let f = Mech4.f_jac(&y, &u, &mut a_c, &mut b_c);
            let m = SMatrix::<f64, 4, 4>::identity() - a_c * h;
            y += m.lu().solve(&f).unwrap() * h;
        }
        let got = d.step(0, &x, &u);
        assert!((got - y).amax() < 1e-14, "{got} against {y}");
    }

    #[test]
    fn one_implicit_step_yields_the_backward_euler_sensitivities_bit_for_bit() {
        let dt = 0.1;
        // An ordinary state, one whose position block is singular (v0 = 1 / dt: the retry), and
        // one that is not finite.
        let states = [
            [0.3, -0.2, 0.9, 0.4],
            [0.3, -0.2, 10.0, 0.4],
            [0.3, f64::NAN, 0.9, 0.4],
        ];
        let u = SVector::from([0.7]);
        let d = Integrated::new(Mech4, implicit(1, dt)).unwrap();
        assert!(d.step_yields_sensitivities());
        let bits = |m: &[f64]| m.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        for x in states.map(SVector::from) {
            let (mut a, mut g) = (SMatrix::zeros(), SMatrix::zeros());
            let (next, factored) = d.step_factored(0, &x, &u, &mut a, &mut g);
            let (mut a2, mut g2) = (SMatrix::zeros(), SMatrix::zeros());
            assert!(factored && d.sensitivities_factored(0, &x, &u, &mut a2, &mut g2));
            assert_eq!(bits(a.as_slice()), bits(a2.as_slice()), "A at {x}");
            assert_eq!(bits(g.as_slice()), bits(g2.as_slice()), "G at {x}");
            assert_eq!(
                bits(next.as_slice()),
                bits(d.step(0, &x, &u).as_slice()),
                "x+ at {x}"
            );
        }
        // Only one step per interval with these sensitivities is one computation.
        for (s, k) in [
            (Sensitivity::BackwardEulerApprox, 2),
            (Sensitivity::ForwardEulerApprox, 1),
        ] {
            let settings = IntegratorSettings {
                sensitivity: s,
                ..implicit(k, dt)
            };
            assert!(!Integrated::new(Mech4, settings)
                .unwrap()
                .step_yields_sensitivities());
        }
    }

    /// [`Mech4`] with its f_jac_scattered counted, to see the lockstep step take them.
    struct Mech4Lanes(std::sync::atomic::AtomicUsize);

    impl ContinuousModel<4, 1> for Mech4Lanes {
        fn f(&self, x: &SVector<f64, 4>, u: &SVector<f64, 1>) -> SVector<f64, 4> {
            Mech4.f(x, u)
        }
        fn f_jac(
            &self,
            x: &SVector<f64, 4>,
            u: &SVector<f64, 1>,
            a_c: &mut SMatrix<f64, 4, 4>,
            b_c: &mut SMatrix<f64, 4, 1>,
        ) -> SVector<f64, 4> {
            Mech4.f_jac(x, u, a_c, b_c)
        }
        fn positions(&self) -> usize {
            Mech4.positions()
        }
        fn f_jac_scattered(
            &self,
            x: &[&SVector<f64, 4>],
            u: &[&SVector<f64, 1>],
            xdot: &mut [&mut SVector<f64, 4>],
            a_c: &mut [&mut SMatrix<f64, 4, 4>],
            b_c: &mut [&mut SMatrix<f64, 4, 1>],
        ) {
            assert!(x.len() <= LOCKSTEP);
            self.0.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            Mech4.f_jac_scattered(x, u, xdot, a_c, b_c)
        }
    }

    #[test]
    fn lockstep_implicit_steps_are_the_one_by_one_steps_bit_for_bit() {
        let dt = 0.1;
        // Ordinary states, ones whose position block is singular (v0 = 1 / dt: the retry without
        // the restriction) and ones that are not finite (NaN), in lanes of every count up to 9.
        let state = |k: usize| {
            let s = k as f64;
            match k % 5 {
                2 => SVector::from([0.3, -0.2, 10.0, 0.4]),
                4 if k > 5 => SVector::from([0.3, f64::NAN, 0.9, 0.4]),
                _ => SVector::from([0.3 * s.sin(), -0.2, 0.9 - 0.1 * s, 0.4]),
            }
        };
        let d = Integrated::new(Mech4Lanes(0.into()), implicit(1, dt)).unwrap();
        let bits = |m: &[f64]| m.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        for len in 0..=9 {
            let x: Vec<_> = (0..len).map(state).collect();
            let u: Vec<_> = (0..len)
                .map(|k| SVector::from([0.7 - 0.1 * k as f64]))
                .collect();
            let n: Vec<usize> = (0..len).map(|k| 3 * k).collect();
            let mut a = vec![SMatrix::<f64, 4, 4>::zeros(); len];
            let mut g = vec![SMatrix::<f64, 4, 1>::zeros(); len];
            let mut out = vec![(SVector::zeros(), false); len];
            let (xr, ur): (Vec<_>, Vec<_>) = x.iter().zip(&u).unzip();
            let calls = d.model().0.swap(0, std::sync::atomic::Ordering::Relaxed);
            assert_eq!(calls, 0);
            d.step_factored_lanes(
                &n,
                &xr,
                &ur,
                &mut a.iter_mut().collect::<Vec<_>>(),
                &mut g.iter_mut().collect::<Vec<_>>(),
                &mut out,
            );
            let calls = d.model().0.swap(0, std::sync::atomic::Ordering::Relaxed);
            assert_eq!(
                calls,
                len.div_ceil(LOCKSTEP),
                "f_jac_scattered calls for {len} lanes"
            );
            for k in 0..len {
                let (mut ak, mut gk) = (SMatrix::zeros(), SMatrix::zeros());
                let (next, t) = d.step_factored(n[k], &x[k], &u[k], &mut ak, &mut gk);
                assert!(t && out[k].1);
                assert_eq!(
                    bits(out[k].0.as_slice()),
                    bits(next.as_slice()),
                    "x+ {k}/{len}"
                );
                assert_eq!(bits(a[k].as_slice()), bits(ak.as_slice()), "A {k}/{len}");
                assert_eq!(bits(g[k].as_slice()), bits(gk.as_slice()), "G {k}/{len}");
            }
        }
        // Without steps that yield the sensitivities, one step_factored per lane.
        let d = Integrated::new(Mech4Lanes(0.into()), implicit(2, dt)).unwrap();
        let (x, u) = (state(1), SVector::from([0.7]));
        let (mut a, mut g) = (SMatrix::zeros(), SMatrix::zeros());
        let mut out = [(SVector::zeros(), true)];
        d.step_factored_lanes(&[0], &[&x], &[&u], &mut [&mut a], &mut [&mut g], &mut out);
        let (mut ak, mut gk) = (SMatrix::zeros(), SMatrix::zeros());
        let (next, t) = d.step_factored(0, &x, &u, &mut ak, &mut gk);
        assert_eq!(out[0].1, t);
        assert_eq!(bits(out[0].0.as_slice()), bits(next.as_slice()));
        assert_eq!(bits(a.as_slice()), bits(ak.as_slice()));
        assert_eq!(d.model().0.load(std::sync::atomic::Ordering::Relaxed), 0);
    }

    #[test]
    fn bad_settings_are_errors() {
        let s = IntegratorSettings {
            sensitivity: Sensitivity::Exact,
            ..implicit(1, 0.1)
        };
        assert_eq!(
            Integrated::new(Pendulum, s).unwrap_err(),
            IntegratorError::ExactImplicitEuler
        );
        let s = IntegratorSettings::rk4(0.0);
        assert_eq!(
            Integrated::new(Pendulum, s).unwrap_err(),
            IntegratorError::InvalidDt(0.0)
        );
        let s = IntegratorSettings::rk4(f64::NAN);
        assert!(matches!(
            Integrated::new(Pendulum, s),
            Err(IntegratorError::InvalidDt(_))
        ));
        let s = IntegratorSettings {
            substeps: 0,
            ..IntegratorSettings::rk4(0.1)
        };
        assert_eq!(
            Integrated::new(Pendulum, s).unwrap_err(),
            IntegratorError::ZeroSubsteps
        );
    }
}
