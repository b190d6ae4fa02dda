//! Scenarios: everything that defines a flight, read from TOML.
//!
//! A scenario file names the team, the bodies, the cables, the world, the disturbances, the goals,
//! the seeds, the reward weights and the controller gains. Every section has defaults (those of
//! `scenarios/default.toml`), so a file may set only what it changes — but an unknown field or an
//! out-of-range value is an error that names the file, the field and the line.

pub mod layout;

use serde::{Deserialize, Serialize};
use std::path::Path;

/// The default scenario, embedded in the binary so that `skyhaul` runs with no files at all.
pub const DEFAULT_SCENARIO_TOML: &str = include_str!("../../scenarios/default.toml");

/// The most drones a team may have.
pub const MAX_DRONES: usize = 8;

/// A scenario file that could not be used, with where the problem is.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read at all.
    #[error("{file}: cannot read scenario: {source}")]
    Io {
        /// The file's path as given.
        file: String,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file is not valid TOML, or a field has the wrong type, or a field is unknown.
    #[error("{file}:{line}:{column}: {message}")]
    Parse {
        /// The file's path (or `<embedded default>`).
        file: String,
        /// 1-based line of the problem.
        line: usize,
        /// 1-based column of the problem.
        column: usize,
        /// What TOML/serde said, including the field name.
        message: String,
    },
    /// A field holds a value outside its allowed range, or fields contradict each other.
    #[error("{file}:{line}: field `{field}`: {message}")]
    Invalid {
        /// The file's path.
        file: String,
        /// 1-based line where the field is set (0 when the field was left at its default).
        line: usize,
        /// Dotted path of the field, e.g. `drone.mass_kg`.
        field: String,
        /// What is wrong with it.
        message: String,
    },
    /// A `--set FIELD=VALUE` override that does not fit the scenario.
    #[error("--set {assignment}: {message}")]
    Override {
        /// The override as given.
        assignment: String,
        /// What is wrong with it.
        message: String,
    },
}

/// A whole scenario. See `scenarios/default.toml` for every field with its meaning.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name, used in recording file names.
    pub name: String,
    /// One line for humans (none when left out).
    #[serde(default)]
    pub description: String,
    /// Team size, leader, formation and start.
    pub team: TeamConfig,
    /// One quadrotor's body, rotors and onboard attitude controller.
    pub drone: DroneConfig,
    /// The carried payload.
    pub payload: PayloadConfig,
    /// The cables between drones and payload.
    pub cable: CableConfig,
    /// Gravity, time steps, bounds.
    pub world: WorldConfig,
    /// Seeded wind gusts.
    pub wind: WindConfig,
    /// Noise added to what controllers observe.
    pub sensor_noise: SensorNoiseConfig,
    /// Optional per-episode randomization of physical parameters.
    pub randomization: RandomizationConfig,
    /// Episode length and success rule.
    pub episode: EpisodeConfig,
    /// Where the payload is to be carried.
    pub goal: GoalConfig,
    /// Seeds of the random streams.
    pub seeds: SeedConfig,
    /// Reward function and weights.
    pub reward: RewardConfig,
    /// PID gains of the leader (or single drone).
    pub pid: PidConfig,
    /// Leader–follower formation law gains.
    pub formation: FormationConfig,
    /// Failures to inject (`[[faults]]`; none by default).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub faults: Vec<FaultConfig>,
    /// What the team does when a drone fails. (Left out of the stored text when it is the
    /// default, so that scenarios and their hashes from before it stay as they were.)
    #[serde(default, skip_serializing_if = "FailoverConfig::is_default")]
    pub failover: FailoverConfig,
}

/// The team's response to a failed drone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FailoverConfig {
    /// A drone declared unable to fly lets go of its cable (else it hangs on and drags).
    pub release_failed_drone: bool,
}

impl FailoverConfig {
    fn is_default(&self) -> bool {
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

/// The embedded default scenario, parsed once: the one source of every default.
fn defaults() -> &'static Scenario {
    static DEFAULTS: std::sync::OnceLock<Scenario> = std::sync::OnceLock::new();
    DEFAULTS.get_or_init(Scenario::embedded_default)
}

impl Default for Scenario {
    /// The embedded default scenario (`scenarios/default.toml`).
    fn default() -> Self {
        defaults().clone()
    }
}

/// Each section's defaults are the embedded `default.toml`'s.
macro_rules! defaults_from_embedded {
    ($($section:ty => $field:ident),* $(,)?) => {
        $(impl Default for $section {
            fn default() -> Self {
                defaults().$field.clone()
            }
        })*
    };
}

defaults_from_embedded!(
    TeamConfig => team,
    DroneConfig => drone,
    PayloadConfig => payload,
    CableConfig => cable,
    WorldConfig => world,
    WindConfig => wind,
    SensorNoiseConfig => sensor_noise,
    RandomizationConfig => randomization,
    EpisodeConfig => episode,
    GoalConfig => goal,
    SeedConfig => seeds,
    RewardConfig => reward,
    PidConfig => pid,
    FormationConfig => formation,
    FailoverConfig => failover,
);

impl Scenario {
    /// The embedded default scenario (`scenarios/default.toml`).
    pub fn embedded_default() -> Scenario {
        // The embedded file is tested; failing here is a build defect, not a user error.
        Scenario::from_toml_str(DEFAULT_SCENARIO_TOML, "<embedded default.toml>")
            .expect("the embedded default scenario is valid")
    }

    /// Reads and validates a scenario file.
    pub fn from_file(path: &Path) -> Result<Scenario, ScenarioError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Io {
            file: file.clone(),
            source,
        })?;
        Scenario::from_toml_str(&text, &file)
    }

    /// Parses and validates scenario text; `file` names it in errors. What the text leaves out
    /// comes from the embedded `default.toml` (the only place defaults are written): the text's
    /// tables are laid over the default file's, field by field, except `name` (required),
    /// `description` and a `[goal]` section, which replaces the default goal as a whole (it
    /// gives waypoints or a box).
    pub fn from_toml_str(text: &str, file: &str) -> Result<Scenario, ScenarioError> {
        let parse_error = |line: usize, column: usize, message: String| ScenarioError::Parse {
            file: file.to_string(),
            line,
            column,
            message,
        };
        let user: toml::Table = text.parse().map_err(|e: toml::de::Error| {
            let (line, column) = e
                .span()
                .map(|span| line_column(text, span.start))
                .unwrap_or((1, 1));
            parse_error(line, column, e.message().trim().to_string())
        })?;
        let scenario: Scenario = if text == DEFAULT_SCENARIO_TOML {
            toml::Value::Table(user).try_into()
        } else {
            let mut merged = default_table().clone();
            merged.remove("name");
            merged.remove("description");
            if user.contains_key("goal") {
                merged.remove("goal");
            }
            lay_over(&mut merged, user);
            toml::Value::Table(merged).try_into()
        }
        .map_err(|e: toml::de::Error| {
            // The error's path (its text ends "in `team.drones`"), with the field an
            // `unknown field` error is about.
            let shown = e.to_string();
            let mut path: Vec<String> = shown
                .rsplit_once("\nin `")
                .and_then(|(_, p)| p.trim().strip_suffix('`'))
                .map(|p| p.split('.').map(str::to_string).collect())
                .unwrap_or_default();
            let message = e.message().trim().to_string();
            if let Some(field) = message
                .strip_prefix("unknown field `")
                .and_then(|m| m.split('`').next())
            {
                path.push(field.to_string());
            }
            let field = path.join(".");
            let line = find_field_line(text, &field).max(1);
            let message = if field.is_empty() {
                message
            } else {
                format!("`{field}`: {message}")
            };
            parse_error(line, 1, message)
        })?;
        scenario
            .validate()
            .map_err(|(field, message)| ScenarioError::Invalid {
                file: file.to_string(),
                line: find_field_line(text, &field),
                field,
                message,
            })?;
        Ok(scenario)
    }

    /// A scenario as a recording stored it. Recordings store every field, so a field missing
    /// there did not exist when the session was recorded: it takes the value that behaves as
    /// the code did then (a term that was not there is off), not today's default, so that old
    /// sessions replay as they flew.
    pub fn from_recorded_toml(text: &str, file: &str) -> Result<Scenario, ScenarioError> {
        /// Fields added after recordings began, with the value that means "not there".
        const ADDED_LATER: [(&str, &str, f64); 9] = [
            ("reward", "proximity_weight", 0.0),
            ("reward", "leader_weight", 0.0),
            ("reward", "precision_weight", 0.0),
            ("reward", "pendulum_weight", 0.0),
            ("reward", "pendulum_rate_weight", 0.0),
            ("reward", "pendulum_excess_weight", 0.0),
            ("reward", "pendulum_limit_deg", 90.0),
            ("reward", "approach_weight", 0.0),
            ("reward", "terminal_weight", 0.0),
        ];
        let Ok(mut table) = text.parse::<toml::Table>() else {
            return Scenario::from_toml_str(text, file);
        };
        let mut patched = false;
        for (section, field, off) in ADDED_LATER {
            if let Some(toml::Value::Table(t)) = table.get_mut(section) {
                if !t.contains_key(field) {
                    t.insert(field.into(), toml::Value::Float(off));
                    patched = true;
                }
            }
        }
        if !patched {
            return Scenario::from_toml_str(text, file);
        }
        Scenario::from_toml_str(&table.to_string(), file)
    }

    /// The scenario with fields overridden, each `FIELD=VALUE` with a dotted field
    /// (`reward.swing_weight=0.8`, `team.drones=4`) and a TOML value (a bare word is a string):
    /// what `--set` does on the command line, and how a sweep varies reward or physics settings.
    /// The result is validated like a file; an error names the override.
    pub fn with_overrides(&self, assignments: &[String]) -> Result<Scenario, ScenarioError> {
        if assignments.is_empty() {
            return Ok(self.clone());
        }
        let mut table = toml::Table::try_from(self).expect("a scenario always serializes");
        for assignment in assignments {
            let error = |message: String| ScenarioError::Override {
                assignment: assignment.clone(),
                message,
            };
            let (field, raw) = assignment
                .split_once('=')
                .ok_or_else(|| error("write FIELD=VALUE".into()))?;
            let (field, raw) = (field.trim(), raw.trim());
            let value = match format!("v = {raw}").parse::<toml::Table>() {
                Ok(mut t) => t.remove("v").expect("parsed"),
                Err(_) => toml::Value::String(raw.to_string()),
            };
            let mut parts: Vec<&str> = field.split('.').collect();
            let last = parts.pop().filter(|p| !p.is_empty());
            let last = last.ok_or_else(|| error("no field named".into()))?;
            let mut t = &mut table;
            for (i, part) in parts.iter().enumerate() {
                // A section left out of the stored text (at its default) is made; one that the
                // scenario does not have is refused when the result is read back.
                let entry = t
                    .entry(part.to_string())
                    .or_insert_with(|| toml::Value::Table(toml::Table::new()));
                t = match entry {
                    toml::Value::Table(inner) => inner,
                    _ => {
                        return Err(error(format!(
                            "`{}` is not a section of the scenario",
                            parts[..=i].join(".")
                        )))
                    }
                };
            }
            t.insert(last.to_string(), value);
        }
        let scenario: Scenario =
            toml::Value::Table(table)
                .try_into()
                .map_err(|e: toml::de::Error| ScenarioError::Override {
                    assignment: assignments.join(" "),
                    message: e.to_string().trim().replace('\n', " "),
                })?;
        scenario
            .validate()
            .map_err(|(field, message)| ScenarioError::Override {
                assignment: assignments.join(" "),
                message: format!("field `{field}`: {message}"),
            })?;
        Ok(scenario)
    }

    /// The scenario as TOML text (what recordings store).
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("a scenario always serializes")
    }

    /// Number of control steps in one episode.
    pub fn control_steps_per_episode(&self) -> u64 {
        (self.episode.duration_s / self.world.control_dt_s).round() as u64
    }

    /// Number of physics steps per control step.
    pub fn physics_steps_per_control(&self) -> u32 {
        (self.world.control_dt_s / self.world.physics_dt_s).round() as u32
    }

    /// Each drone's slot relative to the leader (given, or the generated polygon).
    pub fn formation_offsets(&self) -> Vec<[f32; 3]> {
        if !self.team.formation_offsets_m.is_empty() {
            return self.team.formation_offsets_m.clone();
        }
        polygon_offsets(
            self.team.drones,
            self.team.leader,
            self.team.formation_radius_m,
        )
    }

    /// Checks ranges and consistency; on failure returns (dotted field, message).
    pub fn validate(&self) -> Result<(), (String, String)> {
        let err = |field: &str, message: String| Err((field.to_string(), message));
        let positive = |field: &str, v: f32| -> Result<(), (String, String)> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                err(field, format!("must be a positive number, got {v}"))
            }
        };
        let non_negative = |field: &str, v: f32| -> Result<(), (String, String)> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                err(field, format!("must be zero or positive, got {v}"))
            }
        };
        let finite3 = |field: &str, v: &[f32; 3]| -> Result<(), (String, String)> {
            if v.iter().all(|x| x.is_finite()) {
                Ok(())
            } else {
                err(field, format!("must be finite, got {v:?}"))
            }
        };

        if self.name.trim().is_empty() {
            return err("name", "must not be empty".into());
        }
        let t = &self.team;
        if t.drones == 0 || t.drones > MAX_DRONES {
            return err(
                "team.drones",
                format!("must be between 1 and {MAX_DRONES}, got {}", t.drones),
            );
        }
        if t.leader >= t.drones {
            return err(
                "team.leader",
                format!("must be a drone index below {}, got {}", t.drones, t.leader),
            );
        }
        if !t.formation_offsets_m.is_empty() {
            if t.formation_offsets_m.len() != t.drones {
                return err(
                    "team.formation_offsets_m",
                    format!(
                        "needs one offset per drone ({}), got {}",
                        t.drones,
                        t.formation_offsets_m.len()
                    ),
                );
            }
            for o in &t.formation_offsets_m {
                finite3("team.formation_offsets_m", o)?;
            }
            if t.formation_offsets_m[t.leader] != [0.0, 0.0, 0.0] {
                return err(
                    "team.formation_offsets_m",
                    "the leader's offset must be [0, 0, 0]".into(),
                );
            }
        }
        non_negative("team.formation_radius_m", t.formation_radius_m)?;
        finite3("team.start_position_m", &t.start_position_m)?;

        let d = &self.drone;
        positive("drone.mass_kg", d.mass_kg)?;
        positive("drone.arm_length_m", d.arm_length_m)?;
        for &i in &d.inertia_kg_m2 {
            positive("drone.inertia_kg_m2", i)?;
        }
        positive("drone.rotor_max_thrust_n", d.rotor_max_thrust_n)?;
        non_negative("drone.rotor_min_thrust_n", d.rotor_min_thrust_n)?;
        if d.rotor_min_thrust_n >= d.rotor_max_thrust_n {
            return err(
                "drone.rotor_min_thrust_n",
                "must be below drone.rotor_max_thrust_n".into(),
            );
        }
        positive("drone.motor_time_constant_s", d.motor_time_constant_s)?;
        non_negative("drone.yaw_moment_per_thrust_m", d.yaw_moment_per_thrust_m)?;
        non_negative("drone.drag_n_s_per_m", d.drag_n_s_per_m)?;
        positive("drone.collision_radius_m", d.collision_radius_m)?;
        if !(d.max_tilt_deg > 0.0 && d.max_tilt_deg < 80.0) {
            return err(
                "drone.max_tilt_deg",
                format!("must be in (0, 80), got {}", d.max_tilt_deg),
            );
        }
        positive("drone.max_yaw_rate_deg_s", d.max_yaw_rate_deg_s)?;
        positive("drone.attitude_kp", d.attitude_kp)?;
        non_negative("drone.attitude_kd", d.attitude_kd)?;
        positive("drone.yaw_rate_kp", d.yaw_rate_kp)?;

        let p = &self.payload;
        if p.enabled {
            positive("payload.mass_kg", p.mass_kg)?;
            for &s in &p.size_m {
                positive("payload.size_m", s)?;
            }
            non_negative("payload.drag_n_s_per_m", p.drag_n_s_per_m)?;
            if !p.attachment_points_m.is_empty() && p.attachment_points_m.len() != t.drones {
                return err(
                    "payload.attachment_points_m",
                    format!(
                        "needs one point per drone ({}), got {}",
                        t.drones,
                        p.attachment_points_m.len()
                    ),
                );
            }
            for a in &p.attachment_points_m {
                finite3("payload.attachment_points_m", a)?;
            }
            positive("cable.length_m", self.cable.length_m)?;
            finite3("cable.drone_attachment_m", &self.cable.drone_attachment_m)?;
            // The team must be able to lift drones and payload with margin for control.
            let lift = 4.0 * d.rotor_max_thrust_n * t.drones as f32;
            let weight = (d.mass_kg * t.drones as f32 + p.mass_kg) * self.world.gravity_m_s2;
            if lift < 1.3 * weight {
                return err(
                    "payload.mass_kg",
                    format!("the team cannot lift it: total thrust {lift:.1} N < 1.3 × weight {weight:.1} N"),
                );
            }
        } else if 4.0 * d.rotor_max_thrust_n < 1.3 * d.mass_kg * self.world.gravity_m_s2 {
            return err(
                "drone.rotor_max_thrust_n",
                "too weak to lift the drone with margin".into(),
            );
        }

        let w = &self.world;
        positive("world.gravity_m_s2", w.gravity_m_s2)?;
        positive("world.physics_dt_s", w.physics_dt_s)?;
        if w.physics_dt_s > 0.02 {
            return err(
                "world.physics_dt_s",
                format!(
                    "must be at most 0.02 s for a stable attitude loop, got {}",
                    w.physics_dt_s
                ),
            );
        }
        positive("world.control_dt_s", w.control_dt_s)?;
        let ratio = w.control_dt_s / w.physics_dt_s;
        if ratio < 0.999 || (ratio - ratio.round()).abs() > 1e-3 {
            return err(
                "world.control_dt_s",
                format!(
                    "must be a whole multiple of world.physics_dt_s ({}), got {}",
                    w.physics_dt_s, w.control_dt_s
                ),
            );
        }
        finite3("world.bounds_min_m", &w.bounds_min_m)?;
        finite3("world.bounds_max_m", &w.bounds_max_m)?;
        for k in 0..3 {
            if w.bounds_min_m[k] >= w.bounds_max_m[k] {
                return err(
                    "world.bounds_max_m",
                    "must be above world.bounds_min_m on every axis".into(),
                );
            }
        }
        if w.bounds_min_m[2] < 0.0 {
            return err(
                "world.bounds_min_m",
                "must not reach below the ground (z = 0)".into(),
            );
        }
        positive("world.crash_speed_m_s", w.crash_speed_m_s)?;
        if w.solver_iterations == 0 || w.solver_iterations > 64 {
            return err(
                "world.solver_iterations",
                format!("must be between 1 and 64, got {}", w.solver_iterations),
            );
        }

        finite3("wind.mean_m_s", &self.wind.mean_m_s)?;
        non_negative("wind.gust_std_m_s", self.wind.gust_std_m_s)?;
        positive("wind.correlation_time_s", self.wind.correlation_time_s)?;

        let n = &self.sensor_noise;
        non_negative("sensor_noise.position_std_m", n.position_std_m)?;
        non_negative("sensor_noise.velocity_std_m_s", n.velocity_std_m_s)?;
        non_negative("sensor_noise.attitude_std_deg", n.attitude_std_deg)?;
        non_negative("sensor_noise.rate_std_deg_s", n.rate_std_deg_s)?;

        let r = &self.randomization;
        for (field, v) in [
            ("randomization.drone_mass_fraction", r.drone_mass_fraction),
            (
                "randomization.payload_mass_fraction",
                r.payload_mass_fraction,
            ),
            (
                "randomization.cable_length_fraction",
                r.cable_length_fraction,
            ),
        ] {
            if !(0.0..0.5).contains(&v) {
                return err(field, format!("must be in [0, 0.5), got {v}"));
            }
        }

        let e = &self.episode;
        positive("episode.duration_s", e.duration_s)?;
        if e.duration_s < w.control_dt_s {
            return err(
                "episode.duration_s",
                "must be at least one control period".into(),
            );
        }
        positive("episode.success_radius_m", e.success_radius_m)?;
        non_negative("episode.success_hold_s", e.success_hold_s)?;
        positive("episode.settle_radius_m", e.settle_radius_m)?;

        let g = &self.goal;
        let inside =
            |v: &[f32; 3]| (0..3).all(|k| v[k] > w.bounds_min_m[k] && v[k] < w.bounds_max_m[k]);
        match (&g.box_min_m, &g.box_max_m, g.waypoints_m.is_empty()) {
            (None, None, true) => {
                return err(
                    "goal",
                    "give either goal.waypoints_m or goal.box_min_m and goal.box_max_m".into(),
                )
            }
            (Some(_), None, _) => {
                return err("goal.box_max_m", "is needed with goal.box_min_m".into())
            }
            (None, Some(_), _) => {
                return err("goal.box_min_m", "is needed with goal.box_max_m".into())
            }
            (Some(_), Some(_), false) => {
                return err(
                    "goal.waypoints_m",
                    "give either waypoints or a box, not both".into(),
                )
            }
            (Some(lo), Some(hi), true) => {
                finite3("goal.box_min_m", lo)?;
                finite3("goal.box_max_m", hi)?;
                if (0..3).any(|k| lo[k] > hi[k]) {
                    return err(
                        "goal.box_max_m",
                        "must not be below goal.box_min_m on any axis".into(),
                    );
                }
                if !inside(lo) || !inside(hi) {
                    return err(
                        "goal.box_min_m",
                        "the waypoint box must lie inside the world bounds".into(),
                    );
                }
            }
            (None, None, false) => {
                for wp in &g.waypoints_m {
                    finite3("goal.waypoints_m", wp)?;
                    if !inside(wp) {
                        return err(
                            "goal.waypoints_m",
                            format!("waypoint {wp:?} is outside the world bounds"),
                        );
                    }
                }
            }
        }

        let rw = &self.reward;
        for (field, v) in [
            ("reward.distance_weight", rw.distance_weight),
            ("reward.velocity_weight", rw.velocity_weight),
            ("reward.action_weight", rw.action_weight),
            ("reward.swing_weight", rw.swing_weight),
            ("reward.formation_weight", rw.formation_weight),
            ("reward.proximity_weight", rw.proximity_weight),
            ("reward.leader_weight", rw.leader_weight),
            ("reward.pendulum_weight", rw.pendulum_weight),
            ("reward.pendulum_rate_weight", rw.pendulum_rate_weight),
            ("reward.pendulum_excess_weight", rw.pendulum_excess_weight),
            ("reward.approach_weight", rw.approach_weight),
            ("reward.terminal_weight", rw.terminal_weight),
        ] {
            non_negative(field, v)?;
        }
        positive("reward.pendulum_limit_deg", rw.pendulum_limit_deg)?;
        positive("reward.approach_speed_m_s", rw.approach_speed_m_s)?;
        positive("reward.approach_gain_1_s", rw.approach_gain_1_s)?;
        positive("reward.position_scale_m", rw.position_scale_m)?;
        positive("reward.precision_radius_m", rw.precision_radius_m)?;
        positive("reward.velocity_scale_m_s", rw.velocity_scale_m_s)?;
        if !p.enabled && rw.kind != RewardKind::Navigation {
            return err(
                "reward.kind",
                "must be \"navigation\" when there is no payload".into(),
            );
        }

        let pid = &self.pid;
        for (field, gains) in [
            ("pid.horizontal", pid.horizontal),
            ("pid.vertical", pid.vertical),
            ("pid.yaw", pid.yaw),
        ] {
            for (name, v) in [("kp", gains.kp), ("ki", gains.ki), ("kd", gains.kd)] {
                non_negative(&format!("{field}.{name}"), v)?;
            }
        }
        positive("pid.max_position_error_m", pid.max_position_error_m)?;
        positive("pid.max_vertical_error_m", pid.max_vertical_error_m)?;
        positive(
            "pid.max_horizontal_accel_m_s2",
            pid.max_horizontal_accel_m_s2,
        )?;
        positive("pid.max_vertical_accel_m_s2", pid.max_vertical_accel_m_s2)?;
        non_negative("pid.integral_limit_m_s2", pid.integral_limit_m_s2)?;
        if !pid.yaw_setpoint_deg.is_finite() {
            return err("pid.yaw_setpoint_deg", "must be finite".into());
        }
        non_negative("pid.payload_ki", pid.payload_ki)?;
        non_negative(
            "pid.payload_correction_limit_m",
            pid.payload_correction_limit_m,
        )?;
        non_negative("pid.swing_damping", pid.swing_damping)?;
        positive("pid.reference_speed_m_s", pid.reference_speed_m_s)?;
        positive("pid.reference_accel_m_s2", pid.reference_accel_m_s2)?;

        let f = &self.formation;
        non_negative("formation.kp", f.kp)?;
        positive("formation.velocity_gain", f.velocity_gain)?;
        positive("formation.max_speed_m_s", f.max_speed_m_s)?;
        positive("formation.max_accel_m_s2", f.max_accel_m_s2)?;

        // The geometry must close: every cable must reach from its slot to the payload.
        if p.enabled {
            layout::hover_layout(self).map_err(|m| ("team.formation_offsets_m".to_string(), m))?;
        }

        let length = self.episode.duration_s;
        for (i, fault) in self.faults.iter().enumerate() {
            let field = |name: &str| format!("faults[{i}].{name}");
            if let Some(d) = fault.drone.filter(|d| *d >= t.drones) {
                return err(
                    &field("drone"),
                    format!("the team has drones 0..{}, got {d}", t.drones),
                );
            }
            match (fault.at_s, fault.window_s) {
                (Some(at), None) => {
                    if !(at.is_finite() && at >= 0.0 && at < length) {
                        return err(
                            &field("at_s"),
                            format!("must lie in the episode (0 ≤ at_s < {length} s), got {at}"),
                        );
                    }
                }
                (None, Some([a, b])) => {
                    if !(a.is_finite() && b.is_finite() && 0.0 <= a && a <= b && b < length) {
                        return err(&field("window_s"), format!("must be [from, to] with 0 ≤ from ≤ to < {length} s, got [{a}, {b}]"));
                    }
                }
                _ => {
                    return err(
                        &field("at_s"),
                        "give `at_s` or `window_s` (one of them)".into(),
                    )
                }
            }
            if let Some(r) = fault.rotor {
                if fault.kind != FaultKindConfig::Rotor || r >= 4 {
                    return err(
                        &field("rotor"),
                        format!(
                            "a rotor failure's rotor is 0..3, got {r} (kind {:?})",
                            fault.kind
                        ),
                    );
                }
            }
            match (fault.kind, fault.duration_s) {
                (FaultKindConfig::Sensor, Some(d)) => positive(&field("duration_s"), d)?,
                (FaultKindConfig::Sensor, None) => {
                    return err(
                        &field("duration_s"),
                        "a sensor dropout needs its duration".into(),
                    )
                }
                (_, Some(_)) => return err(&field("duration_s"), "is for sensor dropouts".into()),
                _ => {}
            }
            if matches!(fault.kind, FaultKindConfig::Cable | FaultKindConfig::Any) && !p.enabled {
                return err(&field("kind"), "there is no cable without a payload".into());
            }
        }
        Ok(())
    }
}

/// A regular polygon around the formation centre, with the leader's slot at the origin.
pub fn polygon_offsets(drones: usize, leader: usize, radius_m: f32) -> Vec<[f32; 3]> {
    if drones == 1 {
        return vec![[0.0, 0.0, 0.0]];
    }
    let points: Vec<[f32; 3]> = (0..drones)
        .map(|i| {
            // The leader sits at the front (+x); the others follow round the circle.
            let k = (i + drones - leader) % drones;
            let angle = std::f32::consts::TAU * k as f32 / drones as f32;
            [radius_m * angle.cos(), radius_m * angle.sin(), 0.0]
        })
        .collect();
    let lead = points[leader];
    points
        .iter()
        .map(|p| [p[0] - lead[0], p[1] - lead[1], 0.0])
        .collect()
}

/// The embedded default scenario as a TOML table, parsed once.
fn default_table() -> &'static toml::Table {
    static TABLE: std::sync::OnceLock<toml::Table> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        DEFAULT_SCENARIO_TOML
            .parse()
            .expect("the embedded default scenario is valid TOML")
    })
}

/// Lays `top` over `base`: tables merge key by key, anything else replaces.
fn lay_over(base: &mut toml::Table, top: toml::Table) {
    for (key, value) in top {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(t)) => lay_over(b, t),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

/// 1-based line and column of a byte offset.
pub(crate) fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let column = before
        .rsplit('\n')
        .next()
        .map(|l| l.chars().count())
        .unwrap_or(0)
        + 1;
    (line, column)
}

/// The line where a dotted field (`drone.mass_kg`, or `pid.horizontal.kp`) is set, from the TOML
/// parser's spans (headers, dotted keys and inline tables alike). A field left at its default
/// gets the line of the nearest enclosing table the file sets, or 0 when there is none.
pub(crate) fn find_field_line(text: &str, field: &str) -> usize {
    find_path_line(text, &field.split('.').collect::<Vec<_>>())
}

/// The line where the key path `parts` is set (a key may hold dots: `["grid", "set.a.b"]`), as
/// [`find_field_line`].
pub(crate) fn find_path_line(text: &str, parts: &[&str]) -> usize {
    let Ok(root) = toml::de::DeTable::parse(text) else {
        return 0;
    };
    let mut table = root.get_ref();
    let mut line = 0;
    for part in parts {
        // `team.formation_offsets_m[1]`: the array's line; `faults[0].drone`: into the first
        // `[[faults]]` table.
        let (name, index) = match part.split_once('[') {
            Some((name, rest)) => (name, rest.trim_end_matches(']').parse::<usize>().ok()),
            None => (*part, None),
        };
        let Some((key, value)) = table.iter().find(|(k, _)| &**k.get_ref() == name) else {
            return line;
        };
        line = line_column(text, key.span().start).0;
        let value = match (index, value.get_ref().as_array()) {
            (Some(i), Some(array)) => match array.get(i) {
                Some(element) => {
                    line = line_column(text, element.span().start).0;
                    element
                }
                None => return line,
            },
            _ => value,
        };
        match value.get_ref().as_table() {
            Some(t) => table = t,
            None => return line,
        }
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polygon_puts_leader_at_origin() {
        let o = polygon_offsets(3, 0, 1.0);
        assert_eq!(o[0], [0.0, 0.0, 0.0]);
        assert!((o[1][0] + 1.5).abs() < 1e-5);
    }

    #[test]
    fn overrides_set_fields_and_name_what_does_not_fit() {
        let s = Scenario::default();
        let o = s
            .with_overrides(&[
                "reward.swing_weight=0.8".into(),
                "payload.mass_kg = 1.2".into(),
            ])
            .unwrap();
        assert_eq!((o.reward.swing_weight, o.payload.mass_kg), (0.8, 1.2));
        assert_eq!(s.with_overrides(&[]).unwrap(), s);
        let e = |a: &str| s.with_overrides(&[a.to_string()]).unwrap_err().to_string();
        assert!(
            e("reward.nope=1").contains("unknown field `nope`"),
            "{}",
            e("reward.nope=1")
        );
        assert!(
            e("rewards.swing_weight=1").contains("unknown field `rewards`"),
            "{}",
            e("rewards.swing_weight=1")
        );
        assert!(e("name.x=1").contains("`name` is not a section"));
        assert!(
            e("drone.mass_kg=-1").contains("field `drone.mass_kg`"),
            "{}",
            e("drone.mass_kg=-1")
        );
        assert!(e("reward.swing_weight=high").starts_with("--set reward.swing_weight=high: "));
        assert!(e("reward.swing_weight").contains("FIELD=VALUE"));
    }

    #[test]
    fn finds_lines_of_fields() {
        let text =
            "name = \"x\"\n[drone]\nmass_kg = -1\n[pid]\nhorizontal = { kp = 1, ki = 0, kd = 1 }\n";
        assert_eq!(find_field_line(text, "drone.mass_kg"), 3);
        assert_eq!(find_field_line(text, "pid.horizontal.kp"), 5);
        assert_eq!(find_field_line(text, "world.gravity_m_s2"), 0);
        // Left at its default inside a table the file sets: the table's line.
        assert_eq!(find_field_line(text, "drone.arm_length_m"), 2);
        // Dotted keys and a multi-line table the old line scanner could not follow.
        let dotted = "name = \"x\"\n\ndrone.mass_kg = 2\n[pid.horizontal]\n\nkd = -1\n";
        assert_eq!(find_field_line(dotted, "drone.mass_kg"), 3);
        assert_eq!(find_field_line(dotted, "pid.horizontal.kd"), 6);
    }

    #[test]
    fn recorded_scenarios_keep_terms_added_after_they_were_recorded_off() {
        let full = Scenario::default().to_toml_string();
        let old: String = full
            .lines()
            .filter(|l| {
                !["leader_weight", "proximity_weight", "precision_weight"]
                    .iter()
                    .any(|f| l.starts_with(f))
            })
            .map(|l| format!("{l}\n"))
            .collect();
        assert_ne!(old, full);
        let replayed = Scenario::from_recorded_toml(&old, "old.mcap").unwrap();
        assert_eq!(replayed.reward.leader_weight, 0.0);
        assert_eq!(replayed.reward.proximity_weight, 0.0);
        assert_eq!(replayed.reward.precision_weight, 0.0);
        // A user's file that leaves them out gets today's defaults, like any other field.
        let user = Scenario::from_toml_str(&old, "user.toml").unwrap();
        assert_eq!(
            user.reward.leader_weight,
            RewardConfig::default().leader_weight
        );
        // A complete recording is read as it is.
        assert_eq!(
            Scenario::from_recorded_toml(&full, "new.mcap").unwrap(),
            Scenario::default()
        );
    }

    #[test]
    fn line_column_counts_from_one() {
        assert_eq!(line_column("ab\ncd", 4), (2, 2));
    }
}
