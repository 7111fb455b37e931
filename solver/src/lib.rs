//! The Gauss-Newton shooting family of Giftthaler et al. (2018) in one solver.

pub mod dynamics;

pub use dynamics::{ContinuousModel, DiscreteDynamics};
