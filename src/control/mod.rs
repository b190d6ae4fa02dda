//! Controllers: they read the observed team state and write one stick input per drone.
//!
//! - [`pid`]: per-axis PID in the drone's own yaw frame (thesis §3.4), for the leader or a single drone.
//! - [`formation`]: the leader–follower law `u_i = kp (p*_i − p_i)` (thesis table 2.3).
//! - [`team`]: the leader flies PID to the waypoint, the followers hold formation.
//! - [`stick`]: the stick input and the map from a desired acceleration to it.

pub mod formation;
pub mod pid;
pub mod stick;
pub mod team;

use crate::sim::state::TeamState;
use rapier3d::glamx::Vec3;
pub use stick::{Stick, StickMapper};

/// Something that flies the team: every control step it reads the observation and writes one
/// stick input per drone. Implementations are deterministic: same inputs, same outputs.
pub trait Controller {
    /// A short name for tables and recordings.
    fn name(&self) -> &'static str;
    /// Forgets all internal state (integrators) at the start of an episode.
    fn reset(&mut self);
    /// Writes one stick input per drone into `actions` for the observed `state` and `goal`.
    fn act(&mut self, state: &TeamState, goal_m: Vec3, actions: &mut [Stick]);
}
