//! Running episodes: the loop inputs → observe → act → step → score, and the summary of each
//! episode. [`EpisodeRunner`] is the loop one step at a time (for the UI, replay and recording);
//! [`run_episode`] runs it to the end.

use crate::control::{Controller, OperatorInput, Stick, TeamDecision};
use crate::metrics::{step_metrics, StepMetrics, Transport, TransportTracker};
use crate::reward::RewardModel;
use crate::scenario::Scenario;
use crate::sim::fault::{Fault, FaultKind};
use crate::sim::rng::{stream, uniform, Stream};
use crate::sim::state::TeamState;
use crate::sim::{SimError, Simulation, Termination};
use rapier3d::glamx::Vec3;
use serde::{Deserialize, Serialize};

/// The summary of one episode (one JSON line of `skyhaul fly --json`). Values that can be
/// non-finite (an episode ended by NaN) are written as `null`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct EpisodeSummary {
    /// Index of the episode in the run, from 0.
    pub episode: u64,
    /// The seed of all its random streams.
    pub seed: u64,
    /// The controller that flew it (at the end, for a session that switched modes).
    pub controller: String,
    /// Held within the success radius for the hold time (at any point), and did not crash.
    pub success: bool,
    /// The carried point within the success radius at the end of the episode, and no crash:
    /// an episode that held the goal once and drifted away succeeded but did not hold at end.
    /// (False in recordings made before the field existed.)
    #[serde(default)]
    pub held_at_end: bool,
    /// Distance of the carried point (payload, or leader) from the goal at the end, m.
    #[schemars(with = "Option<f32>")]
    pub final_payload_error_m: f32,
    /// Largest swing of any cable during the episode, degrees.
    #[schemars(with = "Option<f32>")]
    pub max_swing_deg: f32,
    /// Settle time, pendulum angle, tail speed and RMS error (zero in recordings made before
    /// they existed).
    #[serde(flatten)]
    pub transport: Transport,
    /// Follower distance from slot, averaged over followers and steps, m.
    #[schemars(with = "Option<f32>")]
    pub mean_formation_error_m: f32,
    /// Sum of the rewards of all control steps.
    #[serde(rename = "return")]
    #[schemars(with = "Option<f32>")]
    pub return_: f32,
    /// Control steps flown.
    pub steps: u64,
    /// Simulated time flown, s.
    pub sim_time_s: f64,
    /// Why it ended: `timeout`, `success`, `out_of_bounds`, `crash_ground`, `crash_collision`,
    /// `flipped`, `non_finite` or `interrupted`.
    pub termination: String,
    /// The termination with its details.
    pub termination_detail: Termination,
    /// The goal of the carried point at the end, m.
    #[schemars(with = "[Option<f32>; 3]")]
    pub goal_m: [f32; 3],
    /// The failures of the episode, each with when the controller detected it.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub faults: Vec<FaultOutcome>,
    /// Time from the first failure to its detection, s (None: no failure, or not detected).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detected_after_s: Option<f64>,
    /// Drones declared failed that had not failed.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub false_detections: Vec<usize>,
    /// Whether the payload touched the ground (then the episode did not succeed).
    #[serde(default)]
    pub payload_touched_ground: bool,
}

/// A failure and its detection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct FaultOutcome {
    /// The failure.
    #[serde(flatten)]
    pub fault: Fault,
    /// When the controller declared the drone failed, s (None: never).
    pub detected_at_s: Option<f64>,
    /// Detection delay, s.
    pub detected_after_s: Option<f64>,
}

/// Something that happened to the team in a step: a failure, a released cable, a detection, the
/// team re-formed. Recorded on `/skyhaul/episode` and published as an `event`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct TeamEvent {
    /// `fault`, `released`, `detected` or `reformed`.
    pub event: String,
    /// The control step it happened in.
    #[serde(default)]
    pub step: u64,
    /// Simulated time, s.
    pub time_s: f64,
    /// The drone it is about (None for `reformed`).
    pub drone: Option<usize>,
    /// Details: the fault, the cause of a detection, the new team.
    pub detail: serde_json::Value,
}

impl TeamEvent {
    /// The controller's decision a `detected` or `reformed` event records (replay re-applies
    /// it without re-running the controller).
    pub fn decision(&self) -> Option<TeamDecision> {
        // A list in the detail (empty when it is missing or malformed).
        fn list<T: serde::de::DeserializeOwned>(detail: &serde_json::Value, key: &str) -> Vec<T> {
            serde_json::from_value(detail[key].clone()).unwrap_or_default()
        }
        match self.event.as_str() {
            "detected" => Some(TeamDecision::Detected {
                drone: self.drone?,
                cause: self.detail["cause"]
                    .as_str()
                    .unwrap_or_default()
                    .to_string(),
            }),
            "reformed" => Some(TeamDecision::Reformed {
                flying: list(&self.detail, "flying"),
                carrying: list(&self.detail, "carrying"),
                leader: self.detail["leader"].as_u64()? as usize,
                shares_kg: list(&self.detail, "shares_kg"),
            }),
            _ => None,
        }
    }
}

/// What one control step did (for recording, publishing, drawing).
#[derive(Debug, Clone)]
pub struct StepReport {
    /// Control step index, from 0.
    pub step: u64,
    /// Simulated time at the start of the step (when its inputs and action took effect), s.
    pub start_time_s: f64,
    /// Simulated time after the step, s.
    pub time_s: f64,
    /// Operator inputs that took effect at the start of this step.
    pub inputs: Vec<OperatorInput>,
    /// What the controller saw.
    pub observation: TeamState,
    /// What it commanded.
    pub actions: Vec<Stick>,
    /// The true state after the step.
    pub state: TeamState,
    /// Reward of the step.
    pub reward: f32,
    /// Sum of rewards so far.
    pub return_: f32,
    /// Metrics of the true state after the step.
    pub metrics: StepMetrics,
    /// Since when the carried point has stayed within the settle radius, s (None while it is
    /// outside).
    pub settled_since_s: Option<f64>,
    /// The goal during the step.
    pub goal_m: Vec3,
    /// The wind during the step's last physics step, m/s.
    pub wind_m_s: Vec3,
    /// Whether each cable is taut after the step.
    pub cables_taut: Vec<bool>,
    /// The controller's name and internal signals.
    pub controller: String,
    /// The controller's diagnostics (targets, references, integrators).
    pub diagnostics: serde_json::Value,
    /// Set when the episode ended in this step.
    pub termination: Option<Termination>,
    /// Drones that let go of their cable at the start of this step (the controller's
    /// command; recorded with the action so that replay repeats it).
    pub releases: Vec<usize>,
    /// Failures, releases, detections and re-formations of this step.
    pub events: Vec<TeamEvent>,
}

/// The seed of episode `episode` in a run with base seed `base`.
pub fn episode_seed(base: u64, episode: u64) -> u64 {
    base.wrapping_add(episode)
}

/// The goal of an episode: the scenario's waypoint list in turn, or a draw from its box.
pub fn episode_goal(s: &Scenario, episode: u64, seed: u64) -> Vec3 {
    if !s.goal.waypoints_m.is_empty() {
        let i = (episode % s.goal.waypoints_m.len() as u64) as usize;
        return Vec3::from_array(s.goal.waypoints_m[i]);
    }
    let (lo, hi) = (
        s.goal.box_min_m.unwrap_or_default(),
        s.goal.box_max_m.unwrap_or_default(),
    );
    let mut rng = stream(seed, Stream::Goal);
    Vec3::new(
        uniform(&mut rng, lo[0], hi[0]),
        uniform(&mut rng, lo[1], hi[1]),
        uniform(&mut rng, lo[2], hi[2]),
    )
}

/// The control period of a scenario as the summaries count time, s (the f32 period read as its
/// nearest nanosecond, so that 500 steps of 0.05 s read 25 s).
fn control_dt_s(s: &Scenario) -> f64 {
    (s.world.control_dt_s as f64 * 1e9).round() * 1e-9
}

/// The reward model of a scenario for a simulation's cable geometry.
pub fn reward_model(s: &Scenario, sim: &Simulation) -> RewardModel {
    RewardModel::new(s, sim.cable_geometry().clone())
}

/// One episode, advanced a control step at a time.
pub struct EpisodeRunner {
    scenario: Scenario,
    sim: Simulation,
    episode: u64,
    seed: u64,
    goal_m: Vec3,
    rewards: RewardModel,
    offsets_m: Vec<[f32; 3]>,
    steps_max: u64,
    hold_steps: u64,
    held: u64,
    succeeded: bool,
    max_swing_deg: f32,
    transport: TransportTracker,
    formation_sum: f64,
    return_: f64,
    steps: u64,
    final_error_m: f32,
    termination: Option<Termination>,
    controller_name: String,
    faults: Vec<FaultOutcome>,
    false_detections: Vec<usize>,
    /// The leader and the drones in formation, as the controller last re-formed the team
    /// (metrics follow it: a lost drone's distance from its slot or a released cable's angle
    /// says nothing about the flight).
    team_leader: usize,
    flying: Vec<bool>,
}

impl EpisodeRunner {
    /// Episode `episode` of a scenario, seeded with `seed`, at its start.
    pub fn new(s: &Scenario, episode: u64, seed: u64) -> Result<EpisodeRunner, SimError> {
        let sim = Simulation::new(s, seed)?;
        let goal_m = episode_goal(s, episode, seed);
        let rewards = reward_model(s, &sim);
        let final_error_m = (sim.true_state().carried_position_m(s.team.leader) - goal_m).length();
        Ok(EpisodeRunner {
            scenario: s.clone(),
            episode,
            seed,
            goal_m,
            rewards,
            offsets_m: s.formation_offsets(),
            steps_max: s.control_steps_per_episode(),
            hold_steps: (s.episode.success_hold_s / s.world.control_dt_s).round() as u64,
            held: 0,
            succeeded: false,
            max_swing_deg: 0.0,
            transport: TransportTracker::new(s.episode.settle_radius_m, control_dt_s(s)),
            formation_sum: 0.0,
            return_: 0.0,
            steps: 0,
            final_error_m,
            termination: None,
            controller_name: String::new(),
            faults: Vec::new(),
            false_detections: Vec::new(),
            team_leader: s.team.leader,
            flying: vec![true; s.team.drones],
            sim,
        })
    }

    /// The simulation (read-only: observers never reach into it).
    pub fn sim(&self) -> &Simulation {
        &self.sim
    }

    /// The episode's index.
    pub fn episode(&self) -> u64 {
        self.episode
    }

    /// The episode's seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The goal now.
    pub fn goal_m(&self) -> Vec3 {
        self.goal_m
    }

    /// Control steps taken.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Why the episode ended, once it has.
    pub fn termination(&self) -> Option<&Termination> {
        self.termination.as_ref()
    }

    /// Whether the episode is over.
    pub fn is_done(&self) -> bool {
        self.termination.is_some()
    }

    /// Ends the episode from outside (Ctrl-C, a reset): the summary says so.
    pub fn interrupt(&mut self, why: &str) {
        if self.termination.is_none() {
            self.termination = Some(Termination::Interrupted {
                why: why.to_string(),
            });
        }
    }

    /// One control step: apply `inputs` (they take effect now), let `controller` act on a fresh
    /// observation, step the physics, and score the result.
    pub fn step(
        &mut self,
        controller: &mut dyn Controller,
        inputs: &[OperatorInput],
    ) -> Result<StepReport, SimError> {
        self.apply_goal_inputs(inputs);
        for input in inputs {
            controller.on_input(input);
        }
        let observation = self.sim.observe();
        let mut actions = vec![Stick::default(); self.scenario.team.drones];
        controller.act(&observation, self.goal_m, &mut actions);
        controller.applied(&actions);
        self.controller_name = controller.name().to_string();
        let diagnostics = controller.diagnostics();
        let decisions = controller.take_decisions();
        let releases = decisions
            .iter()
            .filter_map(|d| match d {
                TeamDecision::Release { drone } => Some(*drone),
                _ => None,
            })
            .collect();
        let events = self.decided(&decisions);
        self.step_with_actions(
            inputs.to_vec(),
            observation,
            actions,
            releases,
            events,
            diagnostics,
        )
    }

    /// The controller's decisions as events; detections are matched with the failures.
    fn decided(&mut self, decisions: &[TeamDecision]) -> Vec<TeamEvent> {
        let now = self.sim.time_s();
        let mut events = Vec::new();
        for d in decisions {
            match d {
                TeamDecision::Detected { drone, cause } => {
                    match self
                        .faults
                        .iter_mut()
                        .find(|f| f.fault.drone == *drone && f.detected_at_s.is_none())
                    {
                        Some(f) => {
                            f.detected_at_s = Some(now);
                            f.detected_after_s = Some(now - f.fault.at_s);
                        }
                        None => self.false_detections.push(*drone),
                    }
                    events.push(TeamEvent {
                        event: "detected".into(),
                        step: self.steps,
                        time_s: now,
                        drone: Some(*drone),
                        detail: serde_json::json!({ "cause": cause }),
                    });
                }
                TeamDecision::Release { .. } => {}
                TeamDecision::Reformed {
                    flying,
                    carrying,
                    leader,
                    shares_kg,
                } => {
                    self.offsets_m = self.scenario.formation_offsets_from(*leader);
                    self.team_leader = *leader;
                    self.flying = (0..self.flying.len())
                        .map(|i| flying.contains(&i))
                        .collect();
                    events.push(TeamEvent {
                        event: "reformed".into(),
                        step: self.steps,
                        time_s: now,
                        drone: None,
                        detail: serde_json::json!({
                            "flying": flying, "carrying": carrying, "leader": leader,
                            "shares_kg": shares_kg,
                        }),
                    })
                }
            }
        }
        events
    }

    /// One control step with given actions (replaying a recording): no controller is consulted
    /// and no observation is drawn.
    pub fn step_replayed(
        &mut self,
        inputs: &[OperatorInput],
        actions: Vec<Stick>,
        releases: Vec<usize>,
        decisions: &[TeamDecision],
    ) -> Result<StepReport, SimError> {
        self.apply_goal_inputs(inputs);
        let observation = self.sim.true_state();
        let events = self.decided(decisions);
        self.step_with_actions(
            inputs.to_vec(),
            observation,
            actions,
            releases,
            events,
            serde_json::Value::Null,
        )
    }

    /// The episode's own part of operator inputs: a waypoint moves the goal, a fault happens.
    fn apply_goal_inputs(&mut self, inputs: &[OperatorInput]) {
        for input in inputs {
            match input {
                OperatorInput::Waypoint { goal_m } => {
                    self.goal_m = Vec3::new(goal_m[0] as f32, goal_m[1] as f32, goal_m[2] as f32);
                }
                OperatorInput::Fault { drone, fault } => {
                    if let Some(kind) = FaultKind::from_name(fault) {
                        self.sim.inject(*drone, kind);
                    }
                }
                _ => {}
            }
        }
    }

    fn step_with_actions(
        &mut self,
        inputs: Vec<OperatorInput>,
        observation: TeamState,
        actions: Vec<Stick>,
        releases: Vec<usize>,
        decided: Vec<TeamEvent>,
        diagnostics: serde_json::Value,
    ) -> Result<StepReport, SimError> {
        let leader = self.team_leader;
        let start_time_s = self.sim.time_s();
        for &d in &releases {
            self.sim.release(d);
        }
        let ended = if self.termination.is_some() {
            self.termination.clone()
        } else {
            self.sim.step_control(&actions)?
        };
        // What happened to the team: the simulation's failures and releases, then the
        // controller's detections and re-formations.
        let mut events: Vec<TeamEvent> = Vec::new();
        for e in self.sim.take_events() {
            if let (Some(kind), "fault") = (e.fault, e.event.as_str()) {
                self.faults.push(FaultOutcome {
                    fault: Fault {
                        drone: e.drone,
                        at_s: e.time_s,
                        kind,
                    },
                    detected_at_s: None,
                    detected_after_s: None,
                });
            }
            events.push(TeamEvent {
                event: e.event.clone(),
                step: self.steps,
                time_s: e.time_s,
                drone: Some(e.drone),
                detail: serde_json::to_value(e.fault).unwrap_or_default(),
            });
        }
        events.extend(decided);
        let state = self.sim.true_state();
        let holding: Vec<bool> = (0..state.drones.len())
            .map(|i| self.sim.is_attached(i))
            .collect();
        let mut metrics = step_metrics(
            &state,
            self.sim.cable_geometry(),
            &self.offsets_m,
            leader,
            self.goal_m,
            &holding,
        );
        let intact = self.flying.iter().all(|f| *f);
        for (i, swing) in metrics.swing_deg.iter_mut().enumerate() {
            if !self.sim.is_attached(i) {
                *swing = 0.0;
            }
        }
        for (i, e) in metrics.formation_error_m.iter_mut().enumerate() {
            if !self.flying[i] {
                *e = 0.0;
            }
        }
        let reward = if state.is_finite() {
            self.rewards.reward(&state, &actions, self.goal_m)
        } else {
            f32::NAN
        };
        if metrics.goal_error_m.is_finite() {
            self.final_error_m = metrics.goal_error_m;
            self.max_swing_deg = self.max_swing_deg.max(metrics.max_swing_deg());
            self.formation_sum += if intact {
                metrics.mean_follower_error_m(leader) as f64
            } else {
                // Over the followers still in formation.
                let followers = (0..self.flying.len()).filter(|i| self.flying[*i] && *i != leader);
                let (sum, count) = followers.fold((0.0f64, 0usize), |(s, c), i| {
                    (s + metrics.formation_error_m[i] as f64, c + 1)
                });
                if count > 0 {
                    sum / count as f64
                } else {
                    0.0
                }
            };
        }
        if reward.is_finite() {
            self.return_ += reward as f64;
        }
        self.steps += 1;
        self.transport
            .add(&metrics, self.steps as f64 * self.transport.dt_s());
        if ended.is_some() {
            self.termination = ended;
        } else {
            self.held = if metrics.goal_error_m < self.scenario.episode.success_radius_m {
                self.held + 1
            } else {
                0
            };
            self.succeeded |= self.held >= self.hold_steps;
            if self.succeeded && self.scenario.episode.stop_on_success {
                self.termination = Some(Termination::Success);
            } else if self.steps >= self.steps_max {
                self.termination = Some(Termination::Timeout);
            }
        }
        Ok(StepReport {
            step: self.steps - 1,
            start_time_s,
            time_s: self.sim.time_s(),
            inputs,
            observation,
            actions,
            state,
            reward,
            return_: self.return_ as f32,
            metrics,
            settled_since_s: self.transport.settled_since_s(),
            goal_m: self.goal_m,
            wind_m_s: self.sim.wind_m_s(),
            cables_taut: self.sim.cables_taut(),
            controller: self.controller_name.clone(),
            diagnostics,
            termination: self.termination.clone(),
            releases,
            events,
        })
    }

    /// The summary so far (final once the episode is done).
    pub fn summary(&self) -> EpisodeSummary {
        let termination = self.termination.clone().unwrap_or(Termination::Timeout);
        let dt = control_dt_s(&self.scenario);
        EpisodeSummary {
            episode: self.episode,
            seed: self.seed,
            controller: self.controller_name.clone(),
            success: self.succeeded
                && !termination.is_failure()
                && !self.sim.payload_touched_ground(),
            held_at_end: self.steps > 0
                && !termination.is_failure()
                && self.final_error_m < self.scenario.episode.success_radius_m,
            final_payload_error_m: self.final_error_m,
            max_swing_deg: self.max_swing_deg,
            transport: self.transport.finish(
                self.steps_max as f64 * dt,
                termination.is_failure() || self.sim.payload_touched_ground(),
            ),
            mean_formation_error_m: if self.steps > 0 {
                (self.formation_sum / self.steps as f64) as f32
            } else {
                0.0
            },
            return_: self.return_ as f32,
            steps: self.steps,
            sim_time_s: self.steps as f64 * dt,
            termination: termination.name().to_string(),
            termination_detail: termination,
            goal_m: self.goal_m.to_array(),
            detected_after_s: self.faults.first().and_then(|f| f.detected_after_s),
            faults: self.faults.clone(),
            false_detections: self.false_detections.clone(),
            payload_touched_ground: self.sim.payload_touched_ground(),
        }
    }
}

/// Flies one episode with `controller` and returns its summary; `on_step` sees every step.
pub fn run_episode(
    s: &Scenario,
    controller: &mut dyn Controller,
    episode: u64,
    seed: u64,
    on_step: &mut dyn FnMut(&StepReport),
) -> Result<EpisodeSummary, SimError> {
    let mut runner = EpisodeRunner::new(s, episode, seed)?;
    controller.reset();
    while !runner.is_done() {
        let report = runner.step(controller, &[])?;
        on_step(&report);
    }
    Ok(runner.summary())
}
