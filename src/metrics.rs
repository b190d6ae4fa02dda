//! Derived metrics of a team state: cable swing (thesis eq. 3.7), formation error, goal error,
//! the payload's pendulum angle under the team; and the transport metrics of a whole episode
//! (settle time, pendulum, tail speed), accumulated step by step by [`TransportTracker`].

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
    /// The payload's pendulum angle: between the vertical and the line from the centroid of
    /// the drones holding it to the payload, degrees (0 without a payload). Unlike the cables'
    /// swing it leaves out their static splay: a payload hanging still under its team reads 0.
    pub pendulum_deg: f32,
    /// Speed of the carried point, m/s.
    pub carried_speed_m_s: f32,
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

/// The payload's pendulum angle, radians: the angle between the downward vertical and the line
/// from the centroid of the drones in `holding` to the payload's centre. `None` without a
/// payload or with no drone holding it.
pub fn pendulum_angle_rad(state: &TeamState, holding: &[bool]) -> Option<f32> {
    let p = state.payload.as_ref()?;
    let (sum, count) = state
        .drones
        .iter()
        .zip(holding)
        .filter(|(_, h)| **h)
        .fold((Vec3::ZERO, 0usize), |(s, c), (d, _)| {
            (s + d.position_m, c + 1)
        });
    if count == 0 {
        return None;
    }
    let down = p.position_m - sum / count as f32;
    let len = down.length();
    if len < 1e-6 {
        return Some(0.0);
    }
    Some(libm::acosf((-down.z / len).clamp(-1.0, 1.0)))
}

/// All metrics of a state; `holding[i]` says whether drone i still holds the payload.
pub fn step_metrics(
    state: &TeamState,
    cables: &CableGeometry,
    offsets_m: &[[f32; 3]],
    leader: usize,
    goal_m: Vec3,
    holding: &[bool],
) -> StepMetrics {
    let carried_velocity = match &state.payload {
        Some(p) => p.velocity_m_s,
        None => state.drones[leader].velocity_m_s,
    };
    StepMetrics {
        swing_deg: swing_angles_rad(state, cables)
            .iter()
            .map(|a| a.to_degrees())
            .collect(),
        formation_error_m: formation_errors_m(state, offsets_m, leader),
        goal_error_m: (state.carried_position_m(leader) - goal_m).length(),
        pendulum_deg: pendulum_angle_rad(state, holding)
            .unwrap_or(0.0)
            .to_degrees(),
        carried_speed_m_s: carried_velocity.length(),
    }
}

/// Seconds at the end of an episode over which [`Transport::tail_speed_rms_m_s`] is taken.
pub const TAIL_S: f64 = 5.0;

/// How an episode delivered its payload: how soon it settled at the goal, how much it swung
/// under the team and how still it hung at the end.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default)]
pub struct Transport {
    /// The earliest time after which the carried point stayed within the settle radius of the
    /// goal to the episode's end, s; the episode's full length if it never did (or it ended
    /// in a failure).
    pub settle_s: f64,
    /// Largest pendulum angle of the payload under the team, degrees.
    #[schemars(with = "Option<f32>")]
    pub pendulum_max_deg: f32,
    /// RMS of the pendulum angle over the episode, degrees.
    #[schemars(with = "Option<f32>")]
    pub pendulum_rms_deg: f32,
    /// RMS of the carried point's speed over the last 5 s, m/s.
    #[schemars(with = "Option<f32>")]
    pub tail_speed_rms_m_s: f32,
    /// RMS of the carried point's distance from the goal over the episode, m.
    #[schemars(with = "Option<f32>")]
    pub payload_rms_error_m: f32,
}

/// Accumulates [`Transport`] one control step at a time (memory bounded by the tail's steps).
#[derive(Debug, Clone)]
pub struct TransportTracker {
    settle_radius_m: f32,
    dt_s: f64,
    tail_steps: usize,
    /// Simulated time after the last step that ended outside the settle radius, s.
    last_outside_s: f64,
    /// Whether the last step ended inside.
    inside: bool,
    steps: u64,
    pendulum_max_deg: f32,
    pendulum_sq_sum: f64,
    error_sq_sum: f64,
    /// Squared speeds of the last `tail_steps` steps.
    tail: std::collections::VecDeque<f64>,
}

impl TransportTracker {
    /// A tracker for an episode with control period `dt_s` and settle radius `settle_radius_m`.
    pub fn new(settle_radius_m: f32, dt_s: f64) -> TransportTracker {
        TransportTracker {
            settle_radius_m,
            dt_s,
            tail_steps: ((TAIL_S / dt_s).round() as usize).max(1),
            last_outside_s: 0.0,
            inside: false,
            steps: 0,
            pendulum_max_deg: 0.0,
            pendulum_sq_sum: 0.0,
            error_sq_sum: 0.0,
            tail: std::collections::VecDeque::new(),
        }
    }

    /// Adds a step's metrics (non-finite ones are skipped); `time_s` is the time after it.
    pub fn add(&mut self, m: &StepMetrics, time_s: f64) {
        if !(m.goal_error_m.is_finite()
            && m.pendulum_deg.is_finite()
            && m.carried_speed_m_s.is_finite())
        {
            self.inside = false;
            self.last_outside_s = time_s;
            return;
        }
        self.steps += 1;
        self.inside = m.goal_error_m < self.settle_radius_m;
        if !self.inside {
            self.last_outside_s = time_s;
        }
        self.pendulum_max_deg = self.pendulum_max_deg.max(m.pendulum_deg);
        self.pendulum_sq_sum += (m.pendulum_deg as f64).powi(2);
        self.error_sq_sum += (m.goal_error_m as f64).powi(2);
        self.tail.push_back((m.carried_speed_m_s as f64).powi(2));
        if self.tail.len() > self.tail_steps {
            self.tail.pop_front();
        }
    }

    /// The settle time now: when the carried point last left the radius, s (`None` while it
    /// is outside).
    pub fn settled_since_s(&self) -> Option<f64> {
        self.inside.then_some(self.last_outside_s)
    }

    /// The episode's transport metrics; `length_s` is what `settle_s` reads where the payload
    /// did not settle, and `failed` says the episode ended in a failure (then it did not).
    pub fn finish(&self, length_s: f64, failed: bool) -> Transport {
        let mean = |sum: f64, n: usize| if n > 0 { (sum / n as f64).sqrt() } else { 0.0 };
        Transport {
            settle_s: match self.settled_since_s() {
                Some(t) if !failed => t,
                _ => length_s,
            },
            pendulum_max_deg: self.pendulum_max_deg,
            pendulum_rms_deg: mean(self.pendulum_sq_sum, self.steps as usize) as f32,
            tail_speed_rms_m_s: mean(self.tail.iter().sum(), self.tail.len()) as f32,
            payload_rms_error_m: mean(self.error_sq_sum, self.steps as usize) as f32,
        }
    }

    /// The control period it was made for, s.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::state::{DroneState, PayloadState};

    fn drone(p: Vec3) -> DroneState {
        DroneState {
            position_m: p,
            velocity_m_s: Vec3::ZERO,
            attitude_rad: Vec3::ZERO,
            body_rates_rad_s: Vec3::ZERO,
        }
    }

    fn team(drones: &[Vec3], payload: Vec3) -> TeamState {
        TeamState {
            drones: drones.iter().map(|p| drone(*p)).collect(),
            payload: Some(PayloadState {
                position_m: payload,
                velocity_m_s: Vec3::ZERO,
                attitude_rad: Vec3::ZERO,
            }),
        }
    }

    fn step(error: f32, pendulum: f32, speed: f32) -> StepMetrics {
        StepMetrics {
            swing_deg: vec![],
            formation_error_m: vec![],
            goal_error_m: error,
            pendulum_deg: pendulum,
            carried_speed_m_s: speed,
        }
    }

    /// A triangle's splayed cables read no pendulum; a payload 1 m aside of 1 m below reads
    /// 45°; a drone that let go leaves the centroid.
    #[test]
    fn the_pendulum_is_measured_from_the_centroid_of_the_holding_drones() {
        let corners = [
            Vec3::new(1.0, 0.0, 3.0),
            Vec3::new(-0.5, 0.866, 3.0),
            Vec3::new(-0.5, -0.866, 3.0),
        ];
        let hanging = team(&corners, Vec3::new(0.0, 0.0, 1.0));
        let all = [true; 3];
        assert!(pendulum_angle_rad(&hanging, &all).unwrap().abs() < 1e-6);
        let aside = team(&corners, Vec3::new(1.0, 0.0, 2.0));
        let a = pendulum_angle_rad(&aside, &all).unwrap();
        assert!((a.to_degrees() - 45.0).abs() < 1e-4, "{}", a.to_degrees());
        // Only the second drone holds: the payload √3 m aside of it, 1 m below.
        let one = pendulum_angle_rad(&aside, &[false, true, false]).unwrap();
        assert!(
            (one.to_degrees() - 60.0).abs() < 1e-3,
            "{}",
            one.to_degrees()
        );
        assert_eq!(pendulum_angle_rad(&aside, &[false; 3]), None);
        let mut free = aside.clone();
        free.payload = None;
        assert_eq!(pendulum_angle_rad(&free, &all), None);
    }

    /// Settle time is when the carried point last left the radius; leaving at the very end, or
    /// a failure, reads the episode's length.
    #[test]
    fn settle_time_is_the_last_exit_from_the_radius() {
        let dt = 0.05;
        let fly = |errors: &[f32], failed: bool| {
            let mut t = TransportTracker::new(0.2, dt);
            for (k, e) in errors.iter().enumerate() {
                t.add(&step(*e, 0.0, 0.0), (k + 1) as f64 * dt);
            }
            t.finish(errors.len() as f64 * dt, failed).settle_s
        };
        // Outside for 3 steps, in, out once at step 6, then in to the end: settled at 0.3 s.
        let errors = [1.0, 0.5, 0.3, 0.1, 0.1, 0.25, 0.1, 0.1, 0.1, 0.1];
        assert!((fly(&errors, false) - 0.30).abs() < 1e-12);
        assert!((fly(&errors, true) - 0.5).abs() < 1e-12);
        // Never outside: settled from the start.
        assert_eq!(fly(&[0.1; 5], false), 0.0);
        // Outside at the end: never settled.
        assert!((fly(&[0.1, 0.1, 0.3], false) - 0.15).abs() < 1e-12);
        // The radius is exclusive, as the success radius is.
        assert!((fly(&[0.2, 0.1], false) - 0.05).abs() < 1e-12);
    }

    /// RMS values of known series: a constant pendulum, a ramp of errors, and a tail of the
    /// last 5 s only.
    #[test]
    fn rms_values_and_the_tail_over_the_last_five_seconds() {
        let dt = 0.5;
        let mut t = TransportTracker::new(0.2, dt);
        // 20 steps (10 s): speed 3 m/s for the first 10, then 4 m/s; pendulum 2° then 6°.
        for k in 0..20 {
            let (speed, pendulum) = if k < 10 { (3.0, 2.0) } else { (4.0, 6.0) };
            t.add(
                &step(if k % 2 == 0 { 1.0 } else { 3.0 }, pendulum, speed),
                (k + 1) as f64 * dt,
            );
        }
        let r = t.finish(10.0, false);
        assert!((r.tail_speed_rms_m_s - 4.0).abs() < 1e-6, "{r:?}");
        assert!((r.pendulum_rms_deg - 20f32.sqrt()).abs() < 1e-5, "{r:?}");
        assert_eq!(r.pendulum_max_deg, 6.0);
        assert!((r.payload_rms_error_m - 5f32.sqrt()).abs() < 1e-5, "{r:?}");
        assert_eq!(r.settle_s, 10.0);
        // Shorter than the tail: the tail is the whole episode.
        let mut short = TransportTracker::new(0.2, dt);
        for (k, v) in [3.0f32, 4.0].iter().enumerate() {
            short.add(&step(0.0, 0.0, *v), (k + 1) as f64 * dt);
        }
        assert!((short.finish(1.0, false).tail_speed_rms_m_s - 12.5f32.sqrt()).abs() < 1e-6);
        // A non-finite step counts as outside and is left out of the means.
        let mut nan = TransportTracker::new(0.2, dt);
        nan.add(&step(0.1, 1.0, 1.0), 0.5);
        nan.add(&step(f32::NAN, 1.0, 1.0), 1.0);
        let r = nan.finish(1.0, false);
        assert_eq!((r.settle_s, r.pendulum_rms_deg), (1.0, 1.0));
    }
}
