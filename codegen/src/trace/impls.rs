//! The traits `num_dual::DualNum<Primitive = f64>` needs, implemented for [`Tracer`].
//!
//! Every arithmetic trait forwards to one recorded operation. Comparisons use the trace-point value
//! (see the module documentation of [`crate::trace`]).

use super::{Binary, Tracer, Unary};
use num_dual::{DualNum, DualStruct, Mappable};
use num_traits::{FromPrimitive, Inv, Num, One, Signed, Zero};
use std::cmp::Ordering;
use std::fmt;
use std::iter::{Product, Sum};
use std::ops::{
    Add, AddAssign, Div, DivAssign, Mul, MulAssign, Neg, Rem, RemAssign, Sub, SubAssign,
};

macro_rules! binop {
    ($trait:ident, $method:ident, $assign_trait:ident, $assign_method:ident, $op:expr) => {
        impl $trait for Tracer {
            type Output = Tracer;
            #[inline]
            fn $method(self, rhs: Tracer) -> Tracer {
                self.binary($op, rhs)
            }
        }
        impl<'a> $trait<&'a Tracer> for Tracer {
            type Output = Tracer;
            #[inline]
            fn $method(self, rhs: &'a Tracer) -> Tracer {
                self.binary($op, *rhs)
            }
        }
        impl<'a> $trait<Tracer> for &'a Tracer {
            type Output = Tracer;
            #[inline]
            fn $method(self, rhs: Tracer) -> Tracer {
                self.binary($op, rhs)
            }
        }
        impl<'a, 'b> $trait<&'b Tracer> for &'a Tracer {
            type Output = Tracer;
            #[inline]
            fn $method(self, rhs: &'b Tracer) -> Tracer {
                self.binary($op, *rhs)
            }
        }
        impl $trait<f64> for Tracer {
            type Output = Tracer;
            #[inline]
            fn $method(self, rhs: f64) -> Tracer {
                self.binary($op, Tracer::constant(rhs))
            }
        }
        impl $assign_trait for Tracer {
            #[inline]
            fn $assign_method(&mut self, rhs: Tracer) {
                *self = self.binary($op, rhs);
            }
        }
        impl $assign_trait<f64> for Tracer {
            #[inline]
            fn $assign_method(&mut self, rhs: f64) {
                *self = self.binary($op, Tracer::constant(rhs));
            }
        }
    };
}

binop!(Add, add, AddAssign, add_assign, Binary::Add);
binop!(Sub, sub, SubAssign, sub_assign, Binary::Sub);
binop!(Mul, mul, MulAssign, mul_assign, Binary::Mul);
binop!(Div, div, DivAssign, div_assign, Binary::Div);
binop!(Rem, rem, RemAssign, rem_assign, Binary::Rem);

impl Neg for Tracer {
    type Output = Tracer;
    #[inline]
    fn neg(self) -> Tracer {
        self.unary(Unary::Neg)
    }
}

impl Neg for &Tracer {
    type Output = Tracer;
    #[inline]
    fn neg(self) -> Tracer {
        self.unary(Unary::Neg)
    }
}

impl Zero for Tracer {
    fn zero() -> Self {
        Tracer::constant(0.0)
    }
    /// Only a constant zero is zero: a traced value is never *structurally* zero.
    fn is_zero(&self) -> bool {
        self.const_value() == Some(0.0)
    }
}

impl One for Tracer {
    fn one() -> Self {
        Tracer::constant(1.0)
    }
    fn is_one(&self) -> bool {
        self.const_value() == Some(1.0)
    }
}

impl Num for Tracer {
    type FromStrRadixErr = <f64 as Num>::FromStrRadixErr;
    fn from_str_radix(s: &str, radix: u32) -> Result<Self, Self::FromStrRadixErr> {
        f64::from_str_radix(s, radix).map(Tracer::constant)
    }
}

impl Signed for Tracer {
    fn abs(&self) -> Self {
        self.unary(Unary::Abs)
    }
    /// `max(self - other, 0)`, decided at the trace point (frozen comparison).
    fn abs_sub(&self, other: &Self) -> Self {
        if self.compare(other) == Some(Ordering::Greater) {
            *self - *other
        } else {
            Tracer::zero()
        }
    }
    fn signum(&self) -> Self {
        self.unary(Unary::Signum)
    }
    fn is_positive(&self) -> bool {
        self.compare(&Tracer::zero()) == Some(Ordering::Greater)
    }
    fn is_negative(&self) -> bool {
        self.compare(&Tracer::zero()) == Some(Ordering::Less)
    }
}

impl Inv for Tracer {
    type Output = Tracer;
    fn inv(self) -> Tracer {
        self.unary(Unary::Recip)
    }
}

impl Sum for Tracer {
    fn sum<I: Iterator<Item = Tracer>>(iter: I) -> Tracer {
        iter.fold(Tracer::zero(), |acc, t| acc + t)
    }
}

impl<'a> Sum<&'a Tracer> for Tracer {
    fn sum<I: Iterator<Item = &'a Tracer>>(iter: I) -> Tracer {
        iter.fold(Tracer::zero(), |acc, t| acc + *t)
    }
}

impl Product for Tracer {
    fn product<I: Iterator<Item = Tracer>>(iter: I) -> Tracer {
        iter.fold(Tracer::one(), |acc, t| acc * t)
    }
}

impl<'a> Product<&'a Tracer> for Tracer {
    fn product<I: Iterator<Item = &'a Tracer>>(iter: I) -> Tracer {
        iter.fold(Tracer::one(), |acc, t| acc * *t)
    }
}

impl FromPrimitive for Tracer {
    fn from_i64(n: i64) -> Option<Self> {
        Some(Tracer::constant(n as f64))
    }
    fn from_u64(n: u64) -> Option<Self> {
        Some(Tracer::constant(n as f64))
    }
    fn from_f64(n: f64) -> Option<Self> {
        Some(Tracer::constant(n))
    }
}

impl From<f64> for Tracer {
    fn from(c: f64) -> Self {
        Tracer::constant(c)
    }
}

impl DualStruct for Tracer {
    type Real = f64;
    type Inner = Tracer;
    fn re(&self) -> f64 {
        self.value()
    }
    fn from_inner(inner: &Tracer) -> Self {
        *inner
    }
}

impl Mappable<Tracer> for Tracer {
    type Output<O> = O;
    fn map_dual<M: Fn(Tracer) -> O, O>(self, f: M) -> O {
        f(self)
    }
}

impl fmt::Display for Tracer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.is_constant() {
            write!(f, "{}", self.value())
        } else {
            write!(f, "v{}[{}]", self.node, self.value())
        }
    }
}

/// Compares trace-point values: the branch taken is frozen into the graph.
impl PartialEq for Tracer {
    fn eq(&self, other: &Self) -> bool {
        self.compare(other) == Some(Ordering::Equal)
    }
}

impl PartialEq<f64> for Tracer {
    fn eq(&self, other: &f64) -> bool {
        self.compare(&Tracer::constant(*other)) == Some(Ordering::Equal)
    }
}

impl PartialOrd for Tracer {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        self.compare(other)
    }
}

impl PartialOrd<f64> for Tracer {
    fn partial_cmp(&self, other: &f64) -> Option<Ordering> {
        self.compare(&Tracer::constant(*other))
    }
}

impl DualNum for Tracer {
    type Primitive = f64;
    const NDERIV: usize = 0;
    type InnerDual = Tracer;

    fn from_re(re: Tracer) -> Self {
        re
    }
    fn scale(self, factor: &Tracer) -> Self {
        self * *factor
    }
    fn recip(&self) -> Self {
        self.unary(Unary::Recip)
    }
    fn powi(&self, n: i32) -> Self {
        self.powi_op(n)
    }
    fn powf(&self, n: f64) -> Self {
        self.powf_op(n)
    }
    fn sqrt(&self) -> Self {
        self.unary(Unary::Sqrt)
    }
    fn cbrt(&self) -> Self {
        self.unary(Unary::Cbrt)
    }
    fn exp(&self) -> Self {
        self.unary(Unary::Exp)
    }
    fn exp2(&self) -> Self {
        self.unary(Unary::Exp2)
    }
    fn exp_m1(&self) -> Self {
        self.unary(Unary::ExpM1)
    }
    fn ln(&self) -> Self {
        self.unary(Unary::Ln)
    }
    fn log(&self, base: f64) -> Self {
        self.log_op(base)
    }
    fn log2(&self) -> Self {
        self.unary(Unary::Log2)
    }
    fn log10(&self) -> Self {
        self.unary(Unary::Log10)
    }
    fn ln_1p(&self) -> Self {
        self.unary(Unary::Ln1p)
    }
    fn sin(&self) -> Self {
        self.unary(Unary::Sin)
    }
    fn cos(&self) -> Self {
        self.unary(Unary::Cos)
    }
    fn tan(&self) -> Self {
        self.unary(Unary::Tan)
    }
    fn sin_cos(&self) -> (Self, Self) {
        (self.unary(Unary::Sin), self.unary(Unary::Cos))
    }
    fn asin(&self) -> Self {
        self.unary(Unary::Asin)
    }
    fn acos(&self) -> Self {
        self.unary(Unary::Acos)
    }
    fn atan(&self) -> Self {
        self.unary(Unary::Atan)
    }
    fn atan2(&self, other: Self) -> Self {
        self.binary(Binary::Atan2, other)
    }
    fn sinh(&self) -> Self {
        self.unary(Unary::Sinh)
    }
    fn cosh(&self) -> Self {
        self.unary(Unary::Cosh)
    }
    fn tanh(&self) -> Self {
        self.unary(Unary::Tanh)
    }
    fn asinh(&self) -> Self {
        self.unary(Unary::Asinh)
    }
    fn acosh(&self) -> Self {
        self.unary(Unary::Acosh)
    }
    fn atanh(&self) -> Self {
        self.unary(Unary::Atanh)
    }
    /// `sin(x) / x`; the small-argument series `f64` switches to is frozen at the trace point.
    fn sph_j0(&self) -> Self {
        if self.abs().compare(&Tracer::constant(f64::EPSILON)) == Some(Ordering::Less) {
            Tracer::one() - *self * *self / 6.0
        } else {
            self.sin() / *self
        }
    }
    /// As [`DualNum::sph_j0`], the series switch is frozen at the trace point.
    fn sph_j1(&self) -> Self {
        if self.abs().compare(&Tracer::constant(f64::EPSILON)) == Some(Ordering::Less) {
            *self / 3.0
        } else {
            let (s, c) = self.sin_cos();
            let rec = self.recip();
            (s * rec - c) * rec
        }
    }
    /// As [`DualNum::sph_j0`], the series switch is frozen at the trace point.
    fn sph_j2(&self) -> Self {
        if self.abs().compare(&Tracer::constant(f64::EPSILON)) == Some(Ordering::Less) {
            *self * *self / 15.0
        } else {
            let (s, c) = self.sin_cos();
            let s2 = *self * *self;
            ((Tracer::constant(3.0) - s2) * s - *self * c * 3.0) / (*self * s2)
        }
    }
    /// Unfused `self * a + b`: a fused multiply-add without the `fma` target feature is a slow libm
    /// call, and the generic code's num-dual types do the same unfused sum.
    fn mul_add(&self, a: Self, b: Self) -> Self {
        *self * a + b
    }
}
