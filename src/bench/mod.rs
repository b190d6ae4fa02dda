//! `skyhaul bench`: each measurement in its own file — simulation speed (`simulation`),
//! recording cost (`recording`), the bus (`bus`), the machine's peaks (`peak`), planning
//! (`planning`) and live MPC (`live_mpc`). Wall time is measured here, outside the simulation
//! and the controllers.

use crate::control::team::TeamController;
use crate::episode::{episode_seed, run_episode};
use crate::nn::cpu::CpuInfo;
use crate::scenario::Scenario;
use serde::Serialize;
use std::time::Instant;

mod bus;
mod live_mpc;
mod peak;
mod planning;
mod recording;
mod simulation;

pub use bus::*;
pub use live_mpc::*;
pub use peak::*;
pub use planning::*;
pub use recording::*;
pub use simulation::*;

/// Why a measurement could not be made.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// A flight could not start or step.
    #[error(transparent)]
    Sim(#[from] crate::sim::SimError),
    /// A session failed.
    #[error(transparent)]
    Session(#[from] crate::session::SessionError),
    /// A recording could not be written.
    #[error(transparent)]
    Record(#[from] crate::record::RecordError),
    /// A recording could not be read back.
    #[error(transparent)]
    Read(#[from] crate::record::reader::ReadError),
    /// A recording did not replay.
    #[error(transparent)]
    Replay(#[from] crate::record::RecordingError),
    /// The planner or the training failed.
    #[error(transparent)]
    Pets(#[from] crate::pets::PetsError),
    /// The bus could not be opened.
    #[error(transparent)]
    Bus(#[from] crate::bus::BusError),
    /// A temporary file could not be written.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// Anything else, said in words.
    #[error("{0}")]
    Other(String),
}
