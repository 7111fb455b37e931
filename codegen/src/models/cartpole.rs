//! A cart-pole written as an ODE: a point mass on a massless rod, hinged on a cart pushed by a force.
//!
//! State x = (p, theta, p', theta') with the cart position p and the pole angle theta (0 = hanging down),
//! control u = (F) the horizontal force on the cart. Frictionless; the equations of motion are the
//! standard ones obtained from the Lagrangian (e.g. Tedrake, *Underactuated Robotics*, ch. 3):
//!
//! p''     = (F + m_p s (l theta'^2 + g c)) / (m_c + m_p s^2)
//! theta'' = (-F c - m_p l theta'^2 c s - (m_c + m_p) g s) / (l (m_c + m_p s^2))
//!
//! with s = sin theta, c = cos theta. It is branch-free, so tracing it is exact everywhere.

use crate::{GenericModel, Scalar};

/// Cart-pole parameters (SI units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CartPole {
    /// Cart mass m_c.
    pub cart_mass: f64,
    /// Pole (tip) mass m_p.
    pub pole_mass: f64,
    /// Pole length l.
    pub length: f64,
    /// Gravity g.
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

impl GenericModel for CartPole {
    fn name(&self) -> &str {
        "cartpole"
    }
    fn nx(&self) -> usize {
        4
    }
    fn nu(&self) -> usize {
        1
    }
    /// x = (cart position, pole angle, their rates).
    fn positions(&self) -> usize {
        2
    }
    fn eval<T: Scalar>(&self, x: &[T], u: &[T], xdot: &mut [T]) {
        let (mc, mp, l, g) = (self.cart_mass, self.pole_mass, self.length, self.gravity);
        let (s, c) = x[1].sin_cos();
        let w2 = x[3] * x[3];
        let den = s * s * mp + mc;
        xdot[0] = x[2];
        xdot[1] = x[3];
        xdot[2] = (u[0] + s * (w2 * l + c * g) * mp) / den;
        xdot[3] = (-(u[0] * c) - w2 * c * s * (mp * l) - s * ((mc + mp) * g)) / (den * l);
    }
}
