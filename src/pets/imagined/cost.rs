// A lane loop reads several arrays at the same row: an index says it plainest.
#![allow(clippy::needless_range_loop)]

//! The planner's cost in lanes: each imagined step's reward ([`ImaginedTeam::add_rewards`],
//! the same terms as `reward::RewardModel`) and the terminal cost of a rollout's last state
//! ([`ImaginedTeam::add_terminal`]).

use super::*;

impl ImaginedTeam {
    /// Adds every row's reward for being in `state` with `sticks` applied to `total` (a
    /// non-finite reward counts −10⁶, as in the scalar planner).
    #[inline(always)]
    pub fn add_rewards(&self, state: &[Lane], sticks: &[Lane], goal: Vec3, total: &mut Lane) {
        let r = &self.reward;
        let c = &r.cfg;
        let mut acc = [0.0f32; LANES];
        let (lead_pos, lead_vel, _) = Self::body(state, DRONE_STATE_DIM * self.leader);
        let payload_base = DRONE_STATE_DIM * self.drones;
        let carried = if self.payload {
            Self::body(state, payload_base).0
        } else {
            lead_pos
        };
        // Which terms the kind has: the team's (mean of every action and cable, formation,
        // proximity), and the leader's slot and swing (all but navigation).
        let (team, with_slot) = match c.kind {
            RewardKind::Navigation => (false, false),
            RewardKind::Payload => (false, true),
            RewardKind::Team => (true, true),
        };
        let target = if matches!(c.kind, RewardKind::Navigation) {
            lead_pos
        } else {
            carried
        };
        let speed = if team && self.payload {
            Self::body(state, payload_base).1
        } else {
            lead_vel
        };
        let slot = goal + r.leader_from_payload_m;
        let inv_scale = 1.0 / c.position_scale_m;
        let inv_v = 1.0 / c.velocity_scale_m_s;
        for i in 0..LANES {
            let (ox, oy, oz) = (
                target.0[0][i] - goal.x,
                target.0[1][i] - goal.y,
                target.0[2][i] - goal.z,
            );
            let d = (ox * ox + oy * oy + oz * oz).sqrt() / c.precision_radius_m;
            let scaled = sq3(ox * inv_scale, oy * inv_scale, oz * inv_scale);
            let mut v = -(c.distance_weight * scaled + c.precision_weight * (1.0 - exp(-d * d)));
            if with_slot {
                let (lx, ly, lz) = (
                    lead_pos.0[0][i] - slot.x,
                    lead_pos.0[1][i] - slot.y,
                    lead_pos.0[2][i] - slot.z,
                );
                v -= c.leader_weight * sq3(lx * inv_scale, ly * inv_scale, lz * inv_scale);
            }
            let vel = sq3(
                speed.0[0][i] * inv_v,
                speed.0[1][i] * inv_v,
                speed.0[2][i] * inv_v,
            );
            acc[i] = v - c.velocity_weight * vel;
        }
        // Actions: the leader's, or the team's mean.
        let acting: Vec<usize> = if team {
            (0..self.drones).collect()
        } else {
            vec![self.leader]
        };
        let action_w = c.action_weight / acting.len() as f32;
        for &d in &acting {
            let s = &sticks[4 * d..4 * d + 4];
            for i in 0..LANES {
                acc[i] -= action_w * sq4(s[0][i], s[1][i], s[2][i], s[3][i]);
            }
        }
        if self.payload && with_slot && c.swing_weight != 0.0 {
            let cables: Vec<usize> = if team {
                (0..self.drones).collect()
            } else {
                vec![self.leader]
            };
            let w = c.swing_weight / cables.len() as f32;
            let (ppos, _, patt) = Self::body(state, payload_base);
            let drone_anchor = r.cables.drone_anchor_m;
            for &d in &cables {
                let (pos, _, att) = Self::body(state, DRONE_STATE_DIM * d);
                let payload_anchor = r.cables.payload_anchors_m.get(d).copied();
                let payload_anchor = payload_anchor.unwrap_or(Vec3::ZERO);
                for i in 0..LANES {
                    let a = rotate(att, i, drone_anchor);
                    let b = rotate(patt, i, payload_anchor);
                    let down = [
                        ppos.0[0][i] + b[0] - (pos.0[0][i] + a[0]),
                        ppos.0[1][i] + b[1] - (pos.0[1][i] + a[1]),
                        ppos.0[2][i] + b[2] - (pos.0[2][i] + a[2]),
                    ];
                    let len = sq3(down[0], down[1], down[2]).sqrt();
                    let cos = (-down[2] / len).clamp(-1.0, 1.0);
                    let swing = if len < 1e-6 { 0.0 } else { acos(cos) };
                    acc[i] -= w * swing;
                }
            }
        }
        if team && c.formation_weight != 0.0 {
            let w = c.formation_weight / self.drones as f32;
            for (d, offset) in r.offsets_m.iter().enumerate().take(self.drones) {
                let (pos, _, _) = Self::body(state, DRONE_STATE_DIM * d);
                for i in 0..LANES {
                    let e = sq3(
                        lead_pos.0[0][i] + offset[0] - pos.0[0][i],
                        lead_pos.0[1][i] + offset[1] - pos.0[1][i],
                        lead_pos.0[2][i] + offset[2] - pos.0[2][i],
                    );
                    acc[i] -= w * e;
                }
            }
        }
        if team && c.proximity_weight > 0.0 {
            let near = 3.0 * r.collision_radius_m;
            for a in 0..self.drones {
                for b in a + 1..self.drones {
                    let (pa, _, _) = Self::body(state, DRONE_STATE_DIM * a);
                    let (pb, _, _) = Self::body(state, DRONE_STATE_DIM * b);
                    for i in 0..LANES {
                        let d = sq3(
                            pa.0[0][i] - pb.0[0][i],
                            pa.0[1][i] - pb.0[1][i],
                            pa.0[2][i] - pb.0[2][i],
                        )
                        .sqrt();
                        let x = 1.0 - d / near;
                        acc[i] -= if d < near {
                            c.proximity_weight * x * x
                        } else {
                            0.0
                        };
                    }
                }
            }
        }
        self.sub_motion_cost(state, goal, &mut acc);
        for (t, a) in total.iter_mut().zip(acc) {
            *t += if a.is_finite() { a } else { -1e6 };
        }
    }

    /// `RewardModel::motion_cost` of every row, taken from `acc`: the pendulum's angle and
    /// rate, and the approach field.
    #[inline(always)]
    fn sub_motion_cost(&self, state: &[Lane], goal: Vec3, acc: &mut Lane) {
        let r = &self.reward;
        let c = &r.cfg;
        let pendulum = (c.pendulum_weight != 0.0
            || c.pendulum_rate_weight != 0.0
            || c.pendulum_excess_weight != 0.0)
            && self.payload
            && c.kind != RewardKind::Navigation;
        if pendulum {
            let inv_len_sq = 1.0 / (r.pendulum_length_m * r.pendulum_length_m);
            let mut angle = [0.0f32; LANES];
            let mut rate_sq = [0.0f32; LANES];
            self.pendulum_lanes(state, &mut angle, &mut rate_sq);
            let limit = c.pendulum_limit_deg.to_radians() + r.pendulum_limit_shift_rad;
            for i in 0..LANES {
                let excess = (angle[i] - limit).max(0.0);
                acc[i] -= c.pendulum_weight * angle[i] * angle[i]
                    + c.pendulum_rate_weight * (rate_sq[i] * inv_len_sq)
                    + c.pendulum_excess_weight * excess * excess;
            }
        }
        if c.approach_weight != 0.0 {
            let (pos, vel) = self.carried_lanes(state);
            let inv_v = 1.0 / c.velocity_scale_m_s;
            for i in 0..LANES {
                let (ex, ey, ez) = approach_error(c, &pos, &vel, goal, i);
                let e = sq3(ex * inv_v, ey * inv_v, ez * inv_v);
                acc[i] -= c.approach_weight * e;
            }
        }
    }

    /// Position and velocity lanes of what must reach the goal (`RewardModel::carried`).
    #[inline(always)]
    fn carried_lanes<'a>(&self, state: &'a [Lane]) -> (Lanes3<'a>, Lanes3<'a>) {
        let base = if self.payload && self.reward.cfg.kind != RewardKind::Navigation {
            DRONE_STATE_DIM * self.drones
        } else {
            DRONE_STATE_DIM * self.leader
        };
        let (p, v, _) = Self::body(state, base);
        (p, v)
    }

    /// Every row's pendulum (`reward::pendulum_of`): the angle from the vertical, rad, and the
    /// squared horizontal speed of the payload relative to the drones' centroid, (m/s)².
    #[inline(always)]
    fn pendulum_lanes(&self, state: &[Lane], angle: &mut Lane, rate_sq: &mut Lane) {
        let n = self.drones as f32;
        let mut c = [[0.0f32; LANES]; 3];
        let mut cv = [[0.0f32; LANES]; 2];
        for d in 0..self.drones {
            let (pos, vel, _) = Self::body(state, DRONE_STATE_DIM * d);
            for i in 0..LANES {
                for k in 0..3 {
                    c[k][i] += pos.0[k][i];
                }
                for k in 0..2 {
                    cv[k][i] += vel.0[k][i];
                }
            }
        }
        let (ppos, pvel, _) = Self::body(state, DRONE_STATE_DIM * self.drones);
        for i in 0..LANES {
            let down = [
                ppos.0[0][i] - c[0][i] / n,
                ppos.0[1][i] - c[1][i] / n,
                ppos.0[2][i] - c[2][i] / n,
            ];
            let len = sq3(down[0], down[1], down[2]).sqrt();
            let cos = (-down[2] / len).clamp(-1.0, 1.0);
            angle[i] = if len < 1e-6 { 0.0 } else { acos(cos) };
            let (rx, ry) = (pvel.0[0][i] - cv[0][i] / n, pvel.0[1][i] - cv[1][i] / n);
            rate_sq[i] = rx * rx + ry * ry;
        }
    }

    /// Adds every row's terminal reward (`RewardModel::terminal`) for ending in `state`.
    #[inline(always)]
    pub fn add_terminal(&self, state: &[Lane], goal: Vec3, total: &mut Lane) {
        let r = &self.reward;
        let c = &r.cfg;
        if c.terminal_weight == 0.0 {
            return;
        }
        let (pos, vel) = self.carried_lanes(state);
        let mut energy = [0.0f32; LANES];
        for i in 0..LANES {
            let (ex, ey, ez) = approach_error(c, &pos, &vel, goal, i);
            energy[i] = sq3(ex, ey, ez);
        }
        if self.payload && c.kind != RewardKind::Navigation {
            let mut angle = [0.0f32; LANES];
            let mut rate_sq = [0.0f32; LANES];
            self.pendulum_lanes(state, &mut angle, &mut rate_sq);
            let lift = 2.0 * r.gravity_m_s2 * r.pendulum_length_m;
            for i in 0..LANES {
                energy[i] += rate_sq[i] + lift * (1.0 - sin_cos(angle[i]).1);
            }
        }
        let w = c.terminal_weight / (c.velocity_scale_m_s * c.velocity_scale_m_s);
        for (t, e) in total.iter_mut().zip(energy) {
            let a = -w * e;
            *t += if a.is_finite() { a } else { -1e6 };
        }
    }
}

/// Row `i`'s velocity error from the approach field (`reward::approach_velocity`): the carried
/// point's velocity less the field's at its position, m/s.
#[inline(always)]
fn approach_error(
    c: &crate::scenario::RewardConfig,
    pos: &Lanes3,
    vel: &Lanes3,
    goal: Vec3,
    i: usize,
) -> (f32, f32, f32) {
    let (dx, dy, dz) = (
        goal.x - pos.0[0][i],
        goal.y - pos.0[1][i],
        goal.z - pos.0[2][i],
    );
    let d = sq3(dx, dy, dz).sqrt();
    let speed = (c.approach_gain_1_s * d).min(c.approach_speed_m_s);
    let k = if d < 1e-6 { 0.0 } else { speed / d };
    (
        vel.0[0][i] - dx * k,
        vel.0[1][i] - dy * k,
        vel.0[2][i] - dz * k,
    )
}

#[inline(always)]
fn sq4(a: f32, b: f32, c: f32, d: f32) -> f32 {
    a * a + b * b + c * c + d * d
}
