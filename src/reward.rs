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
            leader_from_payload_m: crate::scenario::layout::hover_layout(s)
                .map(|l| l.leader_from_payload_m)
                .unwrap_or(Vec3::ZERO),
        }
    }

    /// The reward of being in `state` with `actions` applied, for `goal_m` (higher is better, ≤ 0).
    pub fn reward(&self, state: &TeamState, actions: &[Stick], goal_m: Vec3) -> f32 {
        let c = &self.cfg;
        let leader = &state.drones[self.leader];
        let action_sq = |a: &Stick| a.to_array().iter().map(|x| x * x).sum::<f32>();
        let scaled_sq = |offset: Vec3| (offset / c.position_scale_m).length_squared();
        let pos_term = |p: Vec3| {
            let offset = p - goal_m;
            let d = offset.length() / c.precision_radius_m;
            c.distance_weight * scaled_sq(offset) + c.precision_weight * (1.0 - (-d * d).exp())
        };
        // The leader to the point from which the payload would hang at the goal.
        let leader_slot_term = || {
            c.leader_weight * scaled_sq(leader.position_m - (goal_m + self.leader_from_payload_m))
        };
        let vel_term = |v: Vec3| (v / c.velocity_scale_m_s).length_squared();
        match c.kind {
            // Eq. 3.6: −(p − p_goal)² − 0.1 v² − 0.001 u², normalized positions and velocities.
            RewardKind::Navigation => {
                -pos_term(leader.position_m)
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
                -pos_term(carried)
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
                -pos_term(carried)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Scenario;
    use crate::sim::state::state_dim;

    /// The reward of the default team at rest at the origin (payload included) for `goal`.
    fn reward_at_origin(cfg: RewardConfig, goal: Vec3) -> f32 {
        let s = Scenario {
            reward: cfg,
            ..Scenario::default()
        };
        let model = RewardModel::new(&s, CableGeometry::nominal(&s).unwrap());
        let dim = state_dim(s.team.drones, s.payload.enabled);
        let state = TeamState::from_vector(&vec![0.0; dim], s.team.drones, true).unwrap();
        let sticks = vec![Stick::from_array([0.0; 4]); s.team.drones];
        model.reward(&state, &sticks, goal)
    }

    fn navigation(distance: f32, precision: f32) -> RewardConfig {
        RewardConfig {
            kind: RewardKind::Navigation,
            distance_weight: distance,
            velocity_weight: 0.1,
            action_weight: 0.001,
            precision_weight: precision,
            precision_radius_m: 1.0,
            position_scale_m: 10.0,
            ..RewardConfig::default()
        }
    }

    #[test]
    fn navigation_is_eq_3_6_squared_normalized_distance() {
        let r = reward_at_origin(navigation(1.0, 0.0), Vec3::new(3.0, 4.0, 0.0));
        assert!((r + 0.25).abs() < 1e-6, "{r}");
    }

    #[test]
    fn precision_term_is_steep_near_the_goal_and_saturates_far_from_it() {
        let at = |d: f32| reward_at_origin(navigation(0.0, 1.0), Vec3::new(d, 0.0, 0.0));
        assert_eq!(at(0.0), 0.0);
        assert!((at(1.0) + (1.0 - (-1.0f32).exp())).abs() < 1e-6);
        assert!((at(10.0) + 1.0).abs() < 1e-6);
        // Between 0.2 and 0.4 m it changes 30 times more than the squared distance over 10 m.
        let quadratic = |d: f32| reward_at_origin(navigation(1.0, 0.0), Vec3::new(d, 0.0, 0.0));
        let steep = at(0.2) - at(0.4);
        let flat = quadratic(0.2) - quadratic(0.4);
        assert!(steep > 30.0 * flat, "{steep} vs {flat}");
    }
}
