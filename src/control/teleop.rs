//! Teleoperation: the operator's stick axes fly the leader, the followers hold formation.
//!
//! Roll, pitch and yaw-rate axes pass straight to the leader's stick. The climb axis is a climb
//! rate command; centred, an altitude hold keeps the height (a keyboard cannot hold a throttle).

use super::formation::FormationLaw;
use super::pid::AxisPid;
use super::team::{formation_laws, stick_mappers};
use super::{Controller, OperatorInput, Stick, StickMapper};
use crate::scenario::Scenario;
use crate::sim::state::TeamState;
use rapier3d::glamx::Vec3;
use serde_json::json;

/// Climb rate at full climb axis, m/s.
pub const MAX_CLIMB_RATE_M_S: f32 = 1.5;

/// The teleoperation controller.
#[derive(Debug, Clone)]
pub struct TeleopController {
    leader: usize,
    axes: [f32; 4],
    altitude: AxisPid,
    hold_altitude_m: Option<f32>,
    mapper: StickMapper,
    followers: Vec<Option<FormationLaw>>,
    dt_s: f32,
}

impl TeleopController {
    /// Teleop for a scenario's team.
    pub fn new(s: &Scenario) -> TeleopController {
        TeleopController {
            leader: s.team.leader,
            axes: [0.0; 4],
            altitude: AxisPid::new(s.pid.vertical, s.pid.integral_limit_m_s2),
            hold_altitude_m: None,
            mapper: stick_mappers(s)[s.team.leader],
            followers: formation_laws(s),
            dt_s: s.world.control_dt_s,
        }
    }

    /// The operator's axes now: roll, pitch, yaw rate, climb.
    pub fn axes(&self) -> [f32; 4] {
        self.axes
    }

    /// The leader's stick for the present axes.
    fn leader_stick(&mut self, leader: &crate::sim::state::DroneState) -> Stick {
        let [roll, pitch, yaw_rate, climb] = self.axes;
        let climb_rate = climb * MAX_CLIMB_RATE_M_S;
        let z = leader.position_m.z;
        let vertical_accel = if climb.abs() > 1e-3 {
            self.hold_altitude_m = None;
            2.0 * (climb_rate - leader.velocity_m_s.z)
        } else {
            let hold = *self.hold_altitude_m.get_or_insert(z);
            self.altitude
                .update(hold - z, leader.velocity_m_s.z, self.dt_s)
        };
        let thrust = self
            .mapper
            .stick(Vec3::new(0.0, 0.0, vertical_accel), 0.0, leader)
            .throttle;
        Stick {
            roll,
            pitch,
            yaw_rate,
            throttle: thrust,
        }
        .clamped()
    }
}

impl Controller for TeleopController {
    fn name(&self) -> &'static str {
        "teleop"
    }

    fn reset(&mut self) {
        self.axes = [0.0; 4];
        self.altitude.reset();
        self.hold_altitude_m = None;
    }

    fn on_input(&mut self, input: &OperatorInput) {
        match *input {
            OperatorInput::Sticks {
                roll,
                pitch,
                yaw_rate,
                climb,
            } => {
                self.axes = [roll, pitch, yaw_rate, climb].map(|a| {
                    if a.is_finite() {
                        (a as f32).clamp(-1.0, 1.0)
                    } else {
                        0.0
                    }
                });
            }
            OperatorInput::Hover => {
                self.axes = [0.0; 4];
                self.hold_altitude_m = None;
            }
            OperatorInput::Waypoint { .. }
            | OperatorInput::Mode { .. }
            | OperatorInput::Model { .. }
            | OperatorInput::Fault { .. } => {}
        }
    }

    fn act(&mut self, state: &TeamState, _goal_m: Vec3, actions: &mut [Stick]) {
        let leader = state.drones[self.leader];
        for (i, action) in actions.iter_mut().enumerate() {
            *action = match &self.followers[i] {
                None => self.leader_stick(&leader),
                Some(law) => law.stick(&state.drones[i], &leader),
            };
        }
    }

    fn diagnostics(&self) -> serde_json::Value {
        json!({ "axes": self.axes, "hold_altitude_m": self.hold_altitude_m })
    }
}
