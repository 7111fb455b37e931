//! Spatial algebra in Featherstone's style, generic over the scalar, fixed size, on the stack.
//!
//! Own small types rather than nalgebra: the expressions are written out so that a traced scalar
//! records exactly the products that are needed, and products with model constants (`f64` zeros and
//! ones of joint axes) are skipped at model level instead of being traced.
//!
//! Internally spatial vectors are (angular, linear), Featherstone's order; Pinocchio's order
//! (linear, angular) is used only at the public `q, v, tau` boundary.

use crate::Scalar;

pub type V3<T> = [T; 3];
/// Row-major 3x3 matrix, `m[row][col]`.
pub type M3<T> = [[T; 3]; 3];

#[inline]
pub fn c<T: Scalar>(x: f64) -> T {
    T::from(x)
}
#[inline]
pub fn zero<T: Scalar>() -> T {
    T::from(0.0)
}
#[inline]
pub fn zero3<T: Scalar>() -> V3<T> {
    [zero(), zero(), zero()]
}
#[inline]
pub fn add3<T: Scalar>(a: &V3<T>, b: &V3<T>) -> V3<T> {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline]
pub fn sub3<T: Scalar>(a: &V3<T>, b: &V3<T>) -> V3<T> {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
pub fn scale3<T: Scalar>(a: &V3<T>, s: T) -> V3<T> {
    [a[0] * s, a[1] * s, a[2] * s]
}
#[inline]
pub fn dot3<T: Scalar>(a: &V3<T>, b: &V3<T>) -> T {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
pub fn cross3<T: Scalar>(a: &V3<T>, b: &V3<T>) -> V3<T> {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
#[inline]
pub fn mv3<T: Scalar>(m: &M3<T>, v: &V3<T>) -> V3<T> {
    [dot3(&m[0], v), dot3(&m[1], v), dot3(&m[2], v)]
}
/// `m^T v`.
#[inline]
pub fn mtv3<T: Scalar>(m: &M3<T>, v: &V3<T>) -> V3<T> {
    [
        m[0][0] * v[0] + m[1][0] * v[1] + m[2][0] * v[2],
        m[0][1] * v[0] + m[1][1] * v[1] + m[2][1] * v[2],
        m[0][2] * v[0] + m[1][2] * v[1] + m[2][2] * v[2],
    ]
}
pub fn mm3<T: Scalar>(a: &M3<T>, b: &M3<T>) -> M3<T> {
    let mut r = [[zero(); 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            r[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    r
}
/// `a b^T`.
pub fn mmt3<T: Scalar>(a: &M3<T>, b: &M3<T>) -> M3<T> {
    let mut r = [[zero(); 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            r[i][j] = dot3(&a[i], &b[j]);
        }
    }
    r
}
pub fn transpose3<T: Scalar>(a: &M3<T>) -> M3<T> {
    [
        [a[0][0], a[1][0], a[2][0]],
        [a[0][1], a[1][1], a[2][1]],
        [a[0][2], a[1][2], a[2][2]],
    ]
}
pub fn madd3<T: Scalar>(a: &M3<T>, b: &M3<T>) -> M3<T> {
    let mut r = *a;
    for i in 0..3 {
        for j in 0..3 {
            r[i][j] += b[i][j];
        }
    }
    r
}
pub fn identity3<T: Scalar>() -> M3<T> {
    let (o, z) = (c::<T>(1.0), zero::<T>());
    [[o, z, z], [z, o, z], [z, z, o]]
}
/// `[a]x`, the cross-product matrix.
pub fn skew<T: Scalar>(a: &V3<T>) -> M3<T> {
    let z = zero::<T>();
    [[z, -a[2], a[1]], [a[2], z, -a[0]], [-a[1], a[0], z]]
}
/// `R S R^T` for symmetric `S`, filling the lower triangle from the upper one.
pub fn rotate_sym<T: Scalar>(r: &M3<T>, s: &M3<T>) -> M3<T> {
    let rs = mm3(r, s);
    let mut out = [[zero(); 3]; 3];
    for i in 0..3 {
        for j in i..3 {
            out[i][j] = dot3(&rs[i], &r[j]);
            out[j][i] = out[i][j];
        }
    }
    out
}

pub fn lift3<T: Scalar>(a: &[f64; 3]) -> V3<T> {
    [c(a[0]), c(a[1]), c(a[2])]
}
pub fn lift33<T: Scalar>(a: &[[f64; 3]; 3]) -> M3<T> {
    [lift3(&a[0]), lift3(&a[1]), lift3(&a[2])]
}

/// Sum of `x_k * c_k` over the non-zero model constants `c_k`; a `±1` is an addition, not a
/// product, so a traced scalar sees only the arithmetic that matters.
pub fn dot_const<T: Scalar>(cst: &[f64; 3], x: &V3<T>) -> T {
    let mut acc: Option<T> = None;
    for k in 0..3 {
        let ck = cst[k];
        if ck == 0.0 {
            continue;
        }
        acc = Some(match acc {
            None if ck == 1.0 => x[k],
            None if ck == -1.0 => -x[k],
            None => x[k] * ck,
            Some(a) if ck == 1.0 => a + x[k],
            Some(a) if ck == -1.0 => a - x[k],
            Some(a) => a + x[k] * ck,
        });
    }
    acc.unwrap_or_else(zero)
}

/// `s * cst` with products by zero or one of the model constant skipped.
pub fn scale_const<T: Scalar>(cst: &[f64; 3], s: T) -> V3<T> {
    let f = |ck: f64| {
        if ck == 0.0 {
            zero()
        } else if ck == 1.0 {
            s
        } else if ck == -1.0 {
            -s
        } else {
            s * ck
        }
    };
    [f(cst[0]), f(cst[1]), f(cst[2])]
}

/// `k0 + sum_k x_k c_k` with model constants `k0, c_k`, skipping zero and unit products.
pub fn affine_const<T: Scalar>(k0: f64, terms: &[(T, f64)]) -> T {
    let mut acc: Option<T> = if k0 != 0.0 { Some(c(k0)) } else { None };
    for &(x, ck) in terms {
        if ck == 0.0 {
            continue;
        }
        let term = if ck == 1.0 {
            x
        } else if ck == -1.0 {
            -x
        } else {
            x * ck
        };
        acc = Some(match acc {
            None => term,
            Some(a) if ck == -1.0 => a - x,
            Some(a) => a + term,
        });
    }
    acc.unwrap_or_else(zero)
}

/// Spatial motion vector (angular velocity, linear velocity of the frame origin).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Motion<T> {
    pub ang: V3<T>,
    pub lin: V3<T>,
}

/// Spatial force vector (moment about the frame origin, force), dual to [`Motion`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Force<T> {
    pub ang: V3<T>,
    pub lin: V3<T>,
}

impl<T: Scalar> Motion<T> {
    pub fn zero() -> Self {
        Motion {
            ang: zero3(),
            lin: zero3(),
        }
    }
    pub fn add(&self, o: &Self) -> Self {
        Motion {
            ang: add3(&self.ang, &o.ang),
            lin: add3(&self.lin, &o.lin),
        }
    }
    /// Motion cross product `self x m`.
    pub fn cross_motion(&self, m: &Motion<T>) -> Motion<T> {
        Motion {
            ang: cross3(&self.ang, &m.ang),
            lin: add3(&cross3(&self.ang, &m.lin), &cross3(&self.lin, &m.ang)),
        }
    }
    /// Force cross product `self x* f`.
    pub fn cross_force(&self, f: &Force<T>) -> Force<T> {
        Force {
            ang: add3(&cross3(&self.ang, &f.ang), &cross3(&self.lin, &f.lin)),
            lin: cross3(&self.ang, &f.lin),
        }
    }
    /// `f . m`, power.
    pub fn dot(&self, f: &Force<T>) -> T {
        dot3(&self.ang, &f.ang) + dot3(&self.lin, &f.lin)
    }
}

impl<T: Scalar> Force<T> {
    pub fn zero() -> Self {
        Force {
            ang: zero3(),
            lin: zero3(),
        }
    }
    pub fn add(&self, o: &Self) -> Self {
        Force {
            ang: add3(&self.ang, &o.ang),
            lin: add3(&self.lin, &o.lin),
        }
    }
    pub fn sub(&self, o: &Self) -> Self {
        Force {
            ang: sub3(&self.ang, &o.ang),
            lin: sub3(&self.lin, &o.lin),
        }
    }
    /// `f . m`, power.
    pub fn dot_motion(&self, m: &Motion<T>) -> T {
        dot3(&self.ang, &m.ang) + dot3(&self.lin, &m.lin)
    }
    pub fn scale(&self, s: T) -> Self {
        Force {
            ang: scale3(&self.ang, s),
            lin: scale3(&self.lin, s),
        }
    }
}

/// Rigid transform `aMb` in Pinocchio's convention: `rot` maps b coordinates to a coordinates and
/// `pos` is b's origin in a. `act` maps vectors expressed in b to a, `inv_act` the other way.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transform<T> {
    pub rot: M3<T>,
    pub pos: V3<T>,
}

impl<T: Scalar> Transform<T> {
    pub fn identity() -> Self {
        Transform {
            rot: identity3(),
            pos: zero3(),
        }
    }
    pub fn lift(x: &Transform<f64>) -> Self {
        Transform {
            rot: lift33(&x.rot),
            pos: lift3(&x.pos),
        }
    }
    /// `aMc = aMb * bMc`.
    pub fn compose(&self, o: &Transform<T>) -> Transform<T> {
        Transform {
            rot: mm3(&self.rot, &o.rot),
            pos: add3(&self.pos, &mv3(&self.rot, &o.pos)),
        }
    }
    /// `a p = R b p + pos`.
    pub fn act_point(&self, p: &V3<T>) -> V3<T> {
        add3(&mv3(&self.rot, p), &self.pos)
    }
    pub fn act_motion(&self, m: &Motion<T>) -> Motion<T> {
        let ang = mv3(&self.rot, &m.ang);
        let lin = add3(&mv3(&self.rot, &m.lin), &cross3(&self.pos, &ang));
        Motion { ang, lin }
    }
    pub fn inv_act_motion(&self, m: &Motion<T>) -> Motion<T> {
        Motion {
            ang: mtv3(&self.rot, &m.ang),
            lin: mtv3(&self.rot, &sub3(&m.lin, &cross3(&self.pos, &m.ang))),
        }
    }
    pub fn act_force(&self, f: &Force<T>) -> Force<T> {
        let lin = mv3(&self.rot, &f.lin);
        let ang = add3(&mv3(&self.rot, &f.ang), &cross3(&self.pos, &lin));
        Force { ang, lin }
    }
    pub fn inv_act_force(&self, f: &Force<T>) -> Force<T> {
        Force {
            ang: mtv3(&self.rot, &sub3(&f.ang, &cross3(&self.pos, &f.lin))),
            lin: mtv3(&self.rot, &f.lin),
        }
    }
}

impl Transform<f64> {
    /// URDF origin: translation `xyz`, rotation `Rz(yaw) Ry(pitch) Rx(roll)`.
    pub fn from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Self {
        let (sr, cr) = rpy[0].sin_cos();
        let (sp, cp) = rpy[1].sin_cos();
        let (sy, cy) = rpy[2].sin_cos();
        let rot = [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ];
        Transform { rot, pos: xyz }
    }
}

/// Rigid-body spatial inertia about the frame origin: mass `m`, first moment `h = m c` and
/// rotational inertia `i` about the origin. This form adds and transforms without dividing by the
/// mass, so massless merged links are harmless.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Inertia<T> {
    pub mass: T,
    pub h: V3<T>,
    pub i: M3<T>,
}

impl<T: Scalar> Inertia<T> {
    pub fn zero() -> Self {
        Inertia {
            mass: zero(),
            h: zero3(),
            i: [[zero(); 3]; 3],
        }
    }
    pub fn lift(x: &Inertia<f64>) -> Self {
        Inertia {
            mass: c(x.mass),
            h: lift3(&x.h),
            i: lift33(&x.i),
        }
    }
    /// From mass, centre of mass and rotational inertia about the centre of mass.
    pub fn from_com(mass: T, com: V3<T>, i_com: M3<T>) -> Self {
        let h = scale3(&com, mass);
        let sc = skew(&com);
        let mut i = i_com;
        // I_O = I_C - m [c]x [c]x
        let cc = mm3(&sc, &sc);
        for r in 0..3 {
            for k in 0..3 {
                i[r][k] -= cc[r][k] * mass;
            }
        }
        Inertia { mass, h, i }
    }
    pub fn add(&self, o: &Self) -> Self {
        Inertia {
            mass: self.mass + o.mass,
            h: add3(&self.h, &o.h),
            i: madd3(&self.i, &o.i),
        }
    }
    /// `I v`: moment `I_O w + h x v`, force `m v - h x w`.
    pub fn mul_motion(&self, m: &Motion<T>) -> Force<T> {
        Force {
            ang: add3(&mv3(&self.i, &m.ang), &cross3(&self.h, &m.lin)),
            lin: sub3(&scale3(&m.lin, self.mass), &cross3(&self.h, &m.ang)),
        }
    }
    /// The inertia of a body known in frame b, expressed in frame a, given `aMb`.
    pub fn act(&self, x: &Transform<T>) -> Inertia<T> {
        let hr = mv3(&x.rot, &self.h);
        let p = &x.pos;
        let mut i = rotate_sym(&x.rot, &self.i);
        // I' = R I R^T - [h_r]x[p]x - [p]x[h_r]x - m [p]x[p]x
        let (sp, sh) = (skew(p), skew(&hr));
        let a = mm3(&sh, &sp);
        let pp = mm3(&sp, &sp);
        for r in 0..3 {
            for k in 0..3 {
                i[r][k] = i[r][k] - a[r][k] - a[k][r] - pp[r][k] * self.mass;
            }
        }
        Inertia {
            mass: self.mass,
            h: add3(&hr, &scale3(p, self.mass)),
            i,
        }
    }
}

/// Symmetric 6x6 spatial inertia `[[A, B], [B^T, C]]` (blocks for (angular, linear)), as needed for
/// articulated and composite inertias.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sym6<T> {
    pub a: M3<T>,
    pub b: M3<T>,
    pub c: M3<T>,
}

impl<T: Scalar> Sym6<T> {
    pub fn from_inertia(x: &Inertia<T>) -> Self {
        let z = zero::<T>();
        let m = x.mass;
        Sym6 {
            a: x.i,
            b: skew(&x.h),
            c: [[m, z, z], [z, m, z], [z, z, m]],
        }
    }
    pub fn add(&self, o: &Self) -> Self {
        Sym6 {
            a: madd3(&self.a, &o.a),
            b: madd3(&self.b, &o.b),
            c: madd3(&self.c, &o.c),
        }
    }
    pub fn mul_motion(&self, m: &Motion<T>) -> Force<T> {
        Force {
            ang: add3(&mv3(&self.a, &m.ang), &mv3(&self.b, &m.lin)),
            lin: add3(&mtv3(&self.b, &m.ang), &mv3(&self.c, &m.lin)),
        }
    }
    /// `I S` for a constant joint motion subspace `S = (s_ang, s_lin)`.
    pub fn mul_const_motion(&self, s_ang: &[f64; 3], s_lin: &[f64; 3]) -> Force<T> {
        let bt = transpose3(&self.b);
        let col = |m: &M3<T>, s: &[f64; 3], r: usize| dot_const(s, &m[r]);
        let mut ang = zero3();
        let mut lin = zero3();
        for r in 0..3 {
            ang[r] = sum_nonzero(s_ang, s_lin, col(&self.a, s_ang, r), col(&self.b, s_lin, r));
            lin[r] = sum_nonzero(s_ang, s_lin, col(&bt, s_ang, r), col(&self.c, s_lin, r));
        }
        Force { ang, lin }
    }
    /// `self - u u^T / d` (articulated-inertia update of a one-degree-of-freedom joint).
    pub fn sub_outer(&self, u: &Force<T>, dinv: T) -> Self {
        let mut out = *self;
        let un = scale3(&u.ang, dinv);
        let uf = scale3(&u.lin, dinv);
        for r in 0..3 {
            for k in 0..3 {
                out.a[r][k] -= un[r] * u.ang[k];
                out.b[r][k] -= un[r] * u.lin[k];
                out.c[r][k] -= uf[r] * u.lin[k];
            }
        }
        out
    }
    /// The inertia expressed in frame a, given `aMb` (it was expressed in b): `X* I X^{-1}`.
    pub fn act(&self, x: &Transform<T>) -> Self {
        let r = &x.rot;
        let a1 = rotate_sym(r, &self.a);
        let b1 = mmt3(&mm3(r, &self.b), r);
        let c1 = rotate_sym(r, &self.c);
        let p = skew(&x.pos);
        // [[1, P], [0, 1]] [[A1, B1], [B1^T, C1]] [[1, 0], [-P, 1]]
        let pb1t = mmt3(&p, &b1); // P B1^T
        let pc1 = mm3(&p, &c1); // P C1
        let b = madd3(&b1, &pc1); // B1 + P C1
        let bp = mm3(&b, &p); // (B1 + P C1) P
        let mut a = a1;
        for i in 0..3 {
            for j in i..3 {
                a[i][j] = a1[i][j] + pb1t[i][j] - bp[i][j];
                if j > i {
                    a[j][i] = a[i][j];
                }
            }
        }
        Sym6 { a, b, c: c1 }
    }
    /// Dense 6x6 in (angular, linear) order.
    pub fn to_dense(self) -> [[T; 6]; 6] {
        let mut m = [[zero(); 6]; 6];
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] = self.a[i][j];
                m[i][j + 3] = self.b[i][j];
                m[j + 3][i] = self.b[i][j];
                m[i + 3][j + 3] = self.c[i][j];
            }
        }
        m
    }
}

/// `x + y`, where `x` or `y` is known (from the constants) to be a structural zero.
fn sum_nonzero<T: Scalar>(s_ang: &[f64; 3], s_lin: &[f64; 3], x: T, y: T) -> T {
    let ang_zero = s_ang.iter().all(|&v| v == 0.0);
    let lin_zero = s_lin.iter().all(|&v| v == 0.0);
    match (ang_zero, lin_zero) {
        (true, _) => y,
        (_, true) => x,
        _ => x + y,
    }
}
