//! Scenarios: everything that defines a flight, read from TOML.
//!
//! A scenario file names the team, the bodies, the cables, the world, the disturbances, the goals,
//! the seeds, the reward weights and the controller gains. Every section has defaults (those of
//! `scenarios/default.toml`), so a file may set only what it changes — but an unknown field or an
//! out-of-range value is an error that names the file, the field and the line.

pub mod layout;
mod planner;
mod sections;
mod text;
mod validate;

pub use planner::*;
pub use sections::*;
pub(crate) use text::{find_field_line, find_path_line, line_column};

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
    /// The planner the MPC flies here (`[planner]`: a preset and the fields that differ from
    /// it; left out: the swing planner). Left out of the stored text when empty, as recordings
    /// made before it stored none.
    #[serde(default, skip_serializing_if = "PlannerSection::is_empty")]
    pub planner: PlannerSection,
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

    /// Each drone's share of the payload when all carry it alike (none without a payload), kg.
    pub fn equal_payload_share_kg(&self) -> f32 {
        if self.payload.enabled {
            self.payload.mass_kg / self.team.drones as f32
        } else {
            0.0
        }
    }

    /// Each drone's slot relative to drone `leader`'s (a team re-formed around a new leader
    /// after a failure keeps its shape), m.
    pub fn formation_offsets_from(&self, leader: usize) -> Vec<[f32; 3]> {
        let base = self.formation_offsets();
        let lead = rapier3d::glamx::Vec3::from_array(base[leader]);
        base.iter()
            .map(|o| (rapier3d::glamx::Vec3::from_array(*o) - lead).to_array())
            .collect()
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
