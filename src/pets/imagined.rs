//! The imagined team of a planner tile, in lanes: the followers' formation law and the reward
//! computed over all the tile's rows at once, one state value per array of [`LANES`] rows
//! (structure of arrays). The same formulas as `control::formation` and `reward`, written with
//! `fastmath`'s branch-free functions and selects, so that every loop over the lanes vectorizes
//! and gives the same bits on every instruction set (pure IEEE arithmetic, no contraction).
//! They agree with the scalar code to about 1e-6 (tested), not bit for bit: the real flight
//! keeps the scalar code, whose bits old recordings replay with.

// A lane loop reads several arrays at the same row: an index says it plainest.
#![allow(clippy::needless_range_loop)]

mod cost;

use crate::control::formation::FormationLaw;
use crate::control::pid::Reference;
use crate::control::stick::StickMapper;
use crate::control::team::LeaderLaw;
use crate::nn::fastmath::{acos, atan2, exp, sin_cos, wrap_angle};
use crate::reward::RewardModel;
use crate::scenario::RewardKind;
use crate::sim::state::DRONE_STATE_DIM;
use rapier3d::glamx::Vec3;

/// Rows in a tile, the width of every lane array.
pub const LANES: usize = 64;

/// One value of every row of a tile.
pub type Lane = [f32; LANES];

/// A position, velocity or attitude of every row: (x, y, z) lanes.
#[derive(Clone, Copy)]
struct Lanes3<'a>([&'a Lane; 3]);

/// What the lane code needs of the scenario: the team's shape, the laws and the reward.
#[derive(Debug, Clone)]
pub struct ImaginedTeam {
    drones: usize,
    leader: usize,
    payload: bool,
    /// Follower index and its law.
    followers: Vec<(usize, FormationLaw)>,
    /// The leader's heading hold: set-point and gain.
    yaw_setpoint_rad: f32,
    yaw_kp: f32,
    reward: RewardModel,
}

impl ImaginedTeam {
    /// Raises the reward's soft pendulum limit by `rad` (`RewardModel::pendulum_limit_shift_rad`).
    pub fn set_pendulum_limit_shift(&mut self, rad: f32) {
        self.reward.pendulum_limit_shift_rad = rad;
    }

    /// The team of a scenario's laws and reward.
    pub fn new(
        drones: usize,
        leader: usize,
        payload: bool,
        laws: &[Option<FormationLaw>],
        yaw_setpoint_rad: f32,
        yaw_kp: f32,
        reward: RewardModel,
    ) -> ImaginedTeam {
        ImaginedTeam {
            drones,
            leader,
            payload,
            followers: laws
                .iter()
                .enumerate()
                .filter_map(|(i, l)| l.clone().map(|l| (i, l)))
                .collect(),
            yaw_setpoint_rad,
            yaw_kp,
            reward,
        }
    }

    /// Lanes of the state values: `state[j]` is value j of every row.
    fn body(state: &[Lane], base: usize) -> (Lanes3<'_>, Lanes3<'_>, Lanes3<'_>) {
        let v = |k: usize| Lanes3([&state[base + k], &state[base + k + 1], &state[base + k + 2]]);
        (v(0), v(3), v(6))
    }

    /// The joint action of every row: the leader's planned roll, pitch and throttle
    /// (`plan[0..3]`) with its heading held, the followers' formation law. `sticks[4·d + k]` is
    /// value k (roll, pitch, yaw rate, throttle) of drone d's stick.
    /// With `base`, the leader's stick is its PID law (held integrators) tracking the
    /// reference of this step — the PID's own, plus the plan as a correction; or each row's
    /// planned reference (`LeaderReference::Rows`), the plan having made it.
    #[inline(always)]
    pub fn joint_actions(
        &self,
        state: &[Lane],
        plan: &[Lane; 3],
        base: Option<(&LeaderLaw, LeaderReference)>,
        sticks: &mut [Lane],
    ) {
        let (lead_pos, lead_vel, lead_att) = Self::body(state, DRONE_STATE_DIM * self.leader);
        {
            let out = &mut sticks[4 * self.leader..4 * self.leader + 4];
            // Roll, pitch and throttle: the plan, or the PID law plus the plan.
            if let Some((law, reference)) = base {
                let payload = self
                    .payload
                    .then(|| Self::body(state, DRONE_STATE_DIM * self.drones).1);
                leader_sticks(law, reference, lead_pos, lead_vel, lead_att, payload, out);
                // A shared reference: the plan corrects the law's stick. A planned reference
                // is the plan itself, the stick the law's.
                if let LeaderReference::Shared(_) = reference {
                    for (k, p) in [(0, 0), (1, 1), (3, 2)] {
                        for i in 0..LANES {
                            out[k][i] = (out[k][i] + plan[p][i]).clamp(-1.0, 1.0);
                        }
                    }
                }
            } else {
                for (k, p) in [(0, 0), (1, 1), (3, 2)] {
                    for i in 0..LANES {
                        out[k][i] = plan[p][i].clamp(-1.0, 1.0);
                    }
                }
            }
            let (yaw_set, kp) = (self.yaw_setpoint_rad, self.yaw_kp);
            for i in 0..LANES {
                out[2][i] = (kp * wrap_angle(yaw_set - lead_att.0[2][i])).clamp(-1.0, 1.0);
            }
        }
        for (d, law) in &self.followers {
            let (pos, vel, att) = Self::body(state, DRONE_STATE_DIM * d);
            let out = &mut sticks[4 * d..4 * d + 4];
            follower_sticks(law, pos, vel, att, lead_pos, lead_vel, out);
        }
    }
}

#[inline(always)]
fn sq3(x: f32, y: f32, z: f32) -> f32 {
    x * x + y * y + z * z
}

/// `v` turned by the attitude (roll x, pitch y, yaw z; R = Rz·Ry·Rx) of row `i`.
#[inline(always)]
fn rotate(att: Lanes3, i: usize, v: Vec3) -> [f32; 3] {
    let (sr, cr) = sin_cos(att.0[0][i]);
    let (sp, cp) = sin_cos(att.0[1][i]);
    let (sy, cy) = sin_cos(att.0[2][i]);
    // Rx then Ry then Rz.
    let (x1, y1, z1) = (v.x, cr * v.y - sr * v.z, sr * v.y + cr * v.z);
    let (x2, y2, z2) = (cp * x1 + sp * z1, y1, -sp * x1 + cp * z1);
    [cy * x2 - sy * y2, sy * x2 + cy * y2, z2]
}

/// A vector's lanes clipped to length `max` (glam's `clamp_length_max`).
#[inline(always)]
fn clamp_length(x: f32, y: f32, z: f32, max: f32) -> (f32, f32, f32) {
    let l2 = sq3(x, y, z);
    let len = l2.sqrt();
    if l2 > max * max {
        (max * (x / len), max * (y / len), max * (z / len))
    } else {
        (x, y, z)
    }
}

/// `StickMapper::stick` of row `i` for an acceleration already in the drone's yaw frame
/// (forward, left, up): roll, pitch and throttle.
#[inline(always)]
fn mapped_stick(
    m: &StickMapper,
    forward: f32,
    left: f32,
    up: f32,
    att: Lanes3,
    i: usize,
) -> [f32; 3] {
    let lift = (m.gravity_m_s2 + up).max(0.2 * m.gravity_m_s2);
    let pitch = atan2(forward, lift);
    let roll = atan2(-left * sin_cos(pitch).1, lift);
    let tilt_cos = (sin_cos(att.0[0][i]).1 * sin_cos(att.0[1][i]).1).max(0.5);
    let thrust_n = m.carried_mass_kg * lift / tilt_cos;
    [
        (roll / m.max_tilt_rad).clamp(-1.0, 1.0),
        (pitch / m.max_tilt_rad).clamp(-1.0, 1.0),
        (2.0 * thrust_n / m.max_thrust_n - 1.0).clamp(-1.0, 1.0),
    ]
}

/// What the leader's PID law tracks in a tile: the PID's own reference, the same for every row,
/// or each row's planned reference with its acceleration as feed-forward
/// (`PlannerConfig::reference_plan`).
#[derive(Clone, Copy)]
pub enum LeaderReference<'a> {
    /// One reference for every row.
    Shared(&'a Reference),
    /// Each row's reference position and velocity (x, y, z lanes) and acceleration.
    Rows {
        /// Position lanes, m.
        position: [&'a Lane; 3],
        /// Velocity lanes, m/s.
        velocity: [&'a Lane; 3],
        /// Acceleration lanes, m/s² (feed-forward).
        accel: [&'a Lane; 3],
    },
}

/// `PositionPid::stick_tracking` of the team's leader (`TeamController::act`: the reference,
/// the swing damping as feed-forward, and with a planned reference its acceleration) with its
/// integrators held, and `StickMapper::stick`, over the lanes. The yaw stick is left for the
/// caller.
#[inline(always)]
fn leader_sticks(
    law: &LeaderLaw,
    reference: LeaderReference,
    pos: Lanes3,
    vel: Lanes3,
    att: Lanes3,
    payload_vel: Option<Lanes3>,
    out: &mut [Lane],
) {
    match reference {
        LeaderReference::Shared(r) => {
            let (p, v) = (r.position_m, r.velocity_m_s);
            leader_sticks_with::<false>(
                law,
                |_| ([p.x, p.y, p.z], [v.x, v.y, v.z], [0.0; 3]),
                pos,
                vel,
                att,
                payload_vel,
                out,
            )
        }
        LeaderReference::Rows {
            position,
            velocity,
            accel,
        } => leader_sticks_with::<true>(
            law,
            |i| {
                (
                    [position[0][i], position[1][i], position[2][i]],
                    [velocity[0][i], velocity[1][i], velocity[2][i]],
                    [accel[0][i], accel[1][i], accel[2][i]],
                )
            },
            pos,
            vel,
            att,
            payload_vel,
            out,
        ),
    }
}

/// [`leader_sticks`] for a row's reference from `row(i)` (position, velocity, acceleration);
/// `FEED_FORWARD` adds the acceleration (left out, the shared reference's bits stay as they
/// were before planned references existed).
#[inline(always)]
fn leader_sticks_with<const FEED_FORWARD: bool>(
    law: &LeaderLaw,
    row: impl Fn(usize) -> ([f32; 3], [f32; 3], [f32; 3]),
    pos: Lanes3,
    vel: Lanes3,
    att: Lanes3,
    payload_vel: Option<Lanes3>,
    out: &mut [Lane],
) {
    let c = &law.pid;
    let (h, v) = (c.horizontal, c.vertical);
    let [i_fwd, i_left, i_up] = law.integral_terms_m_s2;
    let damping = if payload_vel.is_some() {
        law.swing_damping
    } else {
        0.0
    };
    let [ro, po, _, to] = out else {
        unreachable!("a stick has four values")
    };
    for i in 0..LANES {
        let (target, target_v, accel) = row(i);
        let (ex, ey, _) = clamp_length(
            target[0] - pos.0[0][i],
            target[1] - pos.0[1][i],
            0.0,
            c.max_position_error_m,
        );
        let ez = (target[2] - pos.0[2][i]).clamp(-c.max_vertical_error_m, c.max_vertical_error_m);
        let (vx, vy, vz) = (
            vel.0[0][i] - target_v[0],
            vel.0[1][i] - target_v[1],
            vel.0[2][i] - target_v[2],
        );
        let (mut fx, mut fy) = match payload_vel {
            Some(p) => (
                (p.0[0][i] - vel.0[0][i]) * damping,
                (p.0[1][i] - vel.0[1][i]) * damping,
            ),
            None => (0.0, 0.0),
        };
        if FEED_FORWARD {
            fx += accel[0];
            fy += accel[1];
        }
        let (sin_yaw, cos_yaw) = sin_cos(att.0[2][i]);
        let body = |x: f32, y: f32| (cos_yaw * x + sin_yaw * y, -sin_yaw * x + cos_yaw * y);
        let (e_f, e_l) = body(ex, ey);
        let (v_f, v_l) = body(vx, vy);
        let (ff_f, ff_l) = body(fx, fy);
        let (forward, left, _) = clamp_length(
            h.kp * e_f + i_fwd - h.kd * v_f + ff_f,
            h.kp * e_l + i_left - h.kd * v_l + ff_l,
            0.0,
            c.max_horizontal_accel_m_s2,
        );
        let mut az = v.kp * ez + i_up - v.kd * vz;
        if FEED_FORWARD {
            az += accel[2];
        }
        let az = az.clamp(-c.max_vertical_accel_m_s2, c.max_vertical_accel_m_s2);
        // The mapper's yaw frame is the drone's own, where the law's output already is.
        [ro[i], po[i], to[i]] = mapped_stick(&law.mapper, forward, left, az, att, i);
    }
}

/// `FormationLaw::stick` and `StickMapper::stick` over the lanes.
#[inline(always)]
fn follower_sticks(
    law: &FormationLaw,
    pos: Lanes3,
    vel: Lanes3,
    att: Lanes3,
    lead_pos: Lanes3,
    lead_vel: Lanes3,
    out: &mut [Lane],
) {
    let cfg = &law.cfg;
    let ff = if cfg.leader_velocity_feedforward {
        1.0
    } else {
        0.0
    };
    let o = law.offset_m;
    let [ro, po, yo, to] = out else {
        unreachable!("a stick has four values")
    };
    for i in 0..LANES {
        let u = |k: usize, off: f32| {
            (lead_pos.0[k][i] + off - pos.0[k][i]) * cfg.kp + ff * lead_vel.0[k][i]
        };
        let (ux, uy, uz) = clamp_length(u(0, o.x), u(1, o.y), u(2, o.z), cfg.max_speed_m_s);
        let (ax, ay, az) = clamp_length(
            (ux - vel.0[0][i]) * cfg.velocity_gain,
            (uy - vel.0[1][i]) * cfg.velocity_gain,
            (uz - vel.0[2][i]) * cfg.velocity_gain,
            cfg.max_accel_m_s2,
        );
        let yaw = att.0[2][i];
        let yaw_stick = (law.yaw_kp * wrap_angle(law.yaw_setpoint_rad - yaw)).clamp(-1.0, 1.0);
        let (sin_yaw, cos_yaw) = sin_cos(yaw);
        let forward = cos_yaw * ax + sin_yaw * ay;
        let left = -sin_yaw * ax + cos_yaw * ay;
        [ro[i], po[i], to[i]] = mapped_stick(&law.mapper, forward, left, az, att, i);
        yo[i] = yaw_stick;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::team::formation_laws;
    use crate::scenario::Scenario;
    use crate::sim::state::TeamState;
    use crate::sim::{CableGeometry, Stick};

    /// A team of the scenario with every row a different, plausible state.
    fn rows(s: &Scenario) -> (ImaginedTeam, Vec<Vec<f32>>) {
        let laws = formation_laws(s);
        let reward = RewardModel::new(s, CableGeometry::nominal(s).unwrap());
        let team = ImaginedTeam::new(
            s.team.drones,
            s.team.leader,
            s.payload.enabled,
            &laws,
            s.pid.yaw_setpoint_deg.to_radians(),
            s.pid.yaw.kp,
            reward,
        );
        let start = crate::sim::Simulation::new(s, 5)
            .unwrap()
            .true_state()
            .to_vector();
        let states = (0..LANES)
            .map(|i| {
                start
                    .iter()
                    .enumerate()
                    .map(|(j, v)| {
                        // A deterministic spread: up to ±0.8 m, m/s, rad around the start.
                        let w = ((i * 37 + j * 11) % 97) as f32 / 97.0 - 0.5;
                        v + 1.6 * w * if i % 3 == 0 { 1.0 } else { 0.3 }
                    })
                    .collect::<Vec<f32>>()
            })
            .map(|mut st| {
                // Some rows with two drones close enough for the proximity term.
                if s.team.drones > 1 && st[0] > start[0] {
                    for k in 0..3 {
                        st[DRONE_STATE_DIM + k] = st[k] + 0.05 * (k as f32 + 1.0);
                    }
                }
                st
            })
            .collect();
        (team, states)
    }

    fn lanes_of(states: &[Vec<f32>]) -> Vec<Lane> {
        (0..states[0].len())
            .map(|j| std::array::from_fn(|i| states[i][j]))
            .collect()
    }

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() <= 2e-5 * (1.0 + b.abs())
    }

    /// The leader's PID law in lanes is `PositionPid::stick_tracking` (integral terms off,
    /// which the lanes hold and the scalar loop would advance) with the swing damping.
    #[test]
    fn the_leader_law_in_lanes_agrees_with_the_scalar_pid() {
        for file in ["default.toml", "quad.toml", "single.toml"] {
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("scenarios")
                .join(file);
            let mut s = Scenario::from_file(&path).unwrap();
            s.pid.horizontal.ki = 0.0;
            s.pid.vertical.ki = 0.0;
            s.pid.swing_damping = 0.4;
            let (team, states) = rows(&s);
            let lanes = lanes_of(&states);
            let mut pid = crate::control::team::TeamController::new(&s);
            let goal = Vec3::new(3.0, -2.0, 2.5);
            let first = TeamState::from_vector(&states[0], s.team.drones, s.payload.enabled);
            let mut first = first.unwrap();
            let mut sticks = vec![Stick::from_array([0.0; 4]); s.team.drones];
            use crate::control::Controller;
            pid.act(&first, goal, &mut sticks);
            let law = pid.leader_law(goal).unwrap();
            // A reference further on, moving.
            let reference = law.references(6)[5];
            assert!(reference.velocity_m_s.length() > 0.0);
            let zero = [[0.0f32; LANES]; 3];
            let mut lane_sticks = vec![[0.0f32; LANES]; 4 * s.team.drones];
            team.joint_actions(
                &lanes,
                &zero,
                Some((&law, LeaderReference::Shared(&reference))),
                &mut lane_sticks,
            );
            let leader = s.team.leader;
            let mapper = crate::control::team::stick_mappers(&s)[leader];
            for (i, st) in states.iter().enumerate() {
                first.fill_from_vector(st);
                let lead = first.drones[leader];
                let damping = match &first.payload {
                    Some(p) => ((p.velocity_m_s - lead.velocity_m_s) * 0.4)
                        .truncate()
                        .extend(0.0),
                    None => Vec3::ZERO,
                };
                let want = crate::control::pid::PositionPid::new(&s.pid, mapper)
                    .stick_tracking(
                        &lead,
                        reference.position_m,
                        reference.velocity_m_s,
                        damping,
                        s.world.control_dt_s,
                    )
                    .to_array();
                for k in [0, 1, 3] {
                    let got = lane_sticks[4 * leader + k][i];
                    assert!(
                        close(got, want[k]),
                        "{file} row {i} stick {k}: {got} vs {want:?}"
                    );
                }
            }
        }
    }

    /// With each row's own planned reference, the law in lanes is `PositionPid::stick_tracking`
    /// of that reference with its acceleration added to the feed-forward (vertical too).
    #[test]
    fn the_leader_law_tracks_each_rows_planned_reference() {
        let mut s = Scenario::embedded_default();
        s.pid.horizontal.ki = 0.0;
        s.pid.vertical.ki = 0.0;
        s.pid.swing_damping = 0.3;
        let (team, states) = rows(&s);
        let lanes = lanes_of(&states);
        let mut pid = crate::control::team::TeamController::new(&s);
        let goal = Vec3::new(3.0, -2.0, 2.5);
        let mut decoded = TeamState::from_vector(&states[0], s.team.drones, true).unwrap();
        let mut sticks = vec![Stick::from_array([0.0; 4]); s.team.drones];
        use crate::control::Controller;
        pid.act(&decoded, goal, &mut sticks);
        let law = pid.leader_law(goal).unwrap();
        let lane = |f: &dyn Fn(usize) -> f32| -> Lane { std::array::from_fn(f) };
        let position: [Lane; 3] =
            std::array::from_fn(|k| lane(&|i| states[i][k] + 0.3 * ((i * 5 + k) % 7) as f32 - 0.9));
        let velocity: [Lane; 3] =
            std::array::from_fn(|k| lane(&|i| 0.2 * ((i * 3 + k) % 5) as f32 - 0.4));
        let accel: [Lane; 3] =
            std::array::from_fn(|k| lane(&|i| 0.5 * ((i + 2 * k) % 4) as f32 - 0.75));
        let planned = LeaderReference::Rows {
            position: [&position[0], &position[1], &position[2]],
            velocity: [&velocity[0], &velocity[1], &velocity[2]],
            accel: [&accel[0], &accel[1], &accel[2]],
        };
        let zero = [[0.0f32; LANES]; 3];
        let mut lane_sticks = vec![[0.0f32; LANES]; 4 * s.team.drones];
        team.joint_actions(&lanes, &zero, Some((&law, planned)), &mut lane_sticks);
        let mapper = crate::control::team::stick_mappers(&s)[s.team.leader];
        for (i, st) in states.iter().enumerate() {
            decoded.fill_from_vector(st);
            let lead = decoded.drones[s.team.leader];
            let p = decoded.payload.unwrap();
            let ff = ((p.velocity_m_s - lead.velocity_m_s) * 0.3)
                .truncate()
                .extend(0.0)
                + Vec3::new(accel[0][i], accel[1][i], accel[2][i]);
            let want = crate::control::pid::PositionPid::new(&s.pid, mapper)
                .stick_tracking(
                    &lead,
                    Vec3::new(position[0][i], position[1][i], position[2][i]),
                    Vec3::new(velocity[0][i], velocity[1][i], velocity[2][i]),
                    ff,
                    s.world.control_dt_s,
                )
                .to_array();
            for k in [0, 1, 3] {
                let got = lane_sticks[4 * s.team.leader + k][i];
                assert!(close(got, want[k]), "row {i} stick {k}: {got} vs {want:?}");
            }
        }
    }

    #[test]
    fn lanes_agree_with_the_scalar_law_and_reward() {
        let base = Scenario::embedded_default();
        let mut kinds = Vec::new();
        for kind in [
            RewardKind::Team,
            RewardKind::Payload,
            RewardKind::Navigation,
        ] {
            let mut s = base.clone();
            s.reward.kind = kind;
            s.reward.formation_weight = 0.7;
            s.reward.proximity_weight = 2.0;
            s.reward.precision_weight = 0.5;
            s.reward.pendulum_weight = 2.0;
            s.reward.pendulum_rate_weight = 0.3;
            s.reward.pendulum_excess_weight = 50.0;
            s.reward.pendulum_limit_deg = 2.0;
            s.reward.approach_weight = 0.4;
            s.reward.terminal_weight = 1.5;
            kinds.push(s);
        }
        for file in ["single.toml", "single_payload.toml", "quad.toml"] {
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("scenarios")
                .join(file);
            kinds.push(Scenario::from_file(&path).unwrap());
        }
        for s in kinds {
            let (team, states) = rows(&s);
            let lanes = lanes_of(&states);
            let plan: [Lane; 3] = std::array::from_fn(|k| {
                std::array::from_fn(|i| ((i * 7 + k * 13) % 23) as f32 / 11.0 - 1.0)
            });
            let mut sticks = vec![[0.0f32; LANES]; 4 * s.team.drones];
            team.joint_actions(&lanes, &plan, None, &mut sticks);
            let mut total = [0.0f32; LANES];
            team.add_rewards(&lanes, &sticks, Vec3::new(3.0, -2.0, 2.5), &mut total);
            let mut terminal = [0.0f32; LANES];
            team.add_terminal(&lanes, Vec3::new(3.0, -2.0, 2.5), &mut terminal);
            let laws = formation_laws(&s);
            let mut decoded =
                TeamState::from_vector(&states[0], s.team.drones, s.payload.enabled).unwrap();
            for (i, st) in states.iter().enumerate() {
                decoded.fill_from_vector(st);
                let lead = &decoded.drones[s.team.leader];
                for (d, law) in laws.iter().enumerate() {
                    let want = match law {
                        Some(law) => law.stick(&decoded.drones[d], lead).to_array(),
                        None => {
                            let yaw = crate::control::pid::wrap_angle(
                                s.pid.yaw_setpoint_deg.to_radians() - lead.attitude_rad.z,
                            );
                            Stick {
                                roll: plan[0][i],
                                pitch: plan[1][i],
                                yaw_rate: s.pid.yaw.kp * yaw,
                                throttle: plan[2][i],
                            }
                            .clamped()
                            .to_array()
                        }
                    };
                    for k in 0..4 {
                        let got = sticks[4 * d + k][i];
                        assert!(
                            close(got, want[k]),
                            "row {i} drone {d} stick {k}: {got} vs {want:?}"
                        );
                    }
                }
                let actions: Vec<Stick> = (0..s.team.drones)
                    .map(|d| Stick::from_array(std::array::from_fn(|k| sticks[4 * d + k][i])))
                    .collect();
                let want = team
                    .reward
                    .reward(&decoded, &actions, Vec3::new(3.0, -2.0, 2.5));
                assert!(
                    (total[i] - want).abs() <= 1e-4 * (1.0 + want.abs()),
                    "{:?} row {i}: reward {} vs {want}",
                    s.reward.kind,
                    total[i]
                );
                let want = team.reward.terminal(&decoded, Vec3::new(3.0, -2.0, 2.5));
                assert!(
                    (terminal[i] - want).abs() <= 1e-4 * (1.0 + want.abs()),
                    "{:?} row {i}: terminal {} vs {want}",
                    s.reward.kind,
                    terminal[i]
                );
            }
        }
    }
}
