//! Derived metrics of a team state: cable swing (thesis eq. 3.7), formation error, goal error.

use crate::sim::state::{rotation_from_attitude, TeamState};
use crate::sim::CableGeometry;
use rapier3d::glamx::Vec3;
use serde::{Deserialize, Serialize};

/// The metrics of one control step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepMetrics {
    /// Swing of each cable from the vertical, measured at the drone's attachment point, degrees.
    pub swing_deg: Vec<f32>,
    /// Distance of each drone from its formation slot, m (0 for the leader).
    pub formation_error_m: Vec<f32>,
    /// Distance of the carried point (payload, or leader) from the goal, m.
    pub goal_error_m: f32,
}

impl StepMetrics {
    /// The largest swing of any cable, degrees (0 without cables).
    pub fn max_swing_deg(&self) -> f32 {
        self.swing_deg.iter().copied().fold(0.0, f32::max)
    }

    /// The mean formation error over the followers, m (0 for a single drone).
    pub fn mean_follower_error_m(&self, leader: usize) -> f32 {
        let n = self.formation_error_m.len();
        if n < 2 {
            return 0.0;
        }
        let sum: f32 = self
            .formation_error_m
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != leader)
            .map(|(_, e)| e)
            .sum();
        sum / (n - 1) as f32
    }
}

/// Each cable's two ends in the world frame: (anchor on the drone, anchor on the payload).
/// Empty without a payload.
pub fn cable_anchors_world(state: &TeamState, cables: &CableGeometry) -> Vec<(Vec3, Vec3)> {
    let Some(p) = &state.payload else {
        return Vec::new();
    };
    let world_from_payload = rotation_from_attitude(p.attitude_rad);
    state
        .drones
        .iter()
        .enumerate()
        .map(|(i, d)| {
            let drone_anchor =
                d.position_m + rotation_from_attitude(d.attitude_rad) * cables.drone_anchor_m;
            let payload_anchor = p.position_m
                + world_from_payload
                    * cables
                        .payload_anchors_m
                        .get(i)
                        .copied()
                        .unwrap_or(Vec3::ZERO);
            (drone_anchor, payload_anchor)
        })
        .collect()
}

/// Swing angle of each cable, radians: the angle between the cable (from the drone's anchor down
/// to the payload's) and the downward vertical. Empty without a payload.
pub fn swing_angles_rad(state: &TeamState, cables: &CableGeometry) -> Vec<f32> {
    cable_anchors_world(state, cables)
        .into_iter()
        .map(|(drone_anchor, payload_anchor)| {
            let down = payload_anchor - drone_anchor;
            let len = down.length();
            if len < 1e-6 {
                return 0.0;
            }
            libm::acosf((-down.z / len).clamp(-1.0, 1.0))
        })
        .collect()
}

/// Distance of each drone from its slot `p_leader + offset_i`, m.
pub fn formation_errors_m(state: &TeamState, offsets_m: &[[f32; 3]], leader: usize) -> Vec<f32> {
    let lead = state.drones[leader].position_m;
    state
        .drones
        .iter()
        .zip(offsets_m)
        .map(|(d, o)| (lead + Vec3::from_array(*o) - d.position_m).length())
        .collect()
}

/// All metrics of a state.
pub fn step_metrics(
    state: &TeamState,
    cables: &CableGeometry,
    offsets_m: &[[f32; 3]],
    leader: usize,
    goal_m: Vec3,
) -> StepMetrics {
    StepMetrics {
        swing_deg: swing_angles_rad(state, cables)
            .iter()
            .map(|a| a.to_degrees())
            .collect(),
        formation_error_m: formation_errors_m(state, offsets_m, leader),
        goal_error_m: (state.carried_position_m(leader) - goal_m).length(),
    }
}
