//! Rewards (thesis eq. 3.6 and 3.7, and the team reward), weights from the scenario. They are
//! functions of a state, so a planner can score imagined states with the same code.

use crate::control::Stick;
use crate::metrics::{formation_errors_m, swing_angles_rad};
use crate::scenario::{RewardConfig, RewardKind};
use crate::sim::state::TeamState;
use crate::sim::CableGeometry;
use rapier3d::glamx::Vec3;

/// Everything a reward needs besides the state and action.
#[derive(Debug, Clone)]
pub struct RewardModel {
    /// Kind and weights.
    pub cfg: RewardConfig,
    /// Cable anchors, for swing.
    pub cables: CableGeometry,
    /// Formation slots relative to the leader.
    pub offsets_m: Vec<[f32; 3]>,
    /// The leader's index.
    pub leader: usize,
    /// Drone collision radius, m (for the proximity term).
    pub collision_radius_m: f32,
    /// The leader's position minus the payload's in hover, m.
    pub leader_from_payload_m: Vec3,
}

impl RewardModel {
    /// The reward of a scenario for cables of the given geometry.
    pub fn new(s: &crate::scenario::Scenario, cables: CableGeometry) -> RewardModel {
        RewardModel {
            cfg: s.reward.clone(),
            cables,
            offsets_m: s.formation_offsets(),
            leader: s.team.leader,
            collision_radius_m: s.drone.collision_radius_m,
            leader_from_payload_m: crate::sim::layout::hover_layout(s)
                .map(|l| l.leader_from_payload_m)
                .unwrap_or(Vec3::ZERO),
        }
    }

    /// The reward of being in `state` with `actions` applied, for `goal_m` (higher is better, ≤ 0).
    pub fn reward(&self, state: &TeamState, actions: &[Stick], goal_m: Vec3) -> f32 {
        let c = &self.cfg;
        let leader = &state.drones[self.leader];
        let action_sq = |a: &Stick| a.to_array().iter().map(|x| x * x).sum::<f32>();
        let distance_term =
            |p: Vec3, target: Vec3| ((p - target) / c.position_scale_m).length_squared();
        let pos_term = |p: Vec3| distance_term(p, goal_m);
        // The leader to the point from which the payload would hang at the goal.
        let leader_slot_term = || {
            c.leader_weight * distance_term(leader.position_m, goal_m + self.leader_from_payload_m)
        };
        let vel_term = |v: Vec3| (v / c.velocity_scale_m_s).length_squared();
        match c.kind {
            // Eq. 3.6: −(p − p_goal)² − 0.1 v² − 0.001 u², normalized positions and velocities.
            RewardKind::Navigation => {
                -c.distance_weight * pos_term(leader.position_m)
                    - c.velocity_weight * vel_term(leader.velocity_m_s)
                    - c.action_weight * action_sq(&actions[self.leader])
            }
            // Eq. 3.7: eq. 3.6 for the carried payload's drone plus the swing of its cable; the
            // payload is what must reach the goal, and the drone's own distance to the point
            // over the goal (leader_weight) is what a short horizon sees.
            RewardKind::Payload => {
                let swing = swing_angles_rad(state, &self.cables)
                    .get(self.leader)
                    .copied()
                    .unwrap_or(0.0);
                let carried = state.carried_position_m(self.leader);
                -c.distance_weight * pos_term(carried)
                    - leader_slot_term()
                    - c.velocity_weight * vel_term(leader.velocity_m_s)
                    - c.action_weight * action_sq(&actions[self.leader])
                    - c.swing_weight * swing
            }
            // The team: payload to goal, payload speed, every action, mean swing, formation.
            RewardKind::Team => {
                let carried = state.carried_position_m(self.leader);
                let speed = state
                    .payload
                    .map(|p| p.velocity_m_s)
                    .unwrap_or(leader.velocity_m_s);
                let swings = swing_angles_rad(state, &self.cables);
                let mean_swing = if swings.is_empty() {
                    0.0
                } else {
                    swings.iter().sum::<f32>() / swings.len() as f32
                };
                let formation: f32 = formation_errors_m(state, &self.offsets_m, self.leader)
                    .iter()
                    .map(|e| e * e)
                    .sum();
                let actions_sq: f32 =
                    actions.iter().map(action_sq).sum::<f32>() / actions.len() as f32;
                let mut proximity = 0.0;
                if c.proximity_weight > 0.0 {
                    let near = 3.0 * self.collision_radius_m;
                    for (i, a) in state.drones.iter().enumerate() {
                        for b in &state.drones[i + 1..] {
                            let d = a.position_m.distance(b.position_m);
                            if d < near {
                                proximity += (1.0 - d / near).powi(2);
                            }
                        }
                    }
                }
                -c.distance_weight * pos_term(carried)
                    - leader_slot_term()
                    - c.velocity_weight * vel_term(speed)
                    - c.action_weight * actions_sq
                    - c.swing_weight * mean_swing
                    - c.formation_weight * formation / state.drones.len() as f32
                    - c.proximity_weight * proximity
            }
        }
    }
}
