//! The JSON messages of skyhaul's own topics. Every simulation value is an [`F32`]: written as
//! the shortest decimal that reads back to the same bits, so a recording gives back every value
//! bit for bit; a non-finite value is written as `null` and read back as NaN.

use crate::control::{OperatorInput, Stick};
use crate::episode::{EpisodeRunner, EpisodeSummary, StepReport, TeamEvent};
use crate::sim::state::{DroneState, PayloadState, TeamState};
use crate::sim::EpisodeParams;
use rapier3d::glamx::Vec3;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// An f32 as stored in a recording (see the module docs).
#[derive(Debug, Clone, Copy)]
pub struct F32(pub f32);

impl PartialEq for F32 {
    fn eq(&self, other: &F32) -> bool {
        self.0.to_bits() == other.0.to_bits() || (self.0.is_nan() && other.0.is_nan())
    }
}

impl Serialize for F32 {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let x = self.0;
        if !x.is_finite() {
            return s.serialize_none();
        }
        // JSON readers parse numbers as f64; the short f32 decimal is used only when that f64,
        // narrowed, is the same f32 (checked here with the reader's own parser). Otherwise the
        // exact f64 of the value is written.
        // (ryu is what serde_json prints floats with; std's parse rounds correctly, as serde_json
        // with `float_roundtrip` does.)
        let mut buffer = ryu::Buffer::new();
        let back = buffer.format_finite(x).parse::<f64>().map(|v| v as f32);
        if back.is_ok_and(|b| b.to_bits() == x.to_bits()) {
            s.serialize_f32(x)
        } else {
            s.serialize_f64(x as f64)
        }
    }
}

impl schemars::JsonSchema for F32 {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "F32".into()
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "type": ["number", "null"],
            "description": "an f32, exactly (the shortest decimal that reads back to its bits); null: non-finite"
        })
    }
}

impl<'de> Deserialize<'de> for F32 {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<F32, D::Error> {
        let v: Option<f64> = Deserialize::deserialize(d)?;
        Ok(F32(v.map(|v| v as f32).unwrap_or(f32::NAN)))
    }
}

fn wide(v: Vec3) -> [F32; 3] {
    [F32(v.x), F32(v.y), F32(v.z)]
}

fn narrow(v: [F32; 3]) -> Vec3 {
    Vec3::new(v[0].0, v[1].0, v[2].0)
}

/// One drone's state in a message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct DroneStateMsg {
    /// m.
    pub position_m: [F32; 3],
    /// m/s.
    pub velocity_m_s: [F32; 3],
    /// roll, pitch, yaw, rad.
    pub attitude_rad: [F32; 3],
    /// p, q, r, rad/s.
    pub body_rates_rad_s: [F32; 3],
}

/// The payload's state in a message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct PayloadStateMsg {
    /// m.
    pub position_m: [F32; 3],
    /// m/s.
    pub velocity_m_s: [F32; 3],
    /// rad.
    pub attitude_rad: [F32; 3],
}

/// `/skyhaul/state`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct StateMsg {
    /// Episode index.
    pub episode: u64,
    /// Control step (the state is the one after this step).
    pub step: u64,
    /// Simulated time since the episode start, s.
    pub time_s: f64,
    /// Every drone.
    pub drones: Vec<DroneStateMsg>,
    /// The payload, if any.
    pub payload: Option<PayloadStateMsg>,
}

impl StateMsg {
    /// The message of a state.
    pub fn new(episode: u64, step: u64, time_s: f64, s: &TeamState) -> StateMsg {
        StateMsg {
            episode,
            step,
            time_s,
            drones: s
                .drones
                .iter()
                .map(|d| DroneStateMsg {
                    position_m: wide(d.position_m),
                    velocity_m_s: wide(d.velocity_m_s),
                    attitude_rad: wide(d.attitude_rad),
                    body_rates_rad_s: wide(d.body_rates_rad_s),
                })
                .collect(),
            payload: s.payload.map(|p| PayloadStateMsg {
                position_m: wide(p.position_m),
                velocity_m_s: wide(p.velocity_m_s),
                attitude_rad: wide(p.attitude_rad),
            }),
        }
    }

    /// The state it holds (exactly the recorded f32 values).
    pub fn to_state(&self) -> TeamState {
        TeamState {
            drones: self
                .drones
                .iter()
                .map(|d| DroneState {
                    position_m: narrow(d.position_m),
                    velocity_m_s: narrow(d.velocity_m_s),
                    attitude_rad: narrow(d.attitude_rad),
                    body_rates_rad_s: narrow(d.body_rates_rad_s),
                })
                .collect(),
            payload: self.payload.as_ref().map(|p| PayloadState {
                position_m: narrow(p.position_m),
                velocity_m_s: narrow(p.velocity_m_s),
                attitude_rad: narrow(p.attitude_rad),
            }),
        }
    }

    /// Every value with its field name (`drones[1].velocity_m_s[2]`), in a fixed order.
    pub fn named_values(&self) -> Vec<(String, f32)> {
        let mut out = Vec::new();
        self.for_each_vector(|name, v| {
            for (k, x) in v.iter().enumerate() {
                out.push((format!("{}[{k}]", name()), x.0));
            }
        });
        out
    }

    /// Calls `f` with every value in the order of [`StateMsg::named_values`], without their
    /// names (the trace fingerprint hashes them at every step: nothing is built).
    pub fn for_each_value(&self, mut f: impl FnMut(f32)) {
        self.for_each_vector(|_, v| v.iter().for_each(|x| f(x.0)));
    }

    /// Each 3-vector of the state in order, with a function that names it.
    fn for_each_vector(&self, mut f: impl FnMut(&dyn Fn() -> String, &[F32; 3])) {
        for (i, d) in self.drones.iter().enumerate() {
            f(&|| format!("drones[{i}].position_m"), &d.position_m);
            f(&|| format!("drones[{i}].velocity_m_s"), &d.velocity_m_s);
            f(&|| format!("drones[{i}].attitude_rad"), &d.attitude_rad);
            f(
                &|| format!("drones[{i}].body_rates_rad_s"),
                &d.body_rates_rad_s,
            );
        }
        if let Some(p) = &self.payload {
            f(&|| "payload.position_m".into(), &p.position_m);
            f(&|| "payload.velocity_m_s".into(), &p.velocity_m_s);
            f(&|| "payload.attitude_rad".into(), &p.attitude_rad);
        }
    }
}

/// `/skyhaul/action`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ActionMsg {
    /// Episode index.
    pub episode: u64,
    /// Control step the action was held for.
    pub step: u64,
    /// Simulated time at the start of the step, s.
    pub time_s: f64,
    /// The controller (mode) that chose it.
    pub controller: String,
    /// Each drone's (roll, pitch, yaw_rate, throttle).
    pub sticks: Vec<[F32; 4]>,
    /// Drones the controller told to let go of their cable at this step.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub releases: Vec<usize>,
}

impl ActionMsg {
    /// The message of a flown step: its sticks and its releases.
    pub fn of_report(episode: u64, r: &StepReport) -> ActionMsg {
        ActionMsg {
            releases: r.releases.clone(),
            ..ActionMsg::new(episode, r.step, r.start_time_s, &r.controller, &r.actions)
        }
    }

    /// The sticks it holds.
    pub fn to_sticks(&self) -> Vec<Stick> {
        self.sticks
            .iter()
            .map(|a| Stick::from_array(a.map(|x| x.0)))
            .collect()
    }

    /// The message of a step's actions.
    pub fn new(
        episode: u64,
        step: u64,
        time_s: f64,
        controller: &str,
        sticks: &[Stick],
    ) -> ActionMsg {
        ActionMsg {
            episode,
            step,
            time_s,
            controller: controller.to_string(),
            sticks: sticks.iter().map(|s| s.to_array().map(F32)).collect(),
            releases: Vec::new(),
        }
    }
}

/// `/skyhaul/operator_input`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct InputMsg {
    /// Episode index.
    pub episode: u64,
    /// The control step at whose start the input took effect.
    pub step: u64,
    /// Simulated time at that moment, s.
    pub time_s: f64,
    /// The input.
    pub input: OperatorInput,
    /// Where it came from (keyboard, script, remote).
    pub source: String,
}

/// `/skyhaul/reward`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct RewardMsg {
    /// Episode index.
    pub episode: u64,
    /// Control step.
    pub step: u64,
    /// Simulated time after the step, s.
    pub time_s: f64,
    /// Reward of the step (null when the state was not finite).
    pub reward: F32,
    /// Sum of rewards so far.
    #[serde(rename = "return")]
    pub return_: F32,
}

impl RewardMsg {
    /// The reward of a step.
    pub fn new(episode: u64, r: &StepReport) -> RewardMsg {
        RewardMsg {
            episode,
            step: r.step,
            time_s: r.time_s,
            reward: F32(r.reward),
            return_: F32(r.return_),
        }
    }
}

/// `/skyhaul/metrics`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct MetricsMsg {
    /// Episode index.
    pub episode: u64,
    /// Control step.
    pub step: u64,
    /// Simulated time after the step, s.
    pub time_s: f64,
    /// Swing of each cable from the vertical, degrees.
    pub swing_deg: Vec<F32>,
    /// Largest swing, degrees.
    pub max_swing_deg: F32,
    /// Each drone's distance from its slot, m.
    pub formation_error_m: Vec<F32>,
    /// Distance of the carried point from the goal, m.
    pub goal_error_m: F32,
    /// The goal, m.
    pub goal_m: [F32; 3],
    /// The wind, m/s.
    pub wind_m_s: [F32; 3],
    /// Whether each cable is taut.
    pub cables_taut: Vec<bool>,
    /// The payload's pendulum angle under the team, degrees (absent in recordings made before
    /// it existed).
    #[serde(default)]
    pub pendulum_deg: Option<F32>,
    /// Speed of the carried point, m/s.
    #[serde(default)]
    pub carried_speed_m_s: Option<F32>,
    /// Since when the carried point has stayed within the settle radius, s (null while it is
    /// outside): the episode's `settle_s` if it stays.
    #[serde(default)]
    pub settled_since_s: Option<f64>,
}

impl MetricsMsg {
    /// The metrics it holds.
    pub fn to_step_metrics(&self) -> crate::metrics::StepMetrics {
        crate::metrics::StepMetrics {
            swing_deg: self.swing_deg.iter().map(|x| x.0).collect(),
            formation_error_m: self.formation_error_m.iter().map(|x| x.0).collect(),
            goal_error_m: self.goal_error_m.0,
            pendulum_deg: self.pendulum_deg.map_or(f32::NAN, |x| x.0),
            carried_speed_m_s: self.carried_speed_m_s.map_or(f32::NAN, |x| x.0),
        }
    }

    /// The goal it holds.
    pub fn goal(&self) -> Vec3 {
        narrow(self.goal_m)
    }

    /// The metrics of a step.
    pub fn new(episode: u64, r: &StepReport) -> MetricsMsg {
        MetricsMsg {
            episode,
            step: r.step,
            time_s: r.time_s,
            swing_deg: r.metrics.swing_deg.iter().map(|x| F32(*x)).collect(),
            max_swing_deg: F32(r.metrics.max_swing_deg()),
            formation_error_m: r
                .metrics
                .formation_error_m
                .iter()
                .map(|x| F32(*x))
                .collect(),
            goal_error_m: F32(r.metrics.goal_error_m),
            goal_m: wide(r.goal_m),
            wind_m_s: wide(r.wind_m_s),
            cables_taut: r.cables_taut.clone(),
            pendulum_deg: Some(F32(r.metrics.pendulum_deg)),
            carried_speed_m_s: Some(F32(r.metrics.carried_speed_m_s)),
            settled_since_s: r.settled_since_s,
        }
    }
}

/// `/skyhaul/episode`: start and end of an episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct EpisodeEventMsg {
    /// "start" or "end".
    pub event: String,
    /// Episode index.
    pub episode: u64,
    /// Its seed.
    pub seed: u64,
    /// Simulated time since the episode start, s.
    pub time_s: f64,
    /// The goal at that moment, m.
    pub goal_m: [F32; 3],
    /// The controller (mode) flying.
    pub controller: String,
    /// Physical parameters (start events).
    pub params: Option<EpisodeParams>,
    /// The summary (end events).
    pub summary: Option<EpisodeSummary>,
    /// What happened to the team (`fault`, `released`, `detected`, `reformed` events).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub team: Option<TeamEvent>,
}

impl EpisodeEventMsg {
    /// The event of something that happened to the team in a step of episode `episode`.
    pub fn of_team_event(
        episode: u64,
        seed: u64,
        r: &StepReport,
        e: &TeamEvent,
    ) -> EpisodeEventMsg {
        EpisodeEventMsg {
            event: e.event.clone(),
            episode,
            seed,
            time_s: e.time_s,
            goal_m: r.goal_m.to_array().map(F32),
            controller: r.controller.clone(),
            params: None,
            summary: None,
            team: Some(e.clone()),
        }
    }

    /// The `start` (no summary) or `end` event of `runner`'s episode as it stands now, flown by
    /// `controller`: the one builder of episode events, for the recording and the bus.
    pub fn of_runner(
        runner: &EpisodeRunner,
        controller: &str,
        summary: Option<EpisodeSummary>,
    ) -> EpisodeEventMsg {
        let start = summary.is_none();
        EpisodeEventMsg {
            event: if start { "start" } else { "end" }.into(),
            episode: runner.episode(),
            seed: runner.seed(),
            time_s: runner.sim().time_s(),
            goal_m: runner.goal_m().to_array().map(F32),
            controller: summary
                .as_ref()
                .map_or_else(|| controller.to_string(), |s| s.controller.clone()),
            params: start.then(|| runner.sim().params().clone()),
            summary,
            team: None,
        }
    }
}

/// `/skyhaul/controller`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ControllerMsg {
    /// Episode index.
    pub episode: u64,
    /// Control step.
    pub step: u64,
    /// Simulated time at the start of the step, s.
    pub time_s: f64,
    /// The controller (mode).
    pub controller: String,
    /// Its internal signals.
    pub diagnostics: serde_json::Value,
}
