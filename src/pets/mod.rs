//! PETS (thesis §3.3, algorithm 2): transition datasets, a probabilistic ensemble of dynamics
//! models (trained on the planner's kernel, `trainer`, or with dfdx, the reference), a
//! fixed-order matrix kernel for planning (the same bits on every
//! x86-64 path), counter-based random streams for the rollouts, and the MPC that plans the
//! leader's actions with trajectory sampling while the followers hold formation.

/// What can go wrong in learning and planning.
#[derive(Debug, thiserror::Error)]
pub enum PetsError {
    /// A dataset or model file could not be read or written, or is not what it should be.
    #[error(transparent)]
    File(#[from] tensors::TensorFileError),
    /// A flight (data collection or an MPC episode) could not start or step.
    #[error(transparent)]
    Sim(#[from] crate::sim::SimError),
    /// Settings, data or a model that do not fit (the message says which and why).
    #[error("{0}")]
    Invalid(String),
}

/// The result of a PETS operation.
pub type Result<T> = std::result::Result<T, PetsError>;

/// Returns `PetsError::Invalid` with the message unless the condition holds.
macro_rules! ensure {
    ($cond:expr, $($arg:tt)+) => {
        $crate::ensure_or!($cond, $crate::pets::PetsError::Invalid, $($arg)+)
    };
}
pub(crate) use ensure;

pub mod data_plan;
pub mod dataset;
pub mod imagined;
pub mod learn;
pub mod model;
pub mod model_error;
pub mod planner;
pub mod streams;
pub mod tensors;
pub mod trainer;
