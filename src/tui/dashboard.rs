//! The dashboard's model: everything the UI draws, filled by the simulation thread (live) or the
//! replay player, read by the drawing code. Drawing never reaches into the simulation.

use crate::episode::StepReport;
use crate::metrics::StepMetrics;
use crate::sim::state::TeamState;
use crate::sim::CableGeometry;
use rapier3d::glamx::Vec3;
use std::collections::VecDeque;

/// Seconds of history the charts show.
pub const HISTORY_S: f64 = 20.0;
/// Points of the carried point's trail.
pub const TRAIL_POINTS: usize = 400;

/// One sample of the charts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Simulated time, s.
    pub time_s: f64,
    /// Mean follower formation error, m.
    pub formation_error_m: f64,
    /// The payload's pendulum angle under the team, degrees.
    pub pendulum_deg: f64,
    /// Reward of the step.
    pub reward: f64,
}

/// Episodes of each mode whose settle times the log keeps for the "recent" mean.
pub const RECENT_EPISODES: usize = 5;

/// The settle times of one mode's (for MPC: one model's) whole episodes this session.
#[derive(Debug, Clone, PartialEq)]
pub struct ModeSettles {
    /// `TELEOP`, `PID` or `MPC <model>`.
    pub label: String,
    /// Episodes counted.
    pub episodes: u64,
    /// Their settle times summed, s.
    pub total_s: f64,
    /// The latest [`RECENT_EPISODES`] settle times, s.
    pub recent_s: VecDeque<f64>,
}

impl ModeSettles {
    /// The mean settle time of every episode counted, s.
    pub fn mean_s(&self) -> f64 {
        self.total_s / self.episodes.max(1) as f64
    }

    /// The mean of the latest episodes' settle times, s.
    pub fn recent_mean_s(&self) -> f64 {
        self.recent_s.iter().sum::<f64>() / self.recent_s.len().max(1) as f64
    }
}

/// This session's settle times per mode, so that a person sees MPC against PID live. An
/// episode counts when one mode (and one model) flew it from its first step to its end, with
/// no new waypoint on the way and not cut short by `n`: its settle time means that mode's.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SettleLog {
    /// In the order the modes first finished an episode.
    pub modes: Vec<ModeSettles>,
}

impl SettleLog {
    /// Counts an episode of `label` that settled after `settle_s` (its length if never).
    pub fn record(&mut self, label: &str, settle_s: f64) {
        let entry = match self.modes.iter().position(|m| m.label == label) {
            Some(i) => &mut self.modes[i],
            None => {
                self.modes.push(ModeSettles {
                    label: label.to_string(),
                    episodes: 0,
                    total_s: 0.0,
                    recent_s: VecDeque::new(),
                });
                self.modes.last_mut().expect("just pushed")
            }
        };
        entry.episodes += 1;
        entry.total_s += settle_s;
        entry.recent_s.push_back(settle_s);
        while entry.recent_s.len() > RECENT_EPISODES {
            entry.recent_s.pop_front();
        }
    }

    /// The entry of `label`, if it finished an episode.
    pub fn get(&self, label: &str) -> Option<&ModeSettles> {
        self.modes.iter().find(|m| m.label == label)
    }

    /// One line: each mode's mean settle time and episodes (MPC's latest model only, with the
    /// mean of its latest [`RECENT_EPISODES`] against the PID's mean).
    pub fn line(&self, latest_mpc: Option<&str>) -> String {
        if self.modes.is_empty() {
            return "settle per mode: no whole episode flown yet".into();
        }
        let pid = self.get("PID");
        let mut parts = Vec::new();
        for m in &self.modes {
            if m.label.starts_with("MPC") && latest_mpc.is_some_and(|l| l != m.label) {
                continue;
            }
            let mut part = format!("{} {:.1} s ×{}", m.label, m.mean_s(), m.episodes);
            if let (true, Some(p)) = (m.label.starts_with("MPC"), pid) {
                part = format!(
                    "{} {:.1} s ×{}, {:.2}× PID",
                    m.label,
                    m.mean_s(),
                    m.episodes,
                    m.recent_mean_s() / p.mean_s().max(1e-9)
                );
            }
            parts.push(part);
        }
        format!("settle {}", parts.join(" · "))
    }
}

/// What the dashboard shows.
#[derive(Debug, Clone)]
pub struct Dashboard {
    /// TELEOP, PID, MPC or REPLAY.
    pub mode: String,
    /// Scenario name.
    pub scenario: String,
    /// Episode index.
    pub episode: u64,
    /// Episode seed.
    pub seed: u64,
    /// Simulated time in the episode, s.
    pub sim_time_s: f64,
    /// Simulated time of the whole session so far, s.
    pub session_time_s: f64,
    /// Measured simulated seconds per wall second.
    pub realtime_factor: f64,
    /// The speed setting ("1×", "max", ...).
    pub speed: String,
    /// Whether the simulation is paused.
    pub paused: bool,
    /// Time the controller took for the last step, ms.
    pub planning_ms: f64,
    /// Learning progress (or why there is none).
    pub learning: String,
    /// How the last `l` ended, for programs watching the dashboard (the bench): the model's
    /// name and the transitions it trained on, or why it failed.
    pub learned: Option<Result<(String, usize), String>>,
    /// Recording file (or "off").
    pub recording: String,
    /// Zenoh endpoint (or "off").
    pub zenoh: String,
    /// The true state now.
    pub state: TeamState,
    /// The goal of the carried point.
    pub goal_m: Vec3,
    /// Each cable as (drone anchor, payload anchor), world frame.
    pub cables: Vec<(Vec3, Vec3)>,
    /// Whether each cable is taut.
    pub cables_taut: Vec<bool>,
    /// Past positions of the carried point.
    pub trail: VecDeque<Vec3>,
    /// Chart samples over the last `HISTORY_S` seconds.
    pub history: VecDeque<Sample>,
    /// Index of the leader.
    pub leader: usize,
    /// The scenario's leader (an episode starts with it).
    pub start_leader: usize,
    /// Drones that failed this episode (drawn red).
    pub failed: Vec<bool>,
    /// What failed and how the team answered, for the status line (empty when nothing did).
    pub faults: String,
    /// The drone `f` fails (chosen with the digit keys).
    pub selected: usize,
    /// The operator's teleop axes (roll, pitch, yaw rate, climb).
    pub teleop_axes: [f32; 4],
    /// Latest metrics.
    pub metrics: Option<StepMetrics>,
    /// Since when the carried point has stayed within the settle radius, s (None: outside).
    pub settled_since_s: Option<f64>,
    /// The payload's largest pendulum angle this episode, degrees.
    pub pendulum_max_deg: f64,
    /// This session's settle times per mode.
    pub settles: SettleLog,
    /// The MPC's model now (`MPC <model>`, the settle log's label for it), if there is one.
    pub mpc_label: Option<String>,
    /// Return so far.
    pub return_: f64,
    /// A message for the operator (mode refused, episode ended, ...).
    pub message: String,
    /// World bounds (min, max), m.
    pub bounds_m: (Vec3, Vec3),
    /// Replay position: (step, steps in total), when replaying.
    pub replay_position: Option<(usize, usize)>,
    /// Bumped at every change, so the UI redraws only when needed.
    pub version: u64,
}

impl Dashboard {
    /// An empty dashboard for a scenario starting in `state`.
    pub fn new(scenario: &crate::scenario::Scenario, state: TeamState, goal_m: Vec3) -> Dashboard {
        Dashboard {
            mode: "PID".into(),
            scenario: scenario.name.clone(),
            episode: 0,
            seed: 0,
            sim_time_s: 0.0,
            realtime_factor: 0.0,
            speed: "1×".into(),
            paused: false,
            planning_ms: 0.0,
            learning: "off".into(),
            learned: None,
            session_time_s: 0.0,
            recording: "off".into(),
            zenoh: "off".into(),
            cables: Vec::new(),
            cables_taut: Vec::new(),
            state,
            goal_m,
            trail: VecDeque::new(),
            history: VecDeque::new(),
            leader: scenario.team.leader,
            start_leader: scenario.team.leader,
            failed: vec![false; scenario.team.drones],
            faults: String::new(),
            selected: scenario.team.leader,
            teleop_axes: [0.0; 4],
            metrics: None,
            settled_since_s: None,
            pendulum_max_deg: 0.0,
            settles: SettleLog::default(),
            mpc_label: None,
            return_: 0.0,
            message: String::new(),
            bounds_m: (
                Vec3::from_array(scenario.world.bounds_min_m),
                Vec3::from_array(scenario.world.bounds_max_m),
            ),
            replay_position: None,
            version: 0,
        }
    }

    /// Starts a new episode: clears trail and charts.
    pub fn start_episode(
        &mut self,
        episode: u64,
        seed: u64,
        state: TeamState,
        goal_m: Vec3,
        cables: &CableGeometry,
    ) {
        self.episode = episode;
        self.seed = seed;
        self.leader = self.start_leader;
        self.failed.iter_mut().for_each(|f| *f = false);
        self.faults.clear();
        self.sim_time_s = 0.0;
        self.return_ = 0.0;
        self.trail.clear();
        self.history.clear();
        self.metrics = None;
        self.settled_since_s = None;
        self.pendulum_max_deg = 0.0;
        self.goal_m = goal_m;
        self.cables = cable_segments(&state, cables);
        self.state = state;
        self.version += 1;
    }

    /// Takes one step's results (from a live report or a recorded frame).
    #[allow(clippy::too_many_arguments)]
    pub fn push_step(
        &mut self,
        time_s: f64,
        state: TeamState,
        metrics: StepMetrics,
        reward: f32,
        return_: f32,
        goal_m: Vec3,
        cables: &CableGeometry,
        cables_taut: Vec<bool>,
    ) {
        self.sim_time_s = time_s;
        self.goal_m = goal_m;
        self.cables = cable_segments(&state, cables);
        self.cables_taut = cables_taut;
        self.trail.push_back(state.carried_position_m(self.leader));
        while self.trail.len() > TRAIL_POINTS {
            self.trail.pop_front();
        }
        let pendulum_deg = if metrics.pendulum_deg.is_finite() {
            metrics.pendulum_deg as f64
        } else {
            // A recording made before the metric existed: from the state.
            let holding = vec![true; state.drones.len()];
            crate::metrics::pendulum_angle_rad(&state, &holding)
                .map_or(0.0, |a| a.to_degrees() as f64)
        };
        self.pendulum_max_deg = self.pendulum_max_deg.max(pendulum_deg);
        self.history.push_back(Sample {
            time_s,
            formation_error_m: metrics.mean_follower_error_m(self.leader) as f64,
            pendulum_deg,
            reward: reward as f64,
        });
        while self
            .history
            .front()
            .is_some_and(|s| s.time_s < time_s - HISTORY_S)
        {
            self.history.pop_front();
        }
        self.return_ = return_ as f64;
        self.metrics = Some(metrics);
        self.state = state;
        self.version += 1;
    }

    /// Takes what happened to the team in a step: failures, detections, the re-formed team.
    pub fn push_events(&mut self, events: &[crate::episode::TeamEvent]) {
        for e in events {
            let drone = e.drone.unwrap_or(0);
            let note = match e.event.as_str() {
                "fault" => {
                    if let Some(f) = self.failed.get_mut(drone) {
                        *f = true;
                    }
                    let kind = e.detail["kind"].as_str().unwrap_or("fault");
                    format!("drone {drone} failed ({kind}) at {:.2} s", e.time_s)
                }
                "detected" => {
                    let cause = e.detail["cause"].as_str().unwrap_or("");
                    format!("detected drone {drone} ({cause}) at {:.2} s", e.time_s)
                }
                "released" => format!("drone {drone} let go"),
                "reformed" => {
                    self.leader =
                        e.detail["leader"].as_u64().unwrap_or(self.leader as u64) as usize;
                    format!(
                        "team {} carries, leader {}",
                        e.detail["carrying"], self.leader
                    )
                }
                other => other.to_string(),
            };
            if !self.faults.is_empty() {
                self.faults.push_str(" · ");
            }
            self.faults.push_str(&note);
        }
        // The latest notes fit the line.
        let chars: Vec<char> = self.faults.chars().collect();
        if chars.len() > 160 {
            self.faults = chars[chars.len() - 160..].iter().collect();
        }
    }

    /// Takes a live step report.
    pub fn push_report(&mut self, r: &StepReport, cables: &CableGeometry) {
        if !r.events.is_empty() {
            self.push_events(&r.events);
        }
        self.push_step(
            r.time_s,
            r.state.clone(),
            r.metrics.clone(),
            r.reward,
            r.return_,
            r.goal_m,
            cables,
            r.cables_taut.clone(),
        );
        self.settled_since_s = r.settled_since_s;
    }
}

/// Each cable's two anchors in the world frame.
pub use crate::metrics::cable_anchors_world as cable_segments;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_settle_log_keeps_means_per_mode_and_the_latest_models_ratio() {
        let mut log = SettleLog::default();
        assert!(log.line(None).contains("no whole episode"));
        log.record("PID", 9.0);
        log.record("PID", 11.0);
        log.record("MPC model-1", 8.0);
        for _ in 0..RECENT_EPISODES + 2 {
            log.record("MPC model-2", 5.0);
        }
        log.record("MPC model-2", 10.0);
        let m2 = log.get("MPC model-2").unwrap();
        assert_eq!(m2.episodes, RECENT_EPISODES as u64 + 3);
        assert_eq!(m2.recent_s.len(), RECENT_EPISODES);
        assert!((m2.recent_mean_s() - (5.0 * 4.0 + 10.0) / 5.0).abs() < 1e-12);
        let line = log.line(Some("MPC model-2"));
        assert!(line.starts_with("settle PID 10.0 s ×2"), "{line}");
        assert!(line.contains("MPC model-2 5.6 s ×8, 0.60× PID"), "{line}");
        assert!(!line.contains("model-1"), "{line}");
    }
}
