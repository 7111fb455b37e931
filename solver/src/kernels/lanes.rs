//! Four f64 values, one per lane: the scalar type of generated models' lane instances, which
//! evaluate f_jac at four states at once (one state per lane) instead of one after the other.
//!
//! Every operation is the f64 operation on each lane, so each lane's result is bit for bit what
//! the scalar code computes at that lane's input: [`F64x4::fma`] rounds once, as `madd::<true>`
//! does; [`F64x4::map`] calls the f64 function itself (libm's `exp`, say) on every lane. The
//! arithmetic is AVX intrinsics in functions compiled with `avx2,fma`, which inline into generated
//! code compiled with the same features (the only place that calls them; outside such code they
//! cannot be called without `unsafe`). Plain per-lane Rust is not vectorised there: generated code
//! is built for size, which leaves LLVM's loop and SLP vectorisers out.
#![cfg(target_arch = "x86_64")]

use std::arch::x86_64::*;

/// Four lanes of f64, aligned for one 256-bit load.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C, align(32))]
pub struct F64x4(pub [f64; 4]);

/// `__m256d` is four f64 lanes, lowest first, as `F64x4`'s array (same size and alignment; every
/// bit pattern is valid for both).
#[inline(always)]
fn m(v: F64x4) -> __m256d {
    // SAFETY: see above.
    unsafe { std::mem::transmute::<F64x4, __m256d>(v) }
}

#[inline(always)]
fn v(m: __m256d) -> F64x4 {
    // SAFETY: as in `m`.
    unsafe { std::mem::transmute::<__m256d, F64x4>(m) }
}

// Safety of every `avx2,fma` function here: the CPU has AVX2 and FMA (`fma_available()`).
#[allow(clippy::missing_safety_doc)]
impl F64x4 {
    pub const ZERO: Self = Self([0.0; 4]);

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub fn splat(x: f64) -> Self {
        v(_mm256_set1_pd(x))
    }

    /// a * b + c with one rounding per lane.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub fn fma(a: Self, b: Self, c: Self) -> Self {
        v(_mm256_fmadd_pd(m(a), m(b), m(c)))
    }

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub fn add(a: Self, b: Self) -> Self {
        v(_mm256_add_pd(m(a), m(b)))
    }

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub fn sub(a: Self, b: Self) -> Self {
        v(_mm256_sub_pd(m(a), m(b)))
    }

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub fn mul(a: Self, b: Self) -> Self {
        v(_mm256_mul_pd(m(a), m(b)))
    }

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub fn div(a: Self, b: Self) -> Self {
        v(_mm256_div_pd(m(a), m(b)))
    }

    /// -a: the sign bit flipped, as f64's negation does.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub fn neg(a: Self) -> Self {
        v(_mm256_xor_pd(m(a), _mm256_set1_pd(-0.0)))
    }

    /// Correctly rounded, as `f64::sqrt`.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub fn sqrt(a: Self) -> Self {
        v(_mm256_sqrt_pd(m(a)))
    }

    /// 1 / a, as `f64::recip`.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub fn recip(a: Self) -> Self {
        v(_mm256_div_pd(_mm256_set1_pd(1.0), m(a)))
    }

    /// `f` on every lane.
    #[inline(always)]
    pub fn map(a: Self, f: impl Fn(f64) -> f64) -> Self {
        let a = a.0;
        Self([f(a[0]), f(a[1]), f(a[2]), f(a[3])])
    }

    /// `f` on every pair of lanes.
    #[inline(always)]
    pub fn zip(a: Self, b: Self, f: impl Fn(f64, f64) -> f64) -> Self {
        let (a, b) = (a.0, b.0);
        Self([f(a[0], b[0]), f(a[1], b[1]), f(a[2], b[2]), f(a[3], b[3])])
    }
}

/// Lane l of `src` into the l-th of the four arrays of `dst` (lanes of four states to the four
/// states' arrays of one output, each as long as `src`; with fewer than four arrays nothing is
/// written), four entries at a time: a 4 x 4 transpose in registers per group, so that each
/// state's entries are stored as one vector.
#[inline]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::missing_safety_doc)] // as the impl's
pub fn scatter<'a>(src: &[F64x4], dst: impl IntoIterator<Item = &'a mut [f64]>) {
    let mut dst = dst.into_iter();
    let (Some(d0), Some(d1), Some(d2), Some(d3)) = (dst.next(), dst.next(), dst.next(), dst.next())
    else {
        return;
    };
    let (groups, rest) = src.as_chunks::<4>();
    let (c0, r0) = d0.as_chunks_mut::<4>();
    let (c1, r1) = d1.as_chunks_mut::<4>();
    let (c2, r2) = d2.as_chunks_mut::<4>();
    let (c3, r3) = d3.as_chunks_mut::<4>();
    let outs = c0
        .iter_mut()
        .zip(c1.iter_mut())
        .zip(c2.iter_mut().zip(c3.iter_mut()));
    for (g, ((o0, o1), (o2, o3))) in groups.iter().zip(outs) {
        // Rows g[i] = (s0, s1, s2, s3) of entry i; out l = lane l of the four entries.
        let (a, b, c, d) = (m(g[0]), m(g[1]), m(g[2]), m(g[3]));
        let ab_lo = _mm256_unpacklo_pd(a, b); // a0 b0 a2 b2
        let ab_hi = _mm256_unpackhi_pd(a, b); // a1 b1 a3 b3
        let cd_lo = _mm256_unpacklo_pd(c, d);
        let cd_hi = _mm256_unpackhi_pd(c, d);
        *o0 = v(_mm256_permute2f128_pd::<0x20>(ab_lo, cd_lo)).0;
        *o1 = v(_mm256_permute2f128_pd::<0x20>(ab_hi, cd_hi)).0;
        *o2 = v(_mm256_permute2f128_pd::<0x31>(ab_lo, cd_lo)).0;
        *o3 = v(_mm256_permute2f128_pd::<0x31>(ab_hi, cd_hi)).0;
    }
    for (i, s) in rest.iter().enumerate() {
        for (l, r) in [&mut *r0, &mut *r1, &mut *r2, &mut *r3]
            .into_iter()
            .enumerate()
        {
            if let Some(e) = r.get_mut(i) {
                *e = s.0[l];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scatter_puts_each_lane_into_its_own_array_in_order() {
        if !crate::kernels::fma_available() {
            return;
        }
        // 7 entries: one group of four and a rest of three.
        let src: Vec<F64x4> = (0..7)
            .map(|i| F64x4([i as f64, 10.0 + i as f64, 20.0 + i as f64, 30.0 + i as f64]))
            .collect();
        let mut d = [[0.0; 7]; 4];
        let [a, b, c, e] = &mut d;
        // SAFETY: the CPU has AVX2 and FMA (checked above).
        unsafe { scatter(&src, [&mut a[..], &mut b[..], &mut c[..], &mut e[..]]) };
        for (l, row) in d.iter().enumerate() {
            for (i, v) in row.iter().enumerate() {
                assert_eq!(*v, 10.0 * l as f64 + i as f64, "lane {l} entry {i}");
            }
        }
    }

    #[test]
    fn lane_operations_are_the_scalar_ones_lane_by_lane() {
        if !crate::kernels::fma_available() {
            return;
        }
        let a = F64x4([1.5, -2.0, 3.25, 1e-300]);
        let b = F64x4([0.1, 7.0, -0.5, 1e-10]);
        let c = F64x4([2.0, -1.0, 0.3, 1e-310]);
        // SAFETY: as above.
        let r = unsafe {
            [
                F64x4::fma(a, b, c),
                F64x4::add(a, b),
                F64x4::sub(a, b),
                F64x4::mul(a, b),
                F64x4::div(a, b),
                F64x4::neg(a),
                F64x4::sqrt(c),
                F64x4::recip(b),
                F64x4::splat(a.0[2]),
            ]
        };
        for l in 0..4 {
            let (x, y, z) = (a.0[l], b.0[l], c.0[l]);
            let want = [
                x.mul_add(y, z),
                x + y,
                x - y,
                x * y,
                x / y,
                -x,
                z.sqrt(),
                y.recip(),
                a.0[2],
            ];
            for (k, (got, want)) in r.iter().zip(want).enumerate() {
                assert_eq!(
                    got.0[l].to_bits(),
                    want.to_bits(),
                    "operation {k}, lane {l}"
                );
            }
            assert_eq!(F64x4::map(a, f64::exp).0[l].to_bits(), x.exp().to_bits());
        }
    }
}
