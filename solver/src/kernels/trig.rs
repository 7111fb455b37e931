//! Sines and cosines of a batch of arguments at once, for generated model functions.
//!
//! Why: an emitted robot model starts with the sine and cosine of every joint angle, one libm `sincos`
//! call each (HyQ: 15 per call of `f`, some 5% of a solver iteration). Here the whole batch is
//! branch-free arithmetic in blocks of four lanes, compiled in this crate (optimised, whatever the
//! caller's profile) once for AVX2 + FMA, where a block is one vector per operation, and once portably.
//!
//! Method, per lane: `x = k pi/2 + r` with `k = round(x 2/pi)` and `|r| <= pi/4` (plus rounding).
//! Cody-Waite reduction: pi/2 is split into `C1 + C2 + C3` of 33 significant bits each and a 53-bit
//! `C4`, so for `|k| < 2^20` every product `k * Ci` (i < 4) is exact with or without FMA,
//! `x - k C1` is exact too (both lie on the 2^-52 grid, the difference below 1), and the two
//! subtractions that follow keep their rounding errors (two-sum): `r` comes out as `hi + lo` with an
//! error near 2^-130, far below `r` itself (at least about 2^-60 for doubles in range), so that even
//! arguments next to a multiple of pi/2 keep their relative accuracy. Then minimax polynomials on
//! `[-pi/4, pi/4]` (Remez exchange on the relative error, coefficients rounded to double one at a
//! time, each after re-fitting the rest: relative errors 2^-57.9 for sin, 2^-63.2 for cos), with
//! `lo` entering to first order, and the quadrant `k mod 4` choosing and negating them.
//!
//! Accuracy (unit tests against std): within 1 ulp of std's results for `|x| <= `[`SIN_COS_BOUND`],
//! also next to multiples of pi/2. Beyond the bound, and for NaN and infinities, the result is
//! std's own (NaN for NaN and infinities).

/// Largest `|x|` reduced by the batch code; beyond it (and for non-finite `x`) std's `sin` and `cos`
/// run. 2^20 keeps `|k| < 2^20`, which the exact products of the reduction need.
pub const SIN_COS_BOUND: f64 = 1_048_576.0;

/// `(sin, cos)` of every entry of `x`. With `FMA` (the fused instances of generated code) the AVX2 +
/// FMA instance runs when this CPU has those features; otherwise, and always without `FMA`, the
/// portable one (whose results may differ from the fused ones in the last bit).
#[inline]
pub fn sin_cos<const FMA: bool, const N: usize>(x: &[f64; N]) -> ([f64; N], [f64; N]) {
    let mut s = [0.0; N];
    let mut c = [0.0; N];
    #[cfg(target_arch = "x86_64")]
    if FMA && super::fma_available() {
        // SAFETY: `fma_available` confirmed that this CPU has AVX2 and FMA.
        unsafe { sin_cos_fma(x, &mut s, &mut c) };
        return (s, c);
    }
    sin_cos_plain(x, &mut s, &mut c);
    (s, c)
}

/// The portable instance: one lane at a time, separate multiplies and adds (LLVM pairs the lanes
/// in SSE2 registers on x86-64).
#[inline(never)]
fn sin_cos_plain(x: &[f64], s: &mut [f64], c: &mut [f64]) {
    blocks::<f64>(x, s, c);
}

/// The AVX2 + FMA instance: a block is one register, multiply-adds are fused.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline(never)]
fn sin_cos_fma(x: &[f64], s: &mut [f64], c: &mut [f64]) {
    blocks::<avx2::F64x4>(x, s, c);
}

/// Block width: one AVX2 register of doubles.
const W: usize = 4;

/// `x` in blocks of [`W`] lanes, the last one padded with zeros; std for any lane out of range or
/// not finite.
#[inline(always)]
fn blocks<V: Lanes>(x: &[f64], s: &mut [f64], c: &mut [f64]) {
    let n = x.len().min(s.len()).min(c.len());
    for base in (0..n).step_by(W) {
        let v: [f64; W] = std::array::from_fn(|j| x.get(base + j).copied().unwrap_or(0.0));
        let (mut vs, mut vc) = V::block(&v);
        if v.iter().any(|v| !(v.abs() <= SIN_COS_BOUND)) {
            for j in 0..W {
                if !(v[j].abs() <= SIN_COS_BOUND) {
                    (vs[j], vc[j]) = v[j].sin_cos();
                }
            }
        }
        for j in 0..W.min(n - base) {
            s[base + j] = vs[j];
            c[base + j] = vc[j];
        }
    }
}

/// The arithmetic of [`lane`], on one double or on a vector of them.
trait Lanes: Copy {
    fn splat(v: f64) -> Self;
    fn add(self, b: Self) -> Self;
    fn sub(self, b: Self) -> Self;
    fn mul(self, b: Self) -> Self;
    /// `self * b + c`, fused where the instance has FMA.
    fn madd(self, b: Self, c: Self) -> Self;
    /// The rounding error of `z = self * self` where a fused multiply-add recovers it, else 0.
    fn square_err(self, z: Self) -> Self;
    /// `self` where it is zero (keeping its sign), else `other`.
    fn zero_or(self, other: Self) -> Self;
    /// `(sin x, cos x)` from `(sin r, cos r)` for the quadrant `k mod 4` in the low bits of `t`:
    /// sin x = sin r, cos r, -sin r, -cos r and cos x = cos r, -sin r, -cos r, sin r.
    fn quadrant(t: Self, sin_r: Self, cos_r: Self) -> (Self, Self);
    /// [`lane`] on the [`W`] doubles of `x`.
    fn block(x: &[f64; W]) -> ([f64; W], [f64; W]);
}

impl Lanes for f64 {
    #[inline(always)]
    fn splat(v: f64) -> f64 {
        v
    }
    #[inline(always)]
    fn add(self, b: f64) -> f64 {
        self + b
    }
    #[inline(always)]
    fn sub(self, b: f64) -> f64 {
        self - b
    }
    #[inline(always)]
    fn mul(self, b: f64) -> f64 {
        self * b
    }
    #[inline(always)]
    fn madd(self, b: f64, c: f64) -> f64 {
        self * b + c
    }
    #[inline(always)]
    fn square_err(self, _z: f64) -> f64 {
        0.0
    }
    #[inline(always)]
    fn zero_or(self, other: f64) -> f64 {
        if self == 0.0 {
            self
        } else {
            other
        }
    }
    #[inline(always)]
    fn quadrant(t: f64, sin_r: f64, cos_r: f64) -> (f64, f64) {
        let q = t.to_bits();
        let (s, c) = if q & 1 == 0 {
            (sin_r, cos_r)
        } else {
            (cos_r, sin_r)
        };
        (
            f64::from_bits(s.to_bits() ^ ((q & 2) << 62)),
            f64::from_bits(c.to_bits() ^ ((q.wrapping_add(1) & 2) << 62)),
        )
    }
    #[inline(always)]
    fn block(x: &[f64; W]) -> ([f64; W], [f64; W]) {
        let mut s = [0.0; W];
        let mut c = [0.0; W];
        for j in 0..W {
            (s[j], c[j]) = lane(x[j]);
        }
        (s, c)
    }
}

/// Four lanes in an AVX2 register.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{lane, Lanes, W};
    use core::arch::x86_64::*;

    /// Only ever made inside `sin_cos_fma`, which runs only on a CPU with AVX2 and FMA: that is
    /// the safety argument of every intrinsic below (each is inlined into that function).
    #[derive(Clone, Copy)]
    pub(super) struct F64x4(__m256d);

    impl Lanes for F64x4 {
        #[inline(always)]
        fn splat(v: f64) -> Self {
            // SAFETY: see the type's doc.
            Self(unsafe { _mm256_set1_pd(v) })
        }
        #[inline(always)]
        fn add(self, b: Self) -> Self {
            // SAFETY: see the type's doc.
            Self(unsafe { _mm256_add_pd(self.0, b.0) })
        }
        #[inline(always)]
        fn sub(self, b: Self) -> Self {
            // SAFETY: see the type's doc.
            Self(unsafe { _mm256_sub_pd(self.0, b.0) })
        }
        #[inline(always)]
        fn mul(self, b: Self) -> Self {
            // SAFETY: see the type's doc.
            Self(unsafe { _mm256_mul_pd(self.0, b.0) })
        }
        #[inline(always)]
        fn madd(self, b: Self, c: Self) -> Self {
            // SAFETY: see the type's doc.
            Self(unsafe { _mm256_fmadd_pd(self.0, b.0, c.0) })
        }
        #[inline(always)]
        fn square_err(self, z: Self) -> Self {
            // SAFETY: see the type's doc.
            Self(unsafe { _mm256_fmsub_pd(self.0, self.0, z.0) })
        }
        #[inline(always)]
        fn zero_or(self, other: Self) -> Self {
            // SAFETY: see the type's doc.
            Self(unsafe {
                let zero = _mm256_cmp_pd::<_CMP_EQ_OQ>(self.0, _mm256_setzero_pd());
                _mm256_blendv_pd(other.0, self.0, zero)
            })
        }
        #[inline(always)]
        fn quadrant(t: Self, sin_r: Self, cos_r: Self) -> (Self, Self) {
            // SAFETY: see the type's doc.
            unsafe {
                let q = _mm256_castpd_si256(t.0);
                let sign = _mm256_set1_epi64x(i64::MIN);
                // Bit 0 of q to the sign bit selects, bit 1 there negates.
                let odd = _mm256_castsi256_pd(_mm256_slli_epi64::<63>(q));
                let s = _mm256_blendv_pd(sin_r.0, cos_r.0, odd);
                let c = _mm256_blendv_pd(cos_r.0, sin_r.0, odd);
                let neg_s = _mm256_and_si256(_mm256_slli_epi64::<62>(q), sign);
                let q1 = _mm256_add_epi64(q, _mm256_set1_epi64x(1));
                let neg_c = _mm256_and_si256(_mm256_slli_epi64::<62>(q1), sign);
                (
                    Self(_mm256_xor_pd(s, _mm256_castsi256_pd(neg_s))),
                    Self(_mm256_xor_pd(c, _mm256_castsi256_pd(neg_c))),
                )
            }
        }
        #[inline(always)]
        fn block(x: &[f64; W]) -> ([f64; W], [f64; W]) {
            let (mut s, mut c) = ([0.0; W], [0.0; W]);
            // SAFETY: see the type's doc; the loads and stores are of `W` = 4 doubles.
            unsafe {
                let (vs, vc) = lane(Self(_mm256_loadu_pd(x.as_ptr())));
                _mm256_storeu_pd(s.as_mut_ptr(), vs.0);
                _mm256_storeu_pd(c.as_mut_ptr(), vc.0);
            }
            (s, c)
        }
    }
}

/// pi/2 = C1 + C2 + C3 + C4 + O(2^-159): C1, C2, C3 rounded to 33 significant bits, C4 to 53
/// (derived with 100-digit arithmetic).
const C1: f64 = 1.5707963267341256;
const C2: f64 = 6.077100506303966e-11;
const C3: f64 = 2.0222662487111665e-21;
const C4: f64 = 8.4784276603689e-32;

/// 1.5 * 2^52: adding it rounds a value below 2^51 to an integer, left in the low mantissa bits.
const SHIFT: f64 = 6_755_399_441_055_744.0;

/// sin(r) = r + r^3 P(r^2) on [-pi/4, pi/4]: P's coefficients from the constant term up.
const SIN: [f64; 6] = [
    -0.1666666666666663,
    0.00833333333332184,
    -0.00019841269829358528,
    2.7557313538514386e-06,
    -2.505073438933288e-08,
    1.589543329833048e-10,
];

/// cos(r) = 1 - r^2/2 + r^4 Q(r^2) on [-pi/4, pi/4]: Q's coefficients from the constant term up.
const COS: [f64; 6] = [
    0.04166666666666665,
    -0.0013888888888881456,
    2.4801587293418485e-05,
    -2.7557315353992006e-07,
    2.0875845379055376e-09,
    -1.1365396304151681e-11,
];

/// `a - b` as `(s, e)` with `s + e == a - b` exactly (Knuth's two-sum).
#[inline(always)]
fn two_diff<V: Lanes>(a: V, b: V) -> (V, V) {
    let s = a.sub(b);
    let bb = s.sub(a);
    (s, a.sub(s.sub(bb)).sub(b.add(bb)))
}

/// The polynomial with coefficients `p` (constant term first) at `z`, by Horner's rule.
#[inline(always)]
fn horner<V: Lanes>(p: &[f64; 6], z: V) -> V {
    p[..5]
        .iter()
        .rev()
        .fold(V::splat(p[5]), |acc, &a| acc.madd(z, V::splat(a)))
}

/// `(sin x, cos x)` for `|x| <= SIN_COS_BOUND`; garbage beyond (the caller replaces it).
#[inline(always)]
fn lane<V: Lanes>(x: V) -> (V, V) {
    let c = V::splat;
    let t = x.madd(c(std::f64::consts::FRAC_2_PI), c(SHIFT));
    let k = t.sub(c(SHIFT));
    // r = x - k pi/2 as hi + lo (see the module doc for why each step is exact).
    let r1 = k.madd(c(-C1), x);
    let (s2, e2) = two_diff(r1, k.mul(c(C2)));
    let (hi, e3) = two_diff(s2, k.mul(c(C3)));
    let lo = k.madd(c(-C4), e2.add(e3));

    let z = hi.mul(hi);
    // sin(hi + lo) = hi + hi^3 P + lo (1 - hi^2/2); an exact zero keeps its sign.
    let lo_term = c(-0.5).mul(z).madd(lo, lo);
    let sin_r = hi.zero_or(hi.add(hi.mul(z).madd(horner(&SIN, z), lo_term)));
    // cos(hi + lo) = 1 - hi^2/2 + hi^4 Q - hi lo, keeping the rounding error of 1 - hi^2/2, and that
    // of hi^2 where a fused multiply-add recovers it.
    let hz = c(0.5).mul(z);
    let w = c(1.0).sub(hz);
    let small = hi.madd(c(-1.0).mul(lo), c(-0.5).mul(hi.square_err(z)));
    let cos_tail = z.mul(z).madd(horner(&COS, z), small);
    let cos_r = w.add(c(1.0).sub(w).sub(hz).add(cos_tail));
    V::quadrant(t, sin_r, cos_r)
}

#[cfg(test)]
mod tests;
