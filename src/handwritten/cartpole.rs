//! The cart-pole of `gnms_codegen::models::CartPole` (same equations, same default parameters) with its
//! Jacobians derived and written by hand: the baseline the generated code is benchmarked and checked
//! against.
//!
//! State x = (p, theta, p', theta'), control u = (F). With s = sin theta, c = cos theta, w = theta',
//! D = m_c + m_p s^2:
//!
//! p''     = N1 / D,        N1 = F + m_p s (l w^2 + g c)
//! theta'' = N2 / (l D),    N2 = -F c - m_p l w^2 c s - (m_c + m_p) g s
//!
//! and by the quotient rule, with dD/dtheta = 2 m_p s c:
//! dN1/dtheta = m_p (l w^2 c + g (c^2 - s^2)), dN1/dw = 2 m_p l s w, dN1/dF = 1,
//! dN2/dtheta = F s - m_p l w^2 (c^2 - s^2) - (m_c + m_p) g c, dN2/dw = -2 m_p l w c s, dN2/dF = -c.

use gnms_solver::ContinuousModel;
use nalgebra::{SMatrix, SVector};

/// Hand-written cart-pole; `Default` matches `gnms_codegen::models::CartPole::default()`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CartPole {
    pub cart_mass: f64,
    pub pole_mass: f64,
    pub length: f64,
    pub gravity: f64,
}

impl Default for CartPole {
    fn default() -> Self {
        CartPole {
            cart_mass: 1.0,
            pole_mass: 0.5,
            length: 0.5,
            gravity: 9.81,
        }
    }
}

impl ContinuousModel<4, 1> for CartPole {
    fn f(&self, x: &SVector<f64, 4>, u: &SVector<f64, 1>) -> SVector<f64, 4> {
        let (mc, mp, l, g) = (self.cart_mass, self.pole_mass, self.length, self.gravity);
        let (s, c) = x[1].sin_cos();
        let (w, f) = (x[3], u[0]);
        let d = mc + mp * s * s;
        let n1 = f + mp * s * (l * w * w + g * c);
        let n2 = -f * c - mp * l * w * w * c * s - (mc + mp) * g * s;
        SVector::from([x[2], w, n1 / d, n2 / (l * d)])
    }

    fn f_jac(
        &self,
        x: &SVector<f64, 4>,
        u: &SVector<f64, 1>,
        a_c: &mut SMatrix<f64, 4, 4>,
        b_c: &mut SMatrix<f64, 4, 1>,
    ) -> SVector<f64, 4> {
        let (mc, mp, l, g) = (self.cart_mass, self.pole_mass, self.length, self.gravity);
        let (s, c) = x[1].sin_cos();
        let (w, f) = (x[3], u[0]);
        let w2 = w * w;
        let d = mc + mp * s * s;
        let dd = 2.0 * mp * s * c;
        let n1 = f + mp * s * (l * w2 + g * c);
        let n2 = -f * c - mp * l * w2 * c * s - (mc + mp) * g * s;
        let c2s2 = c * c - s * s;
        let dn1_dth = mp * (l * w2 * c + g * c2s2);
        let dn1_dw = 2.0 * mp * l * s * w;
        let dn2_dth = f * s - mp * l * w2 * c2s2 - (mc + mp) * g * c;
        let dn2_dw = -2.0 * mp * l * w * c * s;
        let inv_d = 1.0 / d;
        let inv_d2 = inv_d * inv_d;
        a_c.fill(0.0);
        a_c[(0, 2)] = 1.0;
        a_c[(1, 3)] = 1.0;
        a_c[(2, 1)] = (dn1_dth * d - n1 * dd) * inv_d2;
        a_c[(2, 3)] = dn1_dw * inv_d;
        a_c[(3, 1)] = (dn2_dth * d - n2 * dd) * inv_d2 / l;
        a_c[(3, 3)] = dn2_dw * inv_d / l;
        b_c[(0, 0)] = 0.0;
        b_c[(1, 0)] = 0.0;
        b_c[(2, 0)] = inv_d;
        b_c[(3, 0)] = -c * inv_d / l;
        SVector::from([x[2], w, n1 * inv_d, n2 * inv_d / l])
    }

    /// x = (cart position, pole angle, their rates).
    fn positions(&self) -> usize {
        2
    }
}
