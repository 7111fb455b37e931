//! Sines and cosines of a batch of arguments at once, for generated model functions.
//!
//! Why: an emitted robot model starts with the sine and cosine of every joint angle, one libm `sincos`
//! call each (HyQ: 15 per call of `f`, some 5% of a solver iteration). Here the whole batch is
//! branch-free arithmetic on blocks of lanes, compiled in this crate (optimised, whatever the
//! caller's profile) once for AVX2 + FMA (four lanes per register, in intrinsics) and once portably
//! (two scalar lanes side by side). HyQ's 15: about 58 ns against 104 ns for libm's `sincos`
//! (AVX2 instance; the portable one about as fast as libm).
//!
//! Method, per lane: `x = k pi/2 + r` with `k = round(x 2/pi)` and `|r| <= pi/4` (plus rounding).
//! Cody-Waite reduction: pi/2 is split into `C1 + C2 + C3` of 33 significant bits each and a 53-bit
//! `C4`, so for `|k| < 2^20` every product `k * Ci` (i < 4) is exact with or without FMA,
//! `x - k C1` is exact too (both lie on the 2^-53 grid, the difference below 1), and the two
//! subtractions that follow keep their rounding errors (fast two-sum; see [`lane`] for why it is
//! exact here): `r` comes out as `hi + lo` with an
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

/// The portable instance: separate multiplies and adds on two lanes side by side, which LLVM pairs
/// in SSE2 registers on x86-64 (one lane at a time runs about half again as long).
#[inline(never)]
fn sin_cos_plain(x: &[f64], s: &mut [f64], c: &mut [f64]) {
    blocks::<[f64; 2]>(x, s, c);
}

/// The AVX2 + FMA instance: a block is one register, multiply-adds are fused.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline(never)]
fn sin_cos_fma(x: &[f64], s: &mut [f64], c: &mut [f64]) {
    blocks::<avx2::F64x4>(x, s, c);
}

/// Largest block: the lanes of one value of either instance.
const MAX_W: usize = 4;

/// `x` in blocks of `V::WIDTH` lanes. A last partial block is the last `V::WIDTH` lanes again
/// (lanes are independent: the overlap gets the same values twice), or, for fewer lanes than that,
/// padded with zeros.
#[inline(always)]
fn blocks<V: Lanes>(x: &[f64], s: &mut [f64], c: &mut [f64]) {
    const { assert!(V::WIDTH <= MAX_W) };
    let w = V::WIDTH;
    let n = x.len().min(s.len()).min(c.len());
    let full = n - n % w;
    for ((xb, sb), cb) in x[..full]
        .chunks_exact(w)
        .zip(s[..full].chunks_exact_mut(w))
        .zip(c[..full].chunks_exact_mut(w))
    {
        block::<V>(xb, sb, cb);
    }
    if full < n && n >= w {
        block::<V>(&x[n - w..n], &mut s[n - w..n], &mut c[n - w..n]);
    } else if full < n {
        let m = n - full;
        let mut v = [0.0; MAX_W];
        v[..m].copy_from_slice(&x[full..n]);
        let (mut vs, mut vc) = ([0.0; MAX_W], [0.0; MAX_W]);
        block::<V>(&v, &mut vs, &mut vc);
        s[full..n].copy_from_slice(&vs[..m]);
        c[full..n].copy_from_slice(&vc[..m]);
    }
}

/// The first `V::WIDTH` lanes of `x` into `s` and `c`; std for any lane out of range or not finite.
#[inline(always)]
fn block<V: Lanes>(x: &[f64], s: &mut [f64], c: &mut [f64]) {
    let (sv, cv) = lane(V::load(x));
    sv.store(s);
    cv.store(c);
    let x = &x[..V::WIDTH];
    // Without short-circuiting, so that the test is a few vector compares.
    if x.iter().fold(false, |bad, &v| bad | !reduced(v)) {
        for ((x, s), c) in x.iter().zip(s.iter_mut()).zip(c.iter_mut()) {
            if !reduced(*x) {
                (*s, *c) = x.sin_cos();
            }
        }
    }
}

/// Whether [`lane`] computes `x` (false for NaN).
#[inline(always)]
fn reduced(x: f64) -> bool {
    x.abs() <= SIN_COS_BOUND
}

/// The arithmetic of [`lane`], on one double, a vector of them, or an array of either.
trait Lanes: Copy {
    /// Doubles in one value.
    const WIDTH: usize;
    /// The first `WIDTH` doubles of `x`.
    fn load(x: &[f64]) -> Self;
    /// Writes the first `WIDTH` doubles of `out`.
    fn store(self, out: &mut [f64]);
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
}

impl<V: Lanes, const M: usize> Lanes for [V; M] {
    const WIDTH: usize = M * V::WIDTH;
    #[inline(always)]
    fn load(x: &[f64]) -> Self {
        std::array::from_fn(|i| V::load(&x[i * V::WIDTH..]))
    }
    #[inline(always)]
    fn store(self, out: &mut [f64]) {
        for (i, v) in self.into_iter().enumerate() {
            v.store(&mut out[i * V::WIDTH..]);
        }
    }
    #[inline(always)]
    fn splat(v: f64) -> Self {
        [V::splat(v); M]
    }
    #[inline(always)]
    fn add(self, b: Self) -> Self {
        std::array::from_fn(|i| self[i].add(b[i]))
    }
    #[inline(always)]
    fn sub(self, b: Self) -> Self {
        std::array::from_fn(|i| self[i].sub(b[i]))
    }
    #[inline(always)]
    fn mul(self, b: Self) -> Self {
        std::array::from_fn(|i| self[i].mul(b[i]))
    }
    #[inline(always)]
    fn madd(self, b: Self, c: Self) -> Self {
        std::array::from_fn(|i| self[i].madd(b[i], c[i]))
    }
    #[inline(always)]
    fn square_err(self, z: Self) -> Self {
        std::array::from_fn(|i| self[i].square_err(z[i]))
    }
    #[inline(always)]
    fn zero_or(self, other: Self) -> Self {
        std::array::from_fn(|i| self[i].zero_or(other[i]))
    }
    #[inline(always)]
    fn quadrant(t: Self, sin_r: Self, cos_r: Self) -> (Self, Self) {
        let (mut s, mut c) = (sin_r, cos_r);
        for i in 0..M {
            (s[i], c[i]) = V::quadrant(t[i], sin_r[i], cos_r[i]);
        }
        (s, c)
    }
}

impl Lanes for f64 {
    const WIDTH: usize = 1;
    #[inline(always)]
    fn load(x: &[f64]) -> f64 {
        x[0]
    }
    #[inline(always)]
    fn store(self, out: &mut [f64]) {
        out[0] = self;
    }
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
}

/// Four lanes in an AVX2 register.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::Lanes;
    use core::arch::x86_64::*;

    /// Only ever made inside `sin_cos_fma`, which runs only on a CPU with AVX2 and FMA: that is
    /// the safety argument of every intrinsic below (each is inlined into that function).
    #[derive(Clone, Copy)]
    pub(super) struct F64x4(__m256d);

    impl Lanes for F64x4 {
        const WIDTH: usize = 4;
        #[inline(always)]
        fn load(x: &[f64]) -> Self {
            let x = &x[..4];
            // SAFETY: see the type's doc; `x` has the 4 doubles read.
            Self(unsafe { _mm256_loadu_pd(x.as_ptr()) })
        }
        #[inline(always)]
        fn store(self, out: &mut [f64]) {
            let out = &mut out[..4];
            // SAFETY: see the type's doc; `out` has the 4 doubles written.
            unsafe { _mm256_storeu_pd(out.as_mut_ptr(), self.0) }
        }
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

/// `a - b` as `(s, e)` with `s + e == a - b` exactly (Dekker's fast two-sum), given that
/// `|a| >= |b|` or that `a - b` is exact (then `e` is 0).
#[inline(always)]
fn fast_two_diff<V: Lanes>(a: V, b: V) -> (V, V) {
    let s = a.sub(b);
    (s, a.sub(s).sub(b))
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
    // r = x - k pi/2 as hi + lo (see the module doc). |k| <= 2^19.35, so |k C2| < 2^-14.6 and
    // |k C3| < 2^-49.4. Each fast two-sum is exact: where its first operand is the smaller, the
    // difference is below twice the second, so within 2^53 steps of the grid both lie on
    // (2^-66 for r1 and k C2, r1 being on x's grid; 2^-101 for k C3 and an exact s2, and s2 is
    // exact whenever it is that small) and thus exact, which fast two-sum also handles.
    let r1 = k.madd(c(-C1), x);
    let (s2, e2) = fast_two_diff(r1, k.mul(c(C2)));
    let (hi, e3) = fast_two_diff(s2, k.mul(c(C3)));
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
