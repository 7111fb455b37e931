//! The Gauss-Newton shooting family of Giftthaler et al. (2018) in one solver.

pub mod dynamics;
pub mod integrator;

pub use dynamics::{ContinuousModel, DiscreteDynamics};
pub use integrator::{Integrated, IntegratorError, IntegratorSettings, Scheme, Sensitivity};
