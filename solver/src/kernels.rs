//! Fixed-size dense kernels for the Riccati backward sweep, and one whole sweep stage built on them.
//!
//! Why this module exists: nalgebra never sends statically sized products to its fast kernel
//! (`matrixmultiply`), and the default build targets baseline x86-64 (SSE2, no FMA), so a 36x36x36
//! `SMatrix` product runs at a few GFLOP/s. The kernels here are written once, generically over the
//! matrix sizes (const generics), as register-blocked loops on column-major storage that LLVM
//! vectorises, and are compiled three times: for AVX-512, for AVX2 + FMA and for the baseline. The
//! variant is chosen at run time from the CPU (`is_x86_feature_detected!`, cached by std), so the
//! speed does not depend on `-C target-cpu=native`. Everything is allocation-free and in safe Rust;
//! the only `unsafe` is calling a `#[target_feature]` function after checking that the CPU has the
//! feature, which is exactly that function's safety contract.
//!
//! Layout used throughout: an `SMatrix<f64, R, C>` stores `[[f64; R]; C]`, column after column
//! (`m.data.0[j][i]` is entry (i, j)), so a column is a contiguous array that the microkernel loads
//! as vectors, and products that would need a row of the left factor are done on an explicit
//! transpose (O(n^2) copy against the O(n^3) product).

use crate::cost::StageQuadratic;
use crate::lq::H_SHIFT_INITIAL;
use nalgebra::{SMatrix, SVector};

/// Whether a product overwrites its output or adds to it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Accum {
    /// C = product.
    Set,
    /// C += product.
    Add,
}

/// The instruction set a kernel call runs with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isa {
    /// Baseline of the build target (SSE2 on x86-64), no fused multiply-add.
    Baseline,
    /// AVX2 with FMA: 4 doubles per register, 16 registers.
    Avx2,
    /// AVX-512F (with AVX2, FMA): 8 doubles per register, 32 registers.
    Avx512,
}

impl Isa {
    /// The best instruction set this CPU offers among the compiled variants.
    pub fn detect() -> Isa {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Isa::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Isa::Avx2;
            }
        }
        Isa::Baseline
    }

    /// `self` if this CPU supports it, otherwise the best it does support (so a caller can ask for a
    /// variant, e.g. to compare them, without being able to run an instruction the CPU lacks).
    pub fn or_supported(self) -> Isa {
        let best = Isa::detect();
        match (self, best) {
            (Isa::Avx512, b) => b,
            (Isa::Avx2, Isa::Baseline) => Isa::Baseline,
            (s, _) => s,
        }
    }
}

/// a * b + acc, fused when the variant has FMA. Without FMA `mul_add` would be a libm call, so the
/// baseline uses the separate multiply and add.
#[inline(always)]
fn madd<const FMA: bool>(acc: f64, a: f64, b: f64) -> f64 {
    if FMA {
        a.mul_add(b, acc)
    } else {
        acc + a * b
    }
}

/// Read access to the right factor of a product: entry (k, j) of B (NN) or of Y^T (NT).
trait Right {
    fn at(&self, k: usize, j: usize) -> f64;
}

/// B stored as a K x N column-major matrix: (k, j) is `b[j][k]`.
struct Plain<'a, const K: usize, const N: usize>(&'a [[f64; K]; N]);
/// Y stored as an N x K column-major matrix, used as Y^T: (k, j) is `y[k][j]`.
struct Transposed<'a, const N: usize, const K: usize>(&'a [[f64; N]; K]);

impl<const K: usize, const N: usize> Right for Plain<'_, K, N> {
    #[inline(always)]
    fn at(&self, k: usize, j: usize) -> f64 {
        self.0[j][k]
    }
}
impl<const N: usize, const K: usize> Right for Transposed<'_, N, K> {
    #[inline(always)]
    fn at(&self, k: usize, j: usize) -> f64 {
        self.0[k][j]
    }
}

/// The register block: C[i0..i0+MR, j0..j0+NR] (+)= A[i0..i0+MR, :] * Bop[:, j0..j0+NR]. The MR x NR
/// accumulators stay in registers for the whole K loop; per k it loads MR contiguous entries of one
/// column of A (MR / width vector loads), broadcasts NR entries of B and issues MR * NR / width FMAs.
#[inline(always)]
fn block<
    const M: usize,
    const K: usize,
    const N: usize,
    const MR: usize,
    const NR: usize,
    const FMA: bool,
>(
    a: &[[f64; M]; K],
    b: &impl Right,
    c: &mut [[f64; M]; N],
    i0: usize,
    j0: usize,
    accum: Accum,
) {
    let mut acc = [[0.0f64; MR]; NR];
    for (p, col) in a.iter().enumerate() {
        let col: &[f64; MR] = col[i0..i0 + MR].try_into().unwrap();
        for (jj, accj) in acc.iter_mut().enumerate() {
            let bv = b.at(p, j0 + jj);
            for ii in 0..MR {
                accj[ii] = madd::<FMA>(accj[ii], col[ii], bv);
            }
        }
    }
    for (jj, accj) in acc.iter().enumerate() {
        let out: &mut [f64; MR] = (&mut c[j0 + jj][i0..i0 + MR]).try_into().unwrap();
        for ii in 0..MR {
            out[ii] = match accum {
                Accum::Set => accj[ii],
                Accum::Add => out[ii] + accj[ii],
            };
        }
    }
}

/// One block column: rows 0..rows (rows <= M) in blocks of MR, then tails of 16, 8, 4 and 1 rows.
/// The tails after the 16s run at most once each, written as `if` so that LLVM does not hoist the
/// broadcasts of B out of a loop and spill them.
#[inline(always)]
fn block_column<
    const M: usize,
    const K: usize,
    const N: usize,
    const MR: usize,
    const NR: usize,
    const FMA: bool,
>(
    a: &[[f64; M]; K],
    b: &impl Right,
    c: &mut [[f64; M]; N],
    j0: usize,
    rows: usize,
    accum: Accum,
) {
    let mut i0 = 0;
    while i0 + MR <= rows {
        block::<M, K, N, MR, NR, FMA>(a, b, c, i0, j0, accum);
        i0 += MR;
    }
    while i0 + 16 <= rows {
        block::<M, K, N, 16, NR, FMA>(a, b, c, i0, j0, accum);
        i0 += 16;
    }
    if i0 + 8 <= rows {
        block::<M, K, N, 8, NR, FMA>(a, b, c, i0, j0, accum);
        i0 += 8;
    }
    if i0 + 4 <= rows {
        block::<M, K, N, 4, NR, FMA>(a, b, c, i0, j0, accum);
        i0 += 4;
    }
    while i0 < rows {
        block::<M, K, N, 1, NR, FMA>(a, b, c, i0, j0, accum);
        i0 += 1;
    }
}

/// C (+)= A * Bop with the register block (MR, NR), over all of C or, with `upper`, over the row
/// panels of MR rows that reach the upper triangle (row panel <= column; the caller mirrors). With
/// the rows rounded up to whole panels the upper product runs entirely in the full-size block.
#[inline(always)]
fn product_blocked<
    const M: usize,
    const K: usize,
    const N: usize,
    const MR: usize,
    const NR: usize,
    const FMA: bool,
>(
    a: &[[f64; M]; K],
    b: &impl Right,
    c: &mut [[f64; M]; N],
    accum: Accum,
    upper: bool,
) {
    let rows = |last_col: usize| {
        if upper {
            M.min((last_col / MR + 1) * MR)
        } else {
            M
        }
    };
    let mut j0 = 0;
    while j0 + NR <= N {
        block_column::<M, K, N, MR, NR, FMA>(a, b, c, j0, rows(j0 + NR - 1), accum);
        j0 += NR;
    }
    if NR > 4 && j0 + 4 <= N {
        block_column::<M, K, N, MR, 4, FMA>(a, b, c, j0, rows(j0 + 3), accum);
        j0 += 4;
    }
    while j0 < N {
        block_column::<M, K, N, MR, 1, FMA>(a, b, c, j0, rows(j0), accum);
        j0 += 1;
    }
}

/// Chooses the register block for the variant (W doubles per vector register) and the shape. The
/// conditions are constants after monomorphisation, so only the chosen branch is kept.
///
/// - AVX-512 (W = 8, 32 registers): 24 x 4 (12 accumulators, 3 loads and 4 broadcasts per 12
///   FMAs); 12 x 8 (zmm + ymm per column, 16 accumulators) for 12-row multiples and for symmetric
///   products, whose 12-row panels leave 6 of 9 blocks at 36 x 36. Blocks with more than about 100
///   accumulator entries (36 x 4, 12 x 12) are not fully unrolled by LLVM and fall back to scalar
///   code in memory, so the blocks stay at 96 entries.
/// - AVX2 (W = 4, 16 registers): 12 x 4 (12 accumulators, 3 loads, 4 broadcasts per 12 FMAs).
/// - Baseline SSE2 (W = 2, 16 registers): 4 x 4.
#[inline(always)]
fn product<const M: usize, const K: usize, const N: usize, const W: usize, const FMA: bool>(
    a: &[[f64; M]; K],
    b: &impl Right,
    c: &mut [[f64; M]; N],
    accum: Accum,
    upper: bool,
) {
    if W >= 8 {
        if M % 24 != 0 && (M % 12 == 0 || upper) {
            product_blocked::<M, K, N, 12, 8, FMA>(a, b, c, accum, upper)
        } else {
            product_blocked::<M, K, N, 24, 4, FMA>(a, b, c, accum, upper)
        }
    } else if W >= 4 {
        product_blocked::<M, K, N, 12, 4, FMA>(a, b, c, accum, upper)
    } else {
        product_blocked::<M, K, N, 4, 4, FMA>(a, b, c, accum, upper)
    }
}

/// Copies the upper triangle of a square matrix onto its lower triangle.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // c[j][i] = c[i][j]: both index orders are needed
fn mirror_upper<const N: usize>(c: &mut [[f64; N]; N]) {
    for j in 0..N {
        for i in j + 1..N {
            c[j][i] = c[i][j];
        }
    }
}

/// out = m^T.
#[inline(always)]
fn transpose_into<const R: usize, const C: usize>(m: &[[f64; R]; C], out: &mut [[f64; C]; R]) {
    for (j, col) in m.iter().enumerate() {
        for (i, v) in col.iter().enumerate() {
            out[i][j] = *v;
        }
    }
}

/// y (+)= A x for column-major A: y accumulates columns of A scaled by x, vectorised over the rows.
#[inline(always)]
fn gemv<const M: usize, const N: usize, const FMA: bool>(
    a: &[[f64; M]; N],
    x: &[f64; N],
    y: &mut [f64; M],
    accum: Accum,
) {
    if accum == Accum::Set {
        *y = [0.0; M];
    }
    for (col, xv) in a.iter().zip(x) {
        for i in 0..M {
            y[i] = madd::<FMA>(y[i], col[i], *xv);
        }
    }
}

/// y = A^T x for column-major A: one dot product per column, each over 8 independent lanes (LLVM
/// does not reassociate a floating-point sum, so a single accumulator would stay scalar).
#[inline(always)]
fn gemv_t<const M: usize, const N: usize, const FMA: bool>(
    a: &[[f64; M]; N],
    x: &[f64; M],
    y: &mut [f64; N],
) {
    for (yj, col) in y.iter_mut().zip(a) {
        let mut lanes = [0.0f64; 8];
        let mut i = 0;
        while i + 8 <= M {
            for (k, lane) in lanes.iter_mut().enumerate() {
                *lane = madd::<FMA>(*lane, col[i + k], x[i + k]);
            }
            i += 8;
        }
        let mut tail = 0.0;
        while i < M {
            tail = madd::<FMA>(tail, col[i], x[i]);
            i += 1;
        }
        *yj = ((lanes[0] + lanes[4]) + (lanes[1] + lanes[5]))
            + ((lanes[2] + lanes[6]) + (lanes[3] + lanes[7]))
            + tail;
    }
}

/// Lower Cholesky factor of the symmetric H (only its lower triangle is used) into `l` (upper part
/// zeroed), and the
/// reciprocals of its diagonal into `inv_diag`. Fails exactly where nalgebra's `Cholesky::new` does:
/// at the first pivot that is not > 0 (zero, negative or NaN).
#[inline(always)]
fn cholesky_lower<const N: usize, const FMA: bool>(
    h: &[[f64; N]; N],
    l: &mut [[f64; N]; N],
    inv_diag: &mut [f64; N],
) -> bool {
    // Left-looking, column j summed in a local array over all rows (full-length vector operations;
    // the rows above the diagonal are discarded), so that no column of `l` is written while others
    // are read.
    for j in 0..N {
        let mut acc = h[j];
        for lk in l.iter().take(j) {
            let f = -lk[j];
            for i in 0..N {
                acc[i] = madd::<FMA>(acc[i], lk[i], f);
            }
        }
        let d = acc[j];
        // Not `d <= 0.0`: a NaN pivot must fail too.
        #[allow(clippy::neg_cmp_op_on_partial_ord)]
        if !(d > 0.0) {
            return false;
        }
        let r = d.sqrt();
        let inv = 1.0 / r;
        inv_diag[j] = inv;
        for (i, v) in l[j].iter_mut().enumerate() {
            *v = if i < j {
                0.0
            } else if i == j {
                r
            } else {
                acc[i] * inv
            };
        }
    }
    true
}

/// X = -Y H^{-1} for H = L L^T, on the columns of Y (R x N, column-major): the substitutions run
/// over the N columns, each step an axpy of whole R-long columns, so they vectorise over R. With
/// Y = G^T this gives the transposed gain L^T = -G^T H^{-1}, the layout the sweep needs next.
#[inline(always)]
fn neg_solve_right<const R: usize, const N: usize, const FMA: bool>(
    l: &[[f64; N]; N],
    inv_diag: &[f64; N],
    y: &[[f64; R]; N],
    x: &mut [[f64; R]; N],
) {
    // Z L^T = Y: column i of Z is (Y_i - sum_{k<i} L(i,k) Z_k) / L(i,i). Each column is summed in
    // a local array: a column of `x` written while other columns of `x` are read would make LLVM
    // assume aliasing and keep the axpys scalar.
    for i in 0..N {
        let mut acc = y[i];
        for (k, xk) in x.iter().enumerate().take(i) {
            let f = -l[k][i];
            for r in 0..R {
                acc[r] = madd::<FMA>(acc[r], xk[r], f);
            }
        }
        let s = inv_diag[i];
        for (v, a) in x[i].iter_mut().zip(&acc) {
            *v = a * s;
        }
    }
    // X L = Z, then negate: column i of X is -(Z_i - sum_{k>i} L(k,i) X_k) / L(i,i) for the
    // unnegated X, i.e. with the negated columns already stored, Z_i * (-1/L(i,i)) - sum ... .
    for i in (0..N).rev() {
        let mut acc = x[i];
        for (k, xk) in x.iter().enumerate().skip(i + 1) {
            // x[k] already holds -X_k, so adding L(k,i) (-X_k) subtracts L(k,i) X_k.
            let f = l[i][k];
            for r in 0..R {
                acc[r] = madd::<FMA>(acc[r], xk[r], f);
            }
        }
        let s = -inv_diag[i];
        for (v, a) in x[i].iter_mut().zip(&acc) {
            *v = a * s;
        }
    }
}

/// Factor of H, or of H + tau I with the shift sequence of [`crate::lq::factor_regularised`] (same
/// tries, same order, same outcome). Returns whether H was shifted, `None` when H is not finite.
#[inline(always)]
fn factor_regularised<const N: usize, const FMA: bool>(
    h: &[[f64; N]; N],
    l: &mut [[f64; N]; N],
    inv_diag: &mut [f64; N],
) -> Option<bool> {
    if cholesky_lower::<N, FMA>(h, l, inv_diag) {
        return Some(false);
    }
    if !h.iter().flatten().all(|v| v.is_finite()) {
        return None;
    }
    let amax = (0..N).map(|i| h[i][i].abs()).fold(0.0f64, f64::max);
    let mut tau = H_SHIFT_INITIAL * amax.max(1.0);
    for _ in 0..40 {
        let mut shifted = *h;
        for (i, col) in shifted.iter_mut().enumerate() {
            col[i] += tau;
        }
        if cholesky_lower::<N, FMA>(&shifted, l, inv_diag) {
            return Some(true);
        }
        tau *= 10.0;
    }
    None
}

/// A stage temporary on a cache-line boundary. Without it the temporaries' offsets within a 64-byte
/// line depend on the caller's stack pointer, and vector loads that straddle two lines made the same
/// stage up to 40% slower from one call site to another.
#[repr(C, align(64))]
#[derive(Clone, Copy)]
struct Line<T>(T);

/// Inputs of one backward-sweep stage n (everything the recursion reads).
#[derive(Debug, Clone, Copy)]
pub struct StageInput<'a, const NX: usize, const NU: usize> {
    pub a: &'a SMatrix<f64, NX, NX>,
    pub b: &'a SMatrix<f64, NX, NU>,
    pub d: &'a SVector<f64, NX>,
    pub cost: &'a StageQuadratic<NX, NU>,
    /// S_{n+1}; must be symmetric (every S_n the sweep produces is; S_N is the terminal Hessian).
    pub s_next: &'a SMatrix<f64, NX, NX>,
    /// s_{n+1}.
    pub sv_next: &'a SVector<f64, NX>,
}

/// Outputs of one stage, written in place (the caller's horizon storage).
#[derive(Debug)]
pub struct StageOutput<'a, const NX: usize, const NU: usize> {
    pub s: &'a mut SMatrix<f64, NX, NX>,
    pub sv: &'a mut SVector<f64, NX>,
    pub ff: &'a mut SVector<f64, NU>,
    pub gain: &'a mut SMatrix<f64, NU, NX>,
}

/// H of the stage was not finite (the only way the regularised factorisation fails).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("H of the stage is not finite; the Riccati sweep cannot continue")]
pub struct NonFiniteH;

/// The stage of [`crate::lq::backward_sweep`], same formulas in the same general form:
///
/// U = B'S', G = P + U A, H = sym(R + U B), h = q_u + B'(s' + S'd), l = -H^{-1} h, L = -H^{-1} G,
/// S = sym(Q) + A'(S'A) + L'(HL + G) + G'L, s = q_x + A'(s' + S'd) + G'l + L'(h + Hl).
///
/// Products with a symmetric result are computed on the blocks of the upper triangle and mirrored,
/// so S comes out exactly symmetric. The gain is solved in transposed form (L' = -G' H^{-1}, whose
/// substitutions vectorise over NX) because L' is the left factor of both S-terms.
#[inline(always)]
fn stage_body<const NX: usize, const NU: usize, const W: usize, const FMA: bool>(
    inp: &StageInput<'_, NX, NU>,
    out: StageOutput<'_, NX, NU>,
) -> Result<bool, NonFiniteH> {
    let a = &inp.a.data.0;
    let b = &inp.b.data.0;
    let s_next = &inp.s_next.data.0;
    let c = inp.cost;

    // sv = s' + S' d.
    let mut sv = Line(inp.sv_next.data.0[0]);
    gemv::<NX, NX, FMA>(s_next, &inp.d.data.0[0], &mut sv.0, Accum::Add);

    // U = B' S' (NU x NX), from the explicit transpose of B.
    let mut bt = Line([[0.0; NU]; NX]);
    transpose_into(b, &mut bt.0);
    let mut u = Line([[0.0; NU]; NX]);
    product::<NU, NX, NX, W, FMA>(&bt.0, &Plain(s_next), &mut u.0, Accum::Set, false);

    // G = P + U A; H = sym(R + U B).
    let mut g = Line(c.hess_ux.data.0);
    product::<NU, NX, NX, W, FMA>(&u.0, &Plain(a), &mut g.0, Accum::Add, false);
    let mut hb = Line(c.hess_uu.data.0);
    product::<NU, NX, NU, W, FMA>(&u.0, &Plain(b), &mut hb.0, Accum::Add, false);
    let mut hm = Line([[0.0; NU]; NU]);
    for j in 0..NU {
        for i in 0..NU {
            hm.0[j][i] = 0.5 * (hb.0[j][i] + hb.0[i][j]);
        }
    }

    // h = q_u + B' sv.
    let mut h = Line(c.q_u.data.0[0]);
    gemv::<NU, NX, FMA>(&bt.0, &sv.0, &mut h.0, Accum::Add);

    // Factor H (regularised as in lq::factor_regularised), then L' = -G' H^{-1}, l = -H^{-1} h.
    let mut chol = Line([[0.0; NU]; NU]);
    let mut inv_diag = [0.0; NU];
    let shifted =
        factor_regularised::<NU, FMA>(&hm.0, &mut chol.0, &mut inv_diag).ok_or(NonFiniteH)?;
    let mut gt = Line([[0.0; NX]; NU]);
    transpose_into(&g.0, &mut gt.0);
    let mut lt = Line([[0.0; NX]; NU]);
    neg_solve_right::<NX, NU, FMA>(&chol.0, &inv_diag, &gt.0, &mut lt.0);
    let mut l = [[0.0; 1]; NU];
    let ht: [[f64; 1]; NU] = core::array::from_fn(|i| [h.0[i]]);
    neg_solve_right::<1, NU, FMA>(&chol.0, &inv_diag, &ht, &mut l);
    let l: [f64; NU] = core::array::from_fn(|i| l[i][0]);

    // K' = L' H + G' = (H L + G)'.
    let mut kt = Line(gt.0);
    product::<NX, NU, NU, W, FMA>(&lt.0, &Plain(&hm.0), &mut kt.0, Accum::Add, false);

    // S = sym(Q) + A'(S'A) + L'K + G'L on the upper triangle, then mirrored.
    let mut t = Line([[0.0; NX]; NX]);
    product::<NX, NX, NX, W, FMA>(s_next, &Plain(a), &mut t.0, Accum::Set, false);
    let mut at = Line([[0.0; NX]; NX]);
    transpose_into(a, &mut at.0);
    let q = &c.hess_xx.data.0;
    let s = &mut out.s.data.0;
    for j in 0..NX {
        for i in 0..=j {
            s[j][i] = 0.5 * (q[j][i] + q[i][j]);
        }
    }
    product::<NX, NX, NX, W, FMA>(&at.0, &Plain(&t.0), s, Accum::Add, true);
    // L'K = L' (K')' and G'L = G' (L')': products with a transposed right factor.
    product::<NX, NU, NX, W, FMA>(&lt.0, &Transposed(&kt.0), s, Accum::Add, true);
    product::<NX, NU, NX, W, FMA>(&gt.0, &Transposed(&lt.0), s, Accum::Add, true);
    mirror_upper(s);

    // s = q_x + A' sv + G' l + L'(h + H l).
    let mut w = h;
    gemv::<NU, NU, FMA>(&hm.0, &l, &mut w.0, Accum::Add);
    let svo = &mut out.sv.data.0[0];
    *svo = c.q_x.data.0[0];
    gemv::<NX, NX, FMA>(&at.0, &sv.0, svo, Accum::Add);
    gemv::<NX, NU, FMA>(&gt.0, &l, svo, Accum::Add);
    gemv::<NX, NU, FMA>(&lt.0, &w.0, svo, Accum::Add);

    out.ff.data.0[0] = l;
    transpose_into(&lt.0, &mut out.gain.data.0);
    Ok(shifted)
}

/// The compiled variants: name, doubles per vector register (selects the register blocks, see
/// `product`), whether FMA is used, and the target features the functions are compiled with.
macro_rules! variant {
    ($name:ident, $w:literal, $fma:literal $(, $feat:literal)?) => {
        mod $name {
            use super::*;

            $(#[target_feature(enable = $feat)])?
            pub(super) fn nn<const M: usize, const K: usize, const N: usize>(
                a: &[[f64; M]; K],
                b: &[[f64; K]; N],
                c: &mut [[f64; M]; N],
                accum: Accum,
                upper: bool,
            ) {
                product::<M, K, N, $w, $fma>(a, &Plain(b), c, accum, upper)
            }

            $(#[target_feature(enable = $feat)])?
            pub(super) fn nt<const M: usize, const K: usize, const N: usize>(
                a: &[[f64; M]; K],
                b: &[[f64; N]; K],
                c: &mut [[f64; M]; N],
                accum: Accum,
                upper: bool,
            ) {
                product::<M, K, N, $w, $fma>(a, &Transposed(b), c, accum, upper)
            }

            $(#[target_feature(enable = $feat)])?
            pub(super) fn gemv_v<const M: usize, const N: usize>(
                a: &[[f64; M]; N],
                x: &[f64; N],
                y: &mut [f64; M],
                accum: Accum,
            ) {
                gemv::<M, N, $fma>(a, x, y, accum)
            }

            $(#[target_feature(enable = $feat)])?
            pub(super) fn gemv_t_v<const M: usize, const N: usize>(
                a: &[[f64; M]; N],
                x: &[f64; M],
                y: &mut [f64; N],
            ) {
                gemv_t::<M, N, $fma>(a, x, y)
            }

            $(#[target_feature(enable = $feat)])?
            pub(super) fn chol_solve<const R: usize, const N: usize>(
                h: &[[f64; N]; N],
                y: &[[f64; R]; N],
                x: &mut [[f64; R]; N],
            ) -> bool {
                let mut l = [[0.0; N]; N];
                let mut inv = [0.0; N];
                if !cholesky_lower::<N, $fma>(h, &mut l, &mut inv) {
                    return false;
                }
                neg_solve_right::<R, N, $fma>(&l, &inv, y, x);
                true
            }

            $(#[target_feature(enable = $feat)])?
            pub(super) fn stage<const NX: usize, const NU: usize>(
                inp: &StageInput<'_, NX, NU>,
                out: StageOutput<'_, NX, NU>,
            ) -> Result<bool, NonFiniteH> {
                stage_body::<NX, NU, $w, $fma>(inp, out)
            }
        }
    };
}

variant!(baseline, 2, false);
#[cfg(target_arch = "x86_64")]
variant!(avx2, 4, true, "avx2,fma");
#[cfg(target_arch = "x86_64")]
variant!(avx512, 8, true, "avx512f,avx2,fma");

/// Calls the variant of `$f` for `$isa`, which the caller must have obtained from [`Isa::detect`]
/// or [`Isa::or_supported`].
macro_rules! dispatch {
    ($isa:expr, $f:ident ( $($arg:expr),* )) => {{
        match $isa {
            // SAFETY: `Avx512`/`Avx2` only come from `Isa::detect`/`or_supported`, which return them
            // only after `is_x86_feature_detected!` confirmed every feature the variant enables.
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => unsafe { avx512::$f($($arg),*) },
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => unsafe { avx2::$f($($arg),*) },
            _ => baseline::$f($($arg),*),
        }
    }};
}

/// C (+)= A B, for any fixed sizes, with the best variant of this CPU.
pub fn mul_nn<const M: usize, const K: usize, const N: usize>(
    a: &SMatrix<f64, M, K>,
    b: &SMatrix<f64, K, N>,
    c: &mut SMatrix<f64, M, N>,
    accum: Accum,
) {
    mul_nn_with(Isa::detect(), a, b, c, accum)
}

/// [`mul_nn`] with a chosen variant (downgraded to one this CPU supports).
pub fn mul_nn_with<const M: usize, const K: usize, const N: usize>(
    isa: Isa,
    a: &SMatrix<f64, M, K>,
    b: &SMatrix<f64, K, N>,
    c: &mut SMatrix<f64, M, N>,
    accum: Accum,
) {
    let (a, b, c) = (&a.data.0, &b.data.0, &mut c.data.0);
    dispatch!(isa.or_supported(), nn(a, b, c, accum, false))
}

/// C (+)= A B^T (B is N x K): the right factor is read transposed at no cost (broadcast entries).
pub fn mul_nt<const M: usize, const K: usize, const N: usize>(
    a: &SMatrix<f64, M, K>,
    b: &SMatrix<f64, N, K>,
    c: &mut SMatrix<f64, M, N>,
    accum: Accum,
) {
    let (a, b, c) = (&a.data.0, &b.data.0, &mut c.data.0);
    dispatch!(Isa::detect(), nt(a, b, c, accum, false))
}

/// C = A^T B (A is K x M): explicit transpose of A (O(KM)), then the plain kernel.
pub fn mul_tn<const M: usize, const K: usize, const N: usize>(
    a: &SMatrix<f64, K, M>,
    b: &SMatrix<f64, K, N>,
    c: &mut SMatrix<f64, M, N>,
) {
    let mut at = [[0.0; M]; K];
    transpose_into(&a.data.0, &mut at);
    let (b, c) = (&b.data.0, &mut c.data.0);
    dispatch!(Isa::detect(), nn(&at, b, c, Accum::Set, false))
}

/// A^T S A for a symmetric S: T = S A once, then only the blocks of the upper triangle of A^T T,
/// mirrored (about 3/4 of the flops of two full products, and an exactly symmetric result).
pub fn at_s_a<const N: usize, const M: usize>(
    a: &SMatrix<f64, N, M>,
    s: &SMatrix<f64, N, N>,
    out: &mut SMatrix<f64, M, M>,
) {
    at_s_a_with(Isa::detect(), a, s, out)
}

/// [`at_s_a`] with a chosen variant.
pub fn at_s_a_with<const N: usize, const M: usize>(
    isa: Isa,
    a: &SMatrix<f64, N, M>,
    s: &SMatrix<f64, N, N>,
    out: &mut SMatrix<f64, M, M>,
) {
    let isa = isa.or_supported();
    let mut t = [[0.0; N]; M];
    let mut at = [[0.0; M]; N];
    transpose_into(&a.data.0, &mut at);
    dispatch!(isa, nn(&s.data.0, &a.data.0, &mut t, Accum::Set, false));
    dispatch!(isa, nn(&at, &t, &mut out.data.0, Accum::Set, true));
    mirror_upper(&mut out.data.0);
}

/// B^T S A for any S (B is N x P, A is N x M): (B^T S) first, the order of the Riccati sweep.
pub fn bt_s_a<const N: usize, const P: usize, const M: usize>(
    b: &SMatrix<f64, N, P>,
    s: &SMatrix<f64, N, N>,
    a: &SMatrix<f64, N, M>,
    out: &mut SMatrix<f64, P, M>,
) {
    let isa = Isa::detect();
    let mut bt = [[0.0; P]; N];
    transpose_into(&b.data.0, &mut bt);
    let mut u = [[0.0; P]; N];
    dispatch!(isa, nn(&bt, &s.data.0, &mut u, Accum::Set, false));
    dispatch!(isa, nn(&u, &a.data.0, &mut out.data.0, Accum::Set, false));
}

/// L^T H L for a symmetric H (L is P x N): upper blocks of (L^T)(H L), mirrored.
pub fn lt_h_l<const P: usize, const N: usize>(
    l: &SMatrix<f64, P, N>,
    h: &SMatrix<f64, P, P>,
    out: &mut SMatrix<f64, N, N>,
) {
    at_s_a(l, h, out)
}

/// y (+)= A x.
pub fn mul_vec<const M: usize, const N: usize>(
    a: &SMatrix<f64, M, N>,
    x: &SVector<f64, N>,
    y: &mut SVector<f64, M>,
    accum: Accum,
) {
    let (a, x, y) = (&a.data.0, &x.data.0[0], &mut y.data.0[0]);
    dispatch!(Isa::detect(), gemv_v(a, x, y, accum))
}

/// y = A^T x, as dot products of the columns of A with x.
pub fn tr_mul_vec<const M: usize, const N: usize>(
    a: &SMatrix<f64, M, N>,
    x: &SVector<f64, M>,
    y: &mut SVector<f64, N>,
) {
    let (a, x, y) = (&a.data.0, &x.data.0[0], &mut y.data.0[0]);
    dispatch!(Isa::detect(), gemv_t_v(a, x, y))
}

/// X = -Y H^{-1} for a symmetric positive definite H (Cholesky, lower triangle of H read), with
/// the R right-hand sides as the rows of Y (R x N). For the sweep: Y = G^T gives L^T = -G^T H^{-1},
/// the transposed gain. Returns `false` (X untouched) when H is not positive definite.
pub fn neg_solve_right_spd<const R: usize, const N: usize>(
    h: &SMatrix<f64, N, N>,
    y: &SMatrix<f64, R, N>,
    x: &mut SMatrix<f64, R, N>,
) -> bool {
    let (h, y, x) = (&h.data.0, &y.data.0, &mut x.data.0);
    dispatch!(Isa::detect(), chol_solve(h, y, x))
}

/// One stage of the Riccati backward sweep (see `stage_body` for the formulas), allocation-free, in
/// the best variant of this CPU. Returns whether H was regularised.
pub fn riccati_stage<const NX: usize, const NU: usize>(
    inp: &StageInput<'_, NX, NU>,
    out: StageOutput<'_, NX, NU>,
) -> Result<bool, NonFiniteH> {
    riccati_stage_with(Isa::detect(), inp, out)
}

/// [`riccati_stage`] with a chosen variant.
pub fn riccati_stage_with<const NX: usize, const NU: usize>(
    isa: Isa,
    inp: &StageInput<'_, NX, NU>,
    out: StageOutput<'_, NX, NU>,
) -> Result<bool, NonFiniteH> {
    dispatch!(isa.or_supported(), stage(inp, out))
}

/// Floating-point operations of one [`riccati_stage`] at NX, NU as this implementation does them
/// (multiply and add counted separately; products with symmetric results counted on the upper
/// triangle; transposes and copies not counted). Used to report GFLOP/s.
pub const fn stage_flops(nx: usize, nu: usize) -> usize {
    let upper = nx * (nx + 1) / 2;
    2 * nx * nx // S'd
        + 2 * nu * nx * nx // U = B'S'
        + 2 * nu * nx * nx // U A
        + 2 * nu * nx * nu // U B
        + 2 * nu * nx // B'sv
        + nu * nu * nu / 3 // Cholesky
        + 2 * nu * nu * (nx + 1) // two triangular solves, NX + 1 right-hand sides
        + 2 * nx * nu * nu // L'H
        + 2 * nx * nx * nx // S'A
        + 2 * upper * nx // A'(S'A), upper
        + 2 * 2 * upper * nu // L'K + G'L, upper
        + 2 * nu * nu + 2 * nx * nx + 4 * nx * nu // vector terms of s
}

#[cfg(test)]
mod tests;
