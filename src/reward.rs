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
    /// The distance from the drones' centroid down to the payload in hover, m: the pendulum's
    /// length (1 without a payload).
    pub pendulum_length_m: f32,
    /// Gravitational acceleration, m/s².
    pub gravity_m_s2: f32,
    /// Added to `pendulum_limit_deg`, rad: a planner's allowance for the payload's static lean
    /// in a steady wind (`PlannerConfig::lean_limit`); 0 otherwise.
    pub pendulum_limit_shift_rad: f32,
}

/// The line from the drones' centroid to the payload, m (the pendulum's string). None without
/// a payload.
pub fn pendulum_down(state: &TeamState) -> Option<Vec3> {
    let p = state.payload.as_ref()?;
    let n = state.drones.len() as f32;
    let centroid = state.drones.iter().map(|d| d.position_m).sum::<Vec3>() / n;
    Some(p.position_m - centroid)
}

/// The payload's pendulum under the whole team: its angle from the vertical (from the drones'
/// centroid, rad) and its horizontal velocity relative to the centroid, m/s. None without a
/// payload.
pub fn pendulum_of(state: &TeamState) -> Option<(f32, Vec3)> {
    let p = state.payload.as_ref()?;
    let n = state.drones.len() as f32;
    let centroid_v = state.drones.iter().map(|d| d.velocity_m_s).sum::<Vec3>() / n;
    let down = pendulum_down(state)?;
    let len = down.length();
    let angle = if len < 1e-6 {
        0.0
    } else {
        libm::acosf((-down.z / len).clamp(-1.0, 1.0))
    };
    let rel = p.velocity_m_s - centroid_v;
    Some((angle, Vec3::new(rel.x, rel.y, 0.0)))
}

/// The approach field's velocity at `from` for `goal_m`: toward the goal at `gain` × the
/// distance, at most `top_speed`.
pub fn approach_velocity(from: Vec3, goal_m: Vec3, gain: f32, top_speed: f32) -> Vec3 {
    let to_go = goal_m - from;
    let d = to_go.length();
    if d < 1e-6 {
        return Vec3::ZERO;
    }
    to_go * ((gain * d).min(top_speed) / d)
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
            pendulum_length_m: crate::scenario::layout::hover_layout(s)
                .ok()
                .and_then(|l| {
                    let n = l.drone_positions_m.len() as f32;
                    let centroid = l.drone_positions_m.iter().copied().sum::<Vec3>() / n;
                    l.payload_position_m.map(|p| centroid.distance(p))
                })
                .filter(|l| *l > 1e-3)
                .unwrap_or(1.0),
            gravity_m_s2: s.world.gravity_m_s2,
            pendulum_limit_shift_rad: 0.0,
        }
    }

    /// The terms every kind shares beyond its own: the pendulum's angle and rate (with a
    /// payload, all but navigation) and the approach field, as a cost (≥ 0).
    fn motion_cost(&self, state: &TeamState, goal_m: Vec3) -> f32 {
        let c = &self.cfg;
        let mut cost = 0.0;
        let pendulum = c.pendulum_weight != 0.0
            || c.pendulum_rate_weight != 0.0
            || c.pendulum_excess_weight != 0.0;
        if pendulum && c.kind != RewardKind::Navigation {
            if let Some((angle, rel)) = pendulum_of(state) {
                let rate_sq =
                    rel.length_squared() / (self.pendulum_length_m * self.pendulum_length_m);
                let limit = c.pendulum_limit_deg.to_radians() + self.pendulum_limit_shift_rad;
                let excess = (angle - limit).max(0.0);
                cost += c.pendulum_weight * angle * angle
                    + c.pendulum_rate_weight * rate_sq
                    + c.pendulum_excess_weight * excess * excess;
            }
        }
        if c.approach_weight != 0.0 {
            let (p, v) = self.carried(state);
            let want = approach_velocity(p, goal_m, c.approach_gain_1_s, c.approach_speed_m_s);
            cost += c.approach_weight * ((v - want) / c.velocity_scale_m_s).length_squared();
        }
        cost
    }

    /// Position and velocity of what must reach the goal: the payload, or the leader for
    /// navigation and without a payload.
    fn carried(&self, state: &TeamState) -> (Vec3, Vec3) {
        match (&state.payload, self.cfg.kind) {
            (Some(p), RewardKind::Team | RewardKind::Payload) => (p.position_m, p.velocity_m_s),
            _ => {
                let l = &state.drones[self.leader];
                (l.position_m, l.velocity_m_s)
            }
        }
    }

    /// A planner's terminal reward for ending its horizon in `state` with the goal at `goal_m`
    /// (≤ 0): minus `terminal_weight` × (the squared difference of the carried point's velocity
    /// from the approach field's + the pendulum's squared relative speed + 2 g ℓ (1 − cos θ))
    /// over `velocity_scale_m_s`²: twice the kinetic energy it has beyond the field's — all of
    /// it at the goal — and the pendulum's energy, per unit mass, normalized. What is left to
    /// damp after the horizon.
    pub fn terminal(&self, state: &TeamState, goal_m: Vec3) -> f32 {
        let c = &self.cfg;
        if c.terminal_weight == 0.0 {
            return 0.0;
        }
        let (p, v) = self.carried(state);
        let field = approach_velocity(p, goal_m, c.approach_gain_1_s, c.approach_speed_m_s);
        let mut energy = (v - field).length_squared();
        if c.kind != RewardKind::Navigation {
            if let Some((angle, rel)) = pendulum_of(state) {
                energy += rel.length_squared()
                    + 2.0 * self.gravity_m_s2 * self.pendulum_length_m * (1.0 - libm::cosf(angle));
            }
        }
        -c.terminal_weight * energy / (c.velocity_scale_m_s * c.velocity_scale_m_s)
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
        let motion = self.motion_cost(state, goal_m);
        -motion
            + match c.kind {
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

    /// The default weights with the transport terms (the swing planner's) off: the terms
    /// these tests look at alone.
    fn plain() -> RewardConfig {
        RewardConfig {
            precision_weight: 1.0,
            precision_radius_m: 1.0,
            pendulum_weight: 0.0,
            pendulum_rate_weight: 0.0,
            pendulum_excess_weight: 0.0,
            pendulum_limit_deg: 90.0,
            approach_weight: 0.0,
            terminal_weight: 0.0,
            ..RewardConfig::default()
        }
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
            ..plain()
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
    #[test]
    fn the_pendulum_limit_is_free_below_it_and_quadratic_above() {
        // Drones at the origin, the payload 2 m down and `x` m aside: a known angle.
        let cost = |x: f32, cfg: &RewardConfig| {
            let s = Scenario {
                reward: cfg.clone(),
                ..Scenario::default()
            };
            let model = RewardModel::new(&s, CableGeometry::nominal(&s).unwrap());
            let dim = state_dim(s.team.drones, s.payload.enabled);
            let mut state = TeamState::from_vector(&vec![0.0; dim], s.team.drones, true).unwrap();
            state.payload.as_mut().unwrap().position_m = Vec3::new(x, 0.0, -2.0);
            let goal = state.payload.as_ref().unwrap().position_m;
            model.motion_cost(&state, goal)
        };
        let limited = RewardConfig {
            pendulum_excess_weight: 100.0,
            pendulum_limit_deg: 10.0,
            ..plain()
        };
        let below = 2.0 * 9f32.to_radians().tan();
        assert_eq!(cost(below, &limited), 0.0);
        let above = 2.0 * 20f32.to_radians().tan();
        let want = 100.0 * 10f32.to_radians().powi(2);
        assert!(
            (cost(above, &limited) - want).abs() < 1e-3 * want,
            "{}",
            cost(above, &limited)
        );
        // The plain angle term, for comparison: θ² everywhere.
        let plain = RewardConfig {
            pendulum_weight: 1.0,
            ..plain()
        };
        let want = 20f32.to_radians().powi(2);
        assert!((cost(above, &plain) - want).abs() < 1e-3 * want);
    }

    #[test]
    fn a_limit_shift_moves_where_the_excess_starts() {
        let s = Scenario {
            reward: RewardConfig {
                pendulum_excess_weight: 100.0,
                pendulum_limit_deg: 10.0,
                ..plain()
            },
            ..Scenario::default()
        };
        let mut model = RewardModel::new(&s, CableGeometry::nominal(&s).unwrap());
        let dim = state_dim(s.team.drones, s.payload.enabled);
        let mut state = TeamState::from_vector(&vec![0.0; dim], s.team.drones, true).unwrap();
        let at = |deg: f32| Vec3::new(2.0 * deg.to_radians().tan(), 0.0, -2.0);
        state.payload.as_mut().unwrap().position_m = at(13.0);
        let goal = state.payload.as_ref().unwrap().position_m;
        assert!(model.motion_cost(&state, goal) > 0.0);
        model.pendulum_limit_shift_rad = 5f32.to_radians();
        assert_eq!(
            model.motion_cost(&state, goal),
            0.0,
            "13° is under 10° + 5°"
        );
        state.payload.as_mut().unwrap().position_m = at(20.0);
        let want = 100.0 * 5f32.to_radians().powi(2);
        let got = model.motion_cost(&state, goal);
        assert!((got - want).abs() < 1e-3 * want, "{got} vs {want}");
    }
}
