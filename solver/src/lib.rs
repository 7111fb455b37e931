//! The Gauss-Newton shooting family of Giftthaler et al. (2018) in one solver.
//!
//! - [`dynamics`]: the two model interfaces, continuous ([`ContinuousModel`]) and discrete
//!   ([`DiscreteDynamics`]); [`integrator`] turns the first into the second with exact sensitivities.
//! - [`cost`]: the cost interface with its Gauss-Newton quadratic model, and a tracking cost.
//! - [`variant`]: which member of the family runs (M intervals, open or closed loop).
//! - [`lq`]: the LQ subproblem and its Riccati solution with defects.
//! - [`solver`]: Algorithm 1.
//! - [`nmpc`]: Algorithm 2, the NMPC loop split into preparation and feedback phases.

pub mod cost;
pub mod dynamics;
pub mod error;
pub mod integrator;
pub mod kernels;
pub mod lq;
pub mod nmpc;
pub mod solver;
pub mod variant;

pub use cost::{Cost, QuadraticTrackingCost, StageHessian, StageQuadratic, TerminalQuadratic};
pub use dynamics::{ContinuousModel, DiscreteDynamics, RateRows};
pub use error::SolverError;
pub use integrator::{Integrated, IntegratorError, IntegratorSettings, Scheme, Sensitivity};
pub use nmpc::{
    CycleTimes, Nmpc, NmpcError, NmpcSettings, OwnedPolicy, PolicyView, RecedingCost, Stationary,
};
pub use solver::{
    contraction_rate, InitialGuess, Iterate, IterationOutcome, IterationRecord, LineSearch,
    MeritWeight, PhaseTimes, Problem, Settings, SolveResult, Solver, Span, SpanKind, Status,
};
pub use variant::{Intervals, ParseVariantError, Partition, Variant};
