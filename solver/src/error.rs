//! Typed errors of the solver: bad input is reported, never panicked on.

/// What went wrong before or during a solve. Each variant names the offending element.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SolverError {
    #[error("the horizon must have at least one stage")]
    EmptyHorizon,
    #[error("{what} has {found} entries, expected {expected}")]
    WrongLength {
        what: &'static str,
        expected: usize,
        found: usize,
    },
    #[error("{what}[{stage}] is not finite (NaN or inf)")]
    NonFiniteGuess { what: &'static str, stage: usize },
    #[error("the rollout of iteration {iteration} produced a non-finite state or control at stage {stage}")]
    NonFiniteRollout { iteration: usize, stage: usize },
    #[error("the cost model of iteration {iteration} is not finite at stage {stage}")]
    NonFiniteCost { iteration: usize, stage: usize },
    #[error("{intervals} multiple-shooting intervals for {stages} stages: need 1 <= M <= N")]
    InvalidIntervals { intervals: usize, stages: usize },
    #[error(
        "the control weight R of stage {stage} is not positive definite (iteration {iteration})"
    )]
    RNotPositiveDefinite { iteration: usize, stage: usize },
    #[error("setting `{name}` = {value} is invalid: {why}")]
    InvalidSetting {
        name: &'static str,
        value: String,
        why: &'static str,
    },
    #[error("could not build the solver's thread pool: {0}")]
    ThreadPool(String),
    #[error(transparent)]
    Integrator(#[from] crate::integrator::IntegratorError),
    #[error("iterate() called before initialize()")]
    NotInitialized,
}
