//! The scenario's sections, one type each (`[team]`, `[drone]`, … `[failover]`, the faults):
//! their fields with units; each section's defaults are the embedded `default.toml`'s.

use serde::{Deserialize, Serialize};

/// The team's response to a failed drone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FailoverConfig {
    /// A drone declared unable to fly lets go of its cable (else it hangs on and drags).
    pub release_failed_drone: bool,
}

impl FailoverConfig {
    pub(super) fn is_default(&self) -> bool {
        *self == FailoverConfig::default()
    }
}

/// What fails.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FaultKindConfig {
    /// One rotor of the drone to zero thrust.
    Rotor,
    /// The drone's total power loss: every rotor stops.
    Power,
    /// The drone's cable snaps (the joint is removed).
    Cable,
    /// The drone's observation freezes for `duration_s`.
    Sensor,
    /// One of rotor, power and cable, drawn per episode.
    Any,
}

/// One failure to inject: a drone (or one drawn per episode), at a time or at a time drawn
/// from a window, from the episode's own random stream.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultConfig {
    /// What fails.
    pub kind: FaultKindConfig,
    /// Which drone (left out: drawn per episode, the leader included).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drone: Option<usize>,
    /// When, s after the episode start (or `window_s`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub at_s: Option<f32>,
    /// When, drawn uniformly from `[from, to]` s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window_s: Option<[f32; 2]>,
    /// rotor: which of the four (left out: drawn).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rotor: Option<usize>,
    /// sensor: how long the observation stays frozen, s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub duration_s: Option<f32>,
}

/// Team size, leader, formation and start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TeamConfig {
    /// Number of drones, 1 to 8.
    pub drones: usize,
    /// Index of the leader drone.
    pub leader: usize,
    /// Each drone's slot relative to the leader, world frame, metres (one per drone; the leader's
    /// is zero). Empty: a regular polygon of radius `formation_radius_m` is generated.
    pub formation_offsets_m: Vec<[f32; 3]>,
    /// Radius of the generated polygon formation, metres (used when the offsets are empty).
    pub formation_radius_m: f32,
    /// Where the carried point (the payload, or the leader when there is none) starts, hovering.
    pub start_position_m: [f32; 3],
}

/// One quadrotor: body, rotors and the onboard attitude controller behind the stick input.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DroneConfig {
    /// Mass, kg.
    pub mass_kg: f32,
    /// Distance from the centre to each rotor, m (X configuration).
    pub arm_length_m: f32,
    /// Principal moments of inertia about body x, y, z, kg·m².
    pub inertia_kg_m2: [f32; 3],
    /// Largest thrust of one rotor, N.
    pub rotor_max_thrust_n: f32,
    /// Smallest thrust of one rotor, N (idle).
    pub rotor_min_thrust_n: f32,
    /// First-order motor lag time constant, s.
    pub motor_time_constant_s: f32,
    /// Reaction torque per newton of thrust, N·m/N (sign alternates between rotors).
    pub yaw_moment_per_thrust_m: f32,
    /// Linear aerodynamic drag, N per m/s of airspeed.
    pub drag_n_s_per_m: f32,
    /// Radius of the collision sphere, m.
    pub collision_radius_m: f32,
    /// Roll/pitch angle at full stick, degrees.
    pub max_tilt_deg: f32,
    /// Yaw rate at full stick, degrees/s.
    pub max_yaw_rate_deg_s: f32,
    /// Attitude loop stiffness, 1/s² (angular acceleration per radian of error).
    pub attitude_kp: f32,
    /// Attitude loop damping, 1/s (angular acceleration per rad/s of body rate).
    pub attitude_kd: f32,
    /// Yaw-rate loop gain, 1/s.
    pub yaw_rate_kp: f32,
}

impl DroneConfig {
    /// Total thrust of the four rotors at full throttle, N.
    pub fn max_total_thrust_n(&self) -> f32 {
        4.0 * self.rotor_max_thrust_n
    }
}

/// The carried payload: a box hanging from the cables.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PayloadConfig {
    /// Whether there is a payload at all.
    pub enabled: bool,
    /// Mass, kg.
    pub mass_kg: f32,
    /// Full size of the box along x, y, z, m.
    pub size_m: [f32; 3],
    /// Linear aerodynamic drag, N per m/s of airspeed.
    pub drag_n_s_per_m: f32,
    /// Cable attachment points in the payload frame, one per drone, m. Empty: on the top face's
    /// edge, towards each drone's slot.
    pub attachment_points_m: Vec<[f32; 3]>,
}

/// The cables: rope joints, taut when stretched to their length, slack otherwise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CableConfig {
    /// Cable length, m.
    pub length_m: f32,
    /// Attachment point on each drone, drone frame, m.
    pub drone_attachment_m: [f32; 3],
}

/// Gravity, time steps, bounds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldConfig {
    /// Gravitational acceleration, m/s² (pointing down, −z).
    pub gravity_m_s2: f32,
    /// Physics time step, s.
    pub physics_dt_s: f32,
    /// Control period (controllers act, stick input held between), s; a multiple of the physics step.
    pub control_dt_s: f32,
    /// Lower corner of the flight volume, m. Leaving it ends the episode.
    pub bounds_min_m: [f32; 3],
    /// Upper corner of the flight volume, m.
    pub bounds_max_m: [f32; 3],
    /// A drone touching the ground faster than this crashes, m/s.
    pub crash_speed_m_s: f32,
    /// Velocity solver iterations of the physics engine.
    pub solver_iterations: usize,
}

/// Wind: a mean plus an Ornstein–Uhlenbeck gust per axis, uniform in space.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WindConfig {
    /// Whether there is wind.
    pub enabled: bool,
    /// Mean wind velocity, m/s.
    pub mean_m_s: [f32; 3],
    /// Stationary standard deviation of the gust per axis, m/s (vertical is a third of it).
    pub gust_std_m_s: f32,
    /// Correlation time of the gusts, s.
    pub correlation_time_s: f32,
}

/// Gaussian noise on what the controllers observe (the truth is kept for metrics).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorNoiseConfig {
    /// Whether observations are noisy.
    pub enabled: bool,
    /// Position noise, m.
    pub position_std_m: f32,
    /// Velocity noise, m/s.
    pub velocity_std_m_s: f32,
    /// Attitude noise, degrees.
    pub attitude_std_deg: f32,
    /// Body-rate noise, degrees/s.
    pub rate_std_deg_s: f32,
}

/// Per-episode randomization of physical parameters (uniform, ± fraction of nominal).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RandomizationConfig {
    /// Whether parameters are randomized.
    pub enabled: bool,
    /// Drone mass spread, fraction.
    pub drone_mass_fraction: f32,
    /// Payload mass spread, fraction.
    pub payload_mass_fraction: f32,
    /// Cable length spread, fraction.
    pub cable_length_fraction: f32,
}

/// Episode length and success rule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeConfig {
    /// Episode length in simulated seconds.
    pub duration_s: f32,
    /// The carried point counts as arrived within this distance of the goal, m.
    pub success_radius_m: f32,
    /// ... held for this long, s.
    pub success_hold_s: f32,
    /// The carried point has settled once it stays within this distance of the goal to the
    /// episode's end, m (the transport metric `settle_s`).
    pub settle_radius_m: f32,
    /// End the episode as soon as it has succeeded (otherwise fly on to the time-out).
    pub stop_on_success: bool,
}

/// Where the carried point is to go: a list of waypoints (cycled per episode) or a box to draw from.
/// Without a `[goal]` section the default box is used; a `[goal]` section gives one or the other.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoalConfig {
    /// Fixed waypoints, m; episode k flies to waypoint k mod len.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub waypoints_m: Vec<[f32; 3]>,
    /// Lower corner of the random waypoint box, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub box_min_m: Option<[f32; 3]>,
    /// Upper corner of the random waypoint box, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub box_max_m: Option<[f32; 3]>,
}

/// Seeds. Episode k of a run with seed S uses seed S + k for all its streams.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SeedConfig {
    /// Base seed (overridden by `--seed`).
    pub base: u64,
}

/// Which reward the episode scores.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RewardKind {
    /// Thesis eq. 3.6: distance, velocity and action penalties of the leader.
    Navigation,
    /// Thesis eq. 3.7: eq. 3.6 plus the leader's cable swing.
    Payload,
    /// The team: payload to goal, payload velocity, actions, swing of all cables, formation.
    Team,
}

/// Reward function and weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardConfig {
    /// Which reward.
    pub kind: RewardKind,
    /// Weight of the squared normalized distance to the goal.
    pub distance_weight: f32,
    /// Weight of the squared normalized velocity.
    pub velocity_weight: f32,
    /// Weight of the squared action (stick input).
    pub action_weight: f32,
    /// Weight of the swing angle, per radian.
    pub swing_weight: f32,
    /// Weight of the squared formation error, per m².
    pub formation_weight: f32,
    /// Weight of drones coming close to each other (team reward): per pair closer than three
    /// collision radii, (1 − distance / 3r)². Lets a planner see collisions coming.
    pub proximity_weight: f32,
    /// Weight of the leader's squared normalized distance to its slot over the goal (team and
    /// payload rewards): the point where it holds the payload at the goal. The leader answers a stick at
    /// once where the payload follows seconds later, so this is what a short planning horizon
    /// sees.
    pub leader_weight: f32,
    /// Weight of the precision term, 1 − exp(−(d / precision_radius_m)²) with d the distance
    /// of what must reach the goal (the payload, or the drone for navigation): steep within about
    /// a radius of the goal, where the squared distance over `position_scale_m` is nearly flat
    /// and a sampling planner cannot tell a good final approach from a poor one.
    pub precision_weight: f32,
    /// Radius of the precision term, m.
    pub precision_radius_m: f32,
    /// Distances are divided by this before squaring, m.
    pub position_scale_m: f32,
    /// Velocities are divided by this before squaring, m/s.
    pub velocity_scale_m_s: f32,
    /// Weight of the payload's squared pendulum angle under the team (from the drones'
    /// centroid, the static splay left out), per rad².
    pub pendulum_weight: f32,
    /// Weight of the pendulum's squared rate: the payload's horizontal velocity relative to the
    /// drones' centroid over the hover pendulum length, per (rad/s)².
    pub pendulum_rate_weight: f32,
    /// Weight of the pendulum angle's squared excess over `pendulum_limit_deg`, per rad²: a soft
    /// limit on the swing, free below it.
    pub pendulum_excess_weight: f32,
    /// Where `pendulum_excess_weight` starts, degrees.
    pub pendulum_limit_deg: f32,
    /// Weight of the carried point's squared velocity error (over `velocity_scale_m_s`) from an
    /// approach field: toward the goal at `approach_gain_1_s` × its distance, at most
    /// `approach_speed_m_s` — fast far away, slowing to rest at the goal.
    pub approach_weight: f32,
    /// The approach field's top speed, m/s.
    pub approach_speed_m_s: f32,
    /// The approach field's speed per metre of distance near the goal, 1/s.
    pub approach_gain_1_s: f32,
    /// A planner's terminal cost, at the end of its horizon only (not in an episode's return):
    /// the carried point's kinetic energy plus the pendulum's energy relative to the team, per
    /// unit mass, over ½ `velocity_scale_m_s`².
    pub terminal_weight: f32,
}

/// Gains of one PID loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PidGains {
    /// Proportional gain.
    pub kp: f32,
    /// Integral gain.
    pub ki: f32,
    /// Derivative gain (on the measured rate).
    pub kd: f32,
}

/// PID controller of the leader (or the single drone), per axis in the drone's yaw frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PidConfig {
    /// Forward and lateral axes: error in m → desired acceleration in m/s².
    pub horizontal: PidGains,
    /// Vertical axis: error in m → desired acceleration in m/s².
    pub vertical: PidGains,
    /// Yaw: error in rad → yaw-rate stick.
    pub yaw: PidGains,
    /// Horizontal position error is clipped to this length before the P term, m (bounds the
    /// cruise speed to about kp/kd times it).
    pub max_position_error_m: f32,
    /// Vertical position error is clipped to this, m (bounds the climb and descent speed).
    pub max_vertical_error_m: f32,
    /// Desired horizontal acceleration is clipped to this, m/s² (bounds the tilt).
    pub max_horizontal_accel_m_s2: f32,
    /// Desired vertical acceleration is clipped to this, m/s².
    pub max_vertical_accel_m_s2: f32,
    /// Integral terms are clipped to this, m/s².
    pub integral_limit_m_s2: f32,
    /// Yaw the leader holds, degrees.
    pub yaw_setpoint_deg: f32,
    /// Outer loop of the team: integral gain on the payload's error, 1/s (moves the leader's target).
    pub payload_ki: f32,
    /// Largest correction of the leader's target by the payload loop, m.
    pub payload_correction_limit_m: f32,
    /// Swing damping: leader acceleration per m/s of payload velocity relative to it, 1/s.
    pub swing_damping: f32,
    /// The leader's reference moves toward the target no faster than this, m/s.
    pub reference_speed_m_s: f32,
    /// ... and speeds up and slows down no harder than this, m/s² (a gentle start keeps the
    /// payload from lagging behind and swinging).
    pub reference_accel_m_s2: f32,
}

/// Leader–follower formation: followers track `p*_i = p_leader + offset_i` with
/// `u_i = kp (p*_i − p_i)` read as a desired velocity (thesis table 2.3), flown by a velocity loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FormationConfig {
    /// Position gain of the formation law, 1/s.
    pub kp: f32,
    /// Add the leader's velocity to the law (consensus feed-forward).
    pub leader_velocity_feedforward: bool,
    /// Velocity loop: desired acceleration per m/s of velocity error, 1/s.
    pub velocity_gain: f32,
    /// Desired follower speed is clipped to this, m/s.
    pub max_speed_m_s: f32,
    /// Desired follower acceleration is clipped to this, m/s² (followers need more than the
    /// leader to catch up).
    pub max_accel_m_s2: f32,
}
