//! Running episodes: the loop observe → act → step → score, and the summary of each episode.

use crate::control::{Controller, Stick};
use crate::metrics::{step_metrics, StepMetrics};
use crate::reward::RewardModel;
use crate::scenario::Scenario;
use crate::sim::rng::{stream, uniform, Stream};
use crate::sim::state::TeamState;
use crate::sim::{SimError, Simulation, Termination};
use rapier3d::glamx::Vec3;
use serde::{Deserialize, Serialize};

/// The summary of one episode (one JSON line of `skyhaul fly --json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeSummary {
    /// Index of the episode in the run, from 0.
    pub episode: u64,
    /// The seed of all its random streams.
    pub seed: u64,
    /// The controller that flew it.
    pub controller: String,
    /// Held within the success radius for the hold time, and did not crash.
    pub success: bool,
    /// Distance of the carried point (payload, or leader) from the goal at the end, m.
    pub final_payload_error_m: f32,
    /// Largest swing of any cable during the episode, degrees.
    pub max_swing_deg: f32,
    /// Follower distance from slot, averaged over followers and steps, m.
    pub mean_formation_error_m: f32,
    /// Sum of the rewards of all control steps.
    #[serde(rename = "return")]
    pub return_: f32,
    /// Control steps flown.
    pub steps: u64,
    /// Simulated time flown, s.
    pub sim_time_s: f64,
    /// Why it ended: `timeout`, `success`, `out_of_bounds`, `crash_ground`, `crash_collision`,
    /// `flipped` or `non_finite`.
    pub termination: String,
    /// The termination with its details.
    pub termination_detail: Termination,
    /// The goal of the carried point, m.
    pub goal_m: [f32; 3],
}

/// What the episode loop reports after each control step (for recording, publishing, drawing).
#[derive(Debug)]
pub struct StepReport<'a> {
    /// Control step index, from 0.
    pub step: u64,
    /// Simulated time after the step, s.
    pub time_s: f64,
    /// What the controller saw.
    pub observation: &'a TeamState,
    /// What it commanded.
    pub actions: &'a [Stick],
    /// The true state after the step.
    pub state: &'a TeamState,
    /// Reward of the step.
    pub reward: f32,
    /// Metrics of the true state after the step.
    pub metrics: &'a StepMetrics,
    /// The goal.
    pub goal_m: Vec3,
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

/// The reward model of a scenario for a simulation's cable geometry.
pub fn reward_model(s: &Scenario, sim: &Simulation) -> RewardModel {
    RewardModel {
        cfg: s.reward.clone(),
        cables: sim.cable_geometry().clone(),
        offsets_m: s.formation_offsets(),
        leader: s.team.leader,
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
    let mut sim = Simulation::new(s, seed)?;
    let goal = episode_goal(s, episode, seed);
    let rewards = reward_model(s, &sim);
    let offsets = s.formation_offsets();
    let leader = s.team.leader;
    let dt = s.world.control_dt_s;
    let steps_max = s.control_steps_per_episode();
    let hold_steps = (s.episode.success_hold_s / dt).round() as u64;

    controller.reset();
    let mut actions = vec![Stick::default(); s.team.drones];
    let mut held = 0u64;
    let mut succeeded = false;
    let mut max_swing: f32 = 0.0;
    let mut formation_sum = 0.0f64;
    let mut return_ = 0.0f64;
    let mut steps = 0u64;
    let mut final_error = (sim.true_state().carried_position_m(leader) - goal).length();
    let mut termination = Termination::Timeout;

    while steps < steps_max {
        let observation = sim.observe();
        controller.act(&observation, goal, &mut actions);
        let ended = sim.step_control(&actions)?;
        let state = sim.true_state();
        let metrics = step_metrics(&state, sim.cable_geometry(), &offsets, leader, goal);
        let reward = if state.is_finite() {
            rewards.reward(&state, &actions, goal)
        } else {
            f32::NAN
        };
        if metrics.goal_error_m.is_finite() {
            final_error = metrics.goal_error_m;
            max_swing = max_swing.max(metrics.max_swing_deg());
            formation_sum += metrics.mean_follower_error_m(leader) as f64;
        }
        if reward.is_finite() {
            return_ += reward as f64;
        }
        on_step(&StepReport {
            step: steps,
            time_s: sim.time_s(),
            observation: &observation,
            actions: &actions,
            state: &state,
            reward,
            metrics: &metrics,
            goal_m: goal,
        });
        steps += 1;
        if let Some(t) = ended {
            termination = t;
            break;
        }
        held = if metrics.goal_error_m < s.episode.success_radius_m {
            held + 1
        } else {
            0
        };
        succeeded |= held >= hold_steps;
        if succeeded && s.episode.stop_on_success {
            termination = Termination::Success;
            break;
        }
    }
    Ok(EpisodeSummary {
        episode,
        seed,
        controller: controller.name().to_string(),
        success: succeeded && !termination.is_failure(),
        final_payload_error_m: final_error,
        max_swing_deg: max_swing,
        mean_formation_error_m: if steps > 0 {
            (formation_sum / steps as f64) as f32
        } else {
            0.0
        },
        return_: return_ as f32,
        steps,
        sim_time_s: steps as f64 * dt as f64,
        termination: termination.name().to_string(),
        termination_detail: termination,
        goal_m: goal.to_array(),
    })
}
