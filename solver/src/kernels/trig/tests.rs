//! The batch sine and cosine against std's, in both instances (the fused one where this CPU has it), in ulps of std's result: random
//! arguments over ranges and magnitudes, next to multiples of pi/2 up to the bound (where `r` is
//! tiny and a reduction without its low part would lose most digits), and edge cases. Asserted: at
//! most 1 ulp everywhere within the bound (std itself is within about half an ulp of the exact
//! value, so 1 ulp against std is about 1.5 ulp against the exact value at worst), bit-for-bit
//! std's result beyond the bound, and NaN for NaN and infinities.
//!
//! Next to a zero of sin or cos the result is tiny, and 1 ulp of it is a relative error of 2^-52:
//! the assertion is no looser there; a reduction error would show up as many ulps.

use super::*;
use std::f64::consts::FRAC_PI_2;

/// The asserted bound, in ulps of std's result.
const MAX_ULPS: u64 = 1;

/// Deterministic uniform numbers in [0, 1) (xorshift64*), so failures reproduce.
struct Rng(u64);
impl Rng {
    fn unit(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn uniform(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.unit()
    }
    /// Magnitude log-uniform in [2^lo, 2^hi], random sign.
    fn log_uniform(&mut self, lo: f64, hi: f64) -> f64 {
        let m = self.uniform(lo, hi).exp2();
        if self.unit() < 0.5 {
            -m
        } else {
            m
        }
    }
}

/// Distance in ulps between two finite doubles (the count of doubles between them; +0 and -0 are
/// one point), `u64::MAX` when only one is NaN, 0 when both are.
fn ulps(a: f64, b: f64) -> u64 {
    if a.is_nan() || b.is_nan() {
        return if a.is_nan() && b.is_nan() {
            0
        } else {
            u64::MAX
        };
    }
    let ord = |v: f64| {
        let m = (v.to_bits() & !(1u64 << 63)) as i64;
        if v.is_sign_negative() {
            -m
        } else {
            m
        }
    };
    ord(a).abs_diff(ord(b))
}

/// Both instances on `xs`; returns the worst (ulps, argument) against std, of sin and cos.
fn worst(xs: &[f64]) -> (u64, f64) {
    let mut s = vec![0.0; xs.len()];
    let mut c = vec![0.0; xs.len()];
    let mut worst = (0, 0.0);
    for fma in [false, true] {
        if !fma {
            sin_cos_plain(xs, &mut s, &mut c);
        } else if crate::kernels::fma_available() {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `fma_available` confirmed that this CPU has AVX2 and FMA.
            unsafe {
                sin_cos_fma(xs, &mut s, &mut c)
            };
        } else {
            continue;
        }
        for (i, &x) in xs.iter().enumerate() {
            let e = ulps(s[i], x.sin()).max(ulps(c[i], x.cos()));
            if e > worst.0 {
                worst = (e, x);
            }
        }
    }
    worst
}

fn assert_within(xs: &[f64], what: &str) {
    let (e, x) = worst(xs);
    assert!(
        e <= MAX_ULPS,
        "{what}: {e} ulps at x = {x:e} ({:#x})",
        x.to_bits()
    );
}

#[test]
fn random_arguments_in_ranges_are_within_the_bound() {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    for (a, b) in [
        (-std::f64::consts::FRAC_PI_4, std::f64::consts::FRAC_PI_4),
        (-7.0, 7.0),
        (-100.0, 100.0),
        (-1e5, 1e5),
        (-SIN_COS_BOUND, SIN_COS_BOUND),
    ] {
        let xs: Vec<f64> = (0..100_000).map(|_| rng.uniform(a, b)).collect();
        assert_within(&xs, &format!("uniform in [{a}, {b}]"));
    }
    let xs: Vec<f64> = (0..200_000)
        .map(|_| rng.log_uniform(-1074.0, SIN_COS_BOUND.log2()))
        .collect();
    assert_within(&xs, "log-uniform magnitudes up to the bound");
}

#[test]
fn arguments_next_to_multiples_of_half_pi_are_within_the_bound() {
    let k_max = (SIN_COS_BOUND / FRAC_PI_2) as u64;
    let mut xs = Vec::with_capacity(2 * 5 * k_max as usize);
    for k in 1..=k_max {
        let x0 = k as f64 * FRAC_PI_2;
        for d in -2i64..=2 {
            let x = f64::from_bits(x0.to_bits().wrapping_add_signed(d));
            xs.extend([x, -x]);
        }
    }
    assert_within(&xs, "next to k pi/2");
}

#[test]
fn edge_cases_are_within_the_bound_and_keep_signed_zeros() {
    let b = SIN_COS_BOUND;
    let mut xs = vec![
        f64::from_bits(1),
        f64::MIN_POSITIVE,
        f64::MIN_POSITIVE / 3.0,
        1e-300,
        1e-160,
        1e-20,
        1e-8,
        std::f64::consts::FRAC_PI_4,
        FRAC_PI_2,
        std::f64::consts::PI,
        1.0,
        b,
        b.next_down(),
    ];
    xs.extend(xs.clone().iter().map(|x| -x));
    assert_within(&xs, "edge cases");
    let (s, c) = sin_cos::<false, 2>(&[0.0, -0.0]);
    assert_eq!(s.map(f64::to_bits), [0.0f64.to_bits(), (-0.0f64).to_bits()]);
    assert_eq!(c, [1.0, 1.0]);
    let (s, c) = sin_cos::<true, 2>(&[0.0, -0.0]);
    assert_eq!(s.map(f64::to_bits), [0.0f64.to_bits(), (-0.0f64).to_bits()]);
    assert_eq!(c, [1.0, 1.0]);
}

#[test]
fn beyond_the_bound_and_non_finite_arguments_get_std_results() {
    let b = SIN_COS_BOUND;
    let xs = [
        b.next_up(),
        -b.next_up(),
        b + 1.0,
        1e7,
        -3.3e15,
        1e22,
        1e300,
        f64::MAX,
        f64::MIN,
        f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
    ];
    for (s, c) in [sin_cos::<false, 12>(&xs), sin_cos::<true, 12>(&xs)] {
        for (i, x) in xs.iter().enumerate() {
            let (es, ec) = x.sin_cos();
            assert_eq!(s[i].to_bits(), es.to_bits(), "sin({x})");
            assert_eq!(c[i].to_bits(), ec.to_bits(), "cos({x})");
        }
    }
    for x in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let (s, c) = sin_cos::<true, 1>(&[x]);
        assert!(s[0].is_nan() && c[0].is_nan(), "{x}");
    }
}

#[test]
fn batch_sizes_around_the_block_width_give_every_lane() {
    let xs: Vec<f64> = (0..11).map(|i| 0.7 * i as f64 - 3.0).collect();
    macro_rules! check {
        ($($n:literal)*) => {$(
            let x: [f64; $n] = xs[..$n].try_into().unwrap();
            for (s, c) in [sin_cos::<false, $n>(&x), sin_cos::<true, $n>(&x)] {
                for ((s, c), x) in s.iter().zip(&c).zip(&x) {
                    assert!(ulps(*s, x.sin()) <= MAX_ULPS && ulps(*c, x.cos()) <= MAX_ULPS);
                }
            }
        )*};
    }
    check!(0 1 3 4 5 8 11);
}

#[test]
fn the_reduction_constants_keep_its_products_exact() {
    // k * Ci is exact for |k| < 2^20 when Ci has at most 33 significant bits.
    for c in [C1, C2, C3] {
        assert!(c.to_bits().trailing_zeros() >= 52 - 32, "{c:e}");
    }
    assert!((SIN_COS_BOUND * std::f64::consts::FRAC_2_PI).round() < (1u64 << 20) as f64);
    assert_eq!(C1 + C2, FRAC_PI_2);
    assert!(C3 / C2 < f64::EPSILON.powf(0.6) && C4 / C3 < f64::EPSILON.powf(0.6));
}
