//! `skyhaul bench`: each measurement in its own file — simulation speed (`simulation`),
//! recording cost (`recording`), the bus (`bus`), the machine's peaks (`peak`), planning
//! (`planning`) and live MPC (`live_mpc`). Wall time is measured here, outside the simulation
//! and the controllers. A measurement that cannot be made says why (`anyhow`, for the CLI).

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
pub mod subscribers;

pub use bus::*;
pub use live_mpc::*;
pub use peak::*;
pub use planning::*;
pub use recording::*;
pub use simulation::*;
