//! Controllers: they read the observed team state and write one stick input per drone.
//!
//! - [`pid`]: per-axis PID in the drone's own yaw frame (thesis §3.4), for the leader or a single drone.
//! - [`formation`]: the leader–follower law `u_i = kp (p*_i − p_i)` (thesis table 2.3).
//! - [`team`]: the leader flies PID to the waypoint, the followers hold formation.
//! - [`teleop`]: the operator flies the leader with stick axes, the followers hold formation.
//! - [`modal`]: switches between teleop and PID live, on operator input.
//! - [`stick`]: the stick input and the map from a desired acceleration to it.

pub mod fault;
pub mod formation;
pub mod modal;
pub mod pid;
pub mod pilot;
pub mod script;
pub mod stick;
pub mod team;
pub mod teleop;

use crate::sim::state::TeamState;
use rapier3d::glamx::Vec3;
use serde::{Deserialize, Serialize};
pub use stick::{Stick, StickMapper};

/// Something that flies the team: every control step it reads the observation and writes one
/// stick input per drone. Implementations are deterministic: same inputs, same outputs.
pub trait Controller {
    /// A short name for tables and recordings (the active mode for a modal controller).
    fn name(&self) -> &'static str;
    /// Forgets all internal state (integrators) at the start of an episode.
    fn reset(&mut self);
    /// Writes one stick input per drone into `actions` for the observed `state` and `goal`.
    fn act(&mut self, state: &TeamState, goal_m: Vec3, actions: &mut [Stick]);
    /// Takes an operator input that takes effect at this step (before `act`).
    fn on_input(&mut self, _input: &OperatorInput) {}
    /// Internal signals worth recording (targets, references, integrators).
    fn diagnostics(&self) -> serde_json::Value {
        serde_json::Value::Null
    }
    /// Replay: the diagnostics recorded at the step about to be re-run, given before `act`, for
    /// a controller whose decisions depended on something outside the recording (the live
    /// planner's deadline).
    fn follow_recorded(&mut self, _diagnostics: &serde_json::Value) {}
    /// What it decided in the last `act` beyond the sticks (failures detected, cables to
    /// release, a re-formed team); taken once.
    fn take_decisions(&mut self) -> Vec<TeamDecision> {
        Vec::new()
    }
    /// The sticks that were applied after `act` (a wrapper such as [`Explore`] may have changed
    /// them): what a failure check must predict the motion from.
    fn applied(&mut self, _actions: &[Stick]) {}
}

/// Flight modes an operator can switch between (also the `--controller` values).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema, clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// The operator flies the leader.
    Teleop,
    /// The leader flies PID to the waypoint.
    Pid,
    /// The leader flies the learned model's MPC to the waypoint.
    Mpc,
}

impl Mode {
    /// The mode's name as shown and recorded.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Teleop => "teleop",
            Mode::Pid => "pid",
            Mode::Mpc => "mpc",
        }
    }
}

/// Something an operator (keyboard, script, remote command) did, recorded at the control step it
/// took effect so that replay reproduces it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum OperatorInput {
    /// A new goal for the carried point, m.
    Waypoint {
        /// The goal, m.
        goal_m: [f64; 3],
    },
    /// Switch the flight mode.
    Mode {
        /// The new mode.
        mode: Mode,
    },
    /// The operator's stick axes for the leader, each in [-1, 1] (held until the next).
    /// (f64 so that a recording's JSON gives back exactly the same values.)
    Sticks {
        /// Roll axis.
        roll: f64,
        /// Pitch axis.
        pitch: f64,
        /// Yaw-rate axis.
        yaw_rate: f64,
        /// Climb axis (0 holds altitude).
        climb: f64,
    },
    /// Centre the sticks: level and hover where the leader is.
    Hover,
    /// Fly the MPC with the learned model of this name from now on (a model learned in the
    /// session; the recording holds it as the attachment of that name).
    Model {
        /// The model's name (`model`, `model-1`, …).
        name: String,
    },
    /// A drone fails now (the dashboard's `f`): `rotor`, `power`, `cable` or `sensor`.
    Fault {
        /// The drone.
        drone: usize,
        /// What fails.
        fault: String,
    },
}

/// What a controller decided beyond the sticks in a step.
#[derive(Debug, Clone, PartialEq)]
pub enum TeamDecision {
    /// It declared a drone failed, from what it observed.
    Detected {
        /// The drone.
        drone: usize,
        /// What it saw: `no thrust`, `tumbling`, `no cable load`, `frozen sensor`.
        cause: String,
    },
    /// A drone lets go of its cable (it cannot fly and would drag the payload down).
    Release {
        /// The drone.
        drone: usize,
    },
    /// The team re-formed around the payload.
    Reformed {
        /// The drones still flying in formation.
        flying: Vec<usize>,
        /// Those of them that carry the payload.
        carrying: Vec<usize>,
        /// The leader now.
        leader: usize,
        /// The payload's weight each drone carries in hover, kg (0 for non-carriers).
        shares_kg: Vec<f32>,
    },
}

/// Exploration for data collection: wraps a controller and adds seeded, time-correlated
/// Gaussian noise to the leader's stick (followers keep their formation law), so the data
/// covers more than the smooth flights of a PID. The noise is an AR(1) process (correlation
/// time ≈ 10 control steps) of stationary deviation `std`: white noise of the same size would
/// be filtered away by the motors and the attitude loop, and the data would hold no real tilt.
pub struct Explore<C: Controller> {
    inner: C,
    leader: usize,
    std: f32,
    seed: u64,
    rng: rand_chacha::ChaCha8Rng,
    noise: [f32; 4],
}

/// Step-to-step correlation of the exploration noise.
const EXPLORE_CORRELATION: f32 = 0.9;

impl<C: Controller> Explore<C> {
    /// `inner` with noise of standard deviation `std` on the leader's stick.
    pub fn new(inner: C, leader: usize, std: f32, seed: u64) -> Explore<C> {
        use rand::SeedableRng;
        Explore {
            inner,
            leader,
            std,
            seed,
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x00e4_910e),
            noise: [0.0; 4],
        }
    }
}

impl<C: Controller> Controller for Explore<C> {
    fn name(&self) -> &'static str {
        self.inner.name()
    }

    fn reset(&mut self) {
        use rand::SeedableRng;
        self.inner.reset();
        self.seed = self.seed.wrapping_add(1);
        self.rng = rand_chacha::ChaCha8Rng::seed_from_u64(self.seed ^ 0x00e4_910e);
        self.noise = [0.0; 4];
    }

    fn act(&mut self, state: &TeamState, goal_m: Vec3, actions: &mut [Stick]) {
        self.inner.act(state, goal_m, actions);
        if self.std > 0.0 {
            let a = &mut actions[self.leader];
            let mut v = a.to_array();
            let rho = EXPLORE_CORRELATION;
            let fresh = (1.0 - rho * rho).sqrt();
            for (x, n) in v.iter_mut().zip(&mut self.noise) {
                *n = rho * *n + fresh * self.std * crate::sim::rng::standard_normal(&mut self.rng);
                *x += *n;
            }
            *a = Stick::from_array(v).clamped();
        }
    }

    fn on_input(&mut self, input: &OperatorInput) {
        self.inner.on_input(input);
    }

    fn diagnostics(&self) -> serde_json::Value {
        self.inner.diagnostics()
    }

    fn follow_recorded(&mut self, diagnostics: &serde_json::Value) {
        self.inner.follow_recorded(diagnostics);
    }

    fn take_decisions(&mut self) -> Vec<TeamDecision> {
        self.inner.take_decisions()
    }

    fn applied(&mut self, actions: &[Stick]) {
        self.inner.applied(actions);
    }
}
