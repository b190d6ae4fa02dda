//! A session as the recording's messages, in the order they are written: each topic, log time
//! (simulated ns since the session's start, running on across episodes) and payload. The
//! recorder writes them to MCAP; the live Foxglove server (`--foxglove`) sends the same ones, so
//! what a live viewer sees and what the file holds match message for message.

use super::messages::{
    ActionMsg, ControllerMsg, EpisodeEventMsg, InputMsg, MetricsMsg, RewardMsg, StateMsg, F32,
};
use super::scene::{scene_messages, SceneGeometry};
use super::schema::{self, Topic};
use crate::episode::{EpisodeSummary, StepReport};
use crate::scenario::Scenario;
use crate::sim::state::TeamState;
use rapier3d::glamx::Vec3;
use serde::Serialize;

/// One message of the recording.
#[derive(Debug, Clone)]
pub struct Message {
    /// Its topic.
    pub topic: Topic,
    /// Simulated time since the session's start, ns.
    pub log_time_ns: u64,
    /// JSON, or protobuf for the Foxglove topics.
    pub data: Vec<u8>,
}

/// The recording's clock: log time in simulated ns since the session's start, counted in
/// control steps so it runs on across episodes. The recorder's stream and the live ROS node
/// keep one each, driven by the same episode starts, steps and ends.
#[derive(Debug, Clone)]
pub struct LogClock {
    control_dt_ns: u64,
    /// Control steps flown in earlier episodes.
    steps_before_episode: u64,
    steps_in_episode: u64,
}

impl LogClock {
    /// The clock of a session of `scenario`, at 0.
    pub fn new(scenario: &Scenario) -> LogClock {
        LogClock {
            control_dt_ns: control_dt_ns(scenario),
            steps_before_episode: 0,
            steps_in_episode: 0,
        }
    }

    /// The log time `steps_into_episode` steps into the current episode.
    pub fn at(&self, steps_into_episode: u64) -> u64 {
        (self.steps_before_episode + steps_into_episode) * self.control_dt_ns
    }

    /// The log time now (after the last step).
    pub fn now_ns(&self) -> u64 {
        self.at(self.steps_in_episode)
    }

    /// Steps flown in the current episode so far.
    pub fn steps_in_episode(&self) -> u64 {
        self.steps_in_episode
    }

    /// Control steps flown in the episodes before this one.
    pub fn steps_before_episode(&self) -> u64 {
        self.steps_before_episode
    }

    /// The control period, ns.
    pub fn control_dt_ns(&self) -> u64 {
        self.control_dt_ns
    }

    /// An episode starts.
    pub fn start_episode(&mut self) {
        self.steps_in_episode = 0;
    }

    /// Step `step` (from 0) of the episode was flown.
    pub fn stepped(&mut self, step: u64) {
        self.steps_in_episode = step + 1;
    }

    /// The episode ended: its steps count as before the next one.
    pub fn end_episode(&mut self) {
        self.steps_before_episode += self.steps_in_episode;
        self.steps_in_episode = 0;
    }
}

/// Turns a session's episodes and steps into the recording's messages.
#[derive(Debug, Clone)]
pub struct MessageStream {
    geometry: SceneGeometry,
    clock: LogClock,
    /// The current episode's seed (for its team events).
    episode_seed: u64,
}

/// A scenario's control period in whole ns, as every log time counts it (the f32 period widened
/// and rounded: 50 ms is 50,000,001 ns).
pub fn control_dt_ns(scenario: &Scenario) -> u64 {
    (scenario.world.control_dt_s as f64 * 1e9).round() as u64
}

fn json<T: Serialize>(topic: Topic, log_time_ns: u64, message: &T) -> Message {
    Message {
        topic,
        log_time_ns,
        data: serde_json::to_vec(message).expect("messages serialize"),
    }
}

impl MessageStream {
    /// The stream of a session of `scenario`.
    pub fn new(scenario: &Scenario) -> MessageStream {
        MessageStream {
            geometry: SceneGeometry::of(scenario),
            clock: LogClock::new(scenario),
            episode_seed: 0,
        }
    }

    /// Its log time.
    pub fn clock(&self) -> &LogClock {
        &self.clock
    }

    /// An episode's start: its event and the scene it starts from.
    pub fn episode_start(&mut self, msg: &EpisodeEventMsg, state: &TeamState) -> Vec<Message> {
        self.clock.start_episode();
        self.episode_seed = msg.seed;
        let t = self.clock.at(0);
        let mut out = vec![json(schema::EPISODE, t, msg)];
        let goal = Vec3::new(msg.goal_m[0].0, msg.goal_m[1].0, msg.goal_m[2].0);
        self.scene(&mut out, t, state, goal);
        out
    }

    /// One control step: its inputs, action, diagnostics, state, reward, metrics, scene and
    /// team events. `sources[i]` says where `r.inputs[i]` came from (keyboard, script, remote).
    pub fn step(&mut self, episode: u64, r: &StepReport, sources: &[String]) -> Vec<Message> {
        let start_ns = self.clock.at(r.step);
        let end_ns = self.clock.at(r.step + 1);
        let start_s = r.start_time_s;
        let mut out = Vec::with_capacity(10 + r.inputs.len());
        for (i, input) in r.inputs.iter().enumerate() {
            let source = sources
                .get(i)
                .cloned()
                .unwrap_or_else(|| "operator".to_string());
            let msg = InputMsg {
                episode,
                step: r.step,
                time_s: start_s,
                input: input.clone(),
                source,
            };
            out.push(json(schema::INPUT, start_ns, &msg));
        }
        out.push(json(
            schema::ACTION,
            start_ns,
            &ActionMsg::of_report(episode, r),
        ));
        if !r.diagnostics.is_null() {
            let msg = ControllerMsg {
                episode,
                step: r.step,
                time_s: start_s,
                controller: r.controller.clone(),
                diagnostics: r.diagnostics.clone(),
            };
            out.push(json(schema::CONTROLLER, start_ns, &msg));
        }
        out.push(json(
            schema::STATE,
            end_ns,
            &StateMsg::new(episode, r.step, r.time_s, &r.state),
        ));
        out.push(json(schema::REWARD, end_ns, &RewardMsg::new(episode, r)));
        out.push(json(schema::METRICS, end_ns, &MetricsMsg::new(episode, r)));
        self.scene(&mut out, end_ns, &r.state, r.goal_m);
        for e in &r.events {
            let msg = EpisodeEventMsg::of_team_event(episode, self.episode_seed, r, e);
            out.push(json(schema::EPISODE, end_ns, &msg));
        }
        self.clock.stepped(r.step);
        out
    }

    /// Counts a step without building its messages (nobody is listening).
    pub fn skip_step(&mut self, r: &StepReport) {
        self.clock.stepped(r.step);
    }

    /// The end of an episode, with its summary.
    pub fn episode_end(&mut self, summary: &EpisodeSummary) -> Vec<Message> {
        let msg = EpisodeEventMsg {
            event: "end".into(),
            episode: summary.episode,
            seed: summary.seed,
            time_s: summary.sim_time_s,
            goal_m: summary.goal_m.map(F32),
            controller: summary.controller.clone(),
            params: None,
            summary: Some(summary.clone()),
            team: None,
        };
        let t = self.clock.now_ns();
        self.clock.end_episode();
        vec![json(schema::EPISODE, t, &msg)]
    }

    /// Foxglove transforms (`/tf`), scene (`/scene`) and cloud (`/points`) of a state.
    fn scene(&self, out: &mut Vec<Message>, log_time_ns: u64, state: &TeamState, goal_m: Vec3) {
        // Bodies follow their /tf frames, so their shapes are re-sent only once a second (and at
        // an episode's start); cables and goal change every step.
        let full = self.clock.steps_in_episode().is_multiple_of(20);
        let [tf, scene, points] = scene_messages(&self.geometry, log_time_ns, state, goal_m, full);
        for (topic, data) in [
            (schema::TF, tf),
            (schema::SCENE, scene),
            (schema::POINTS, points),
        ] {
            out.push(Message {
                topic,
                log_time_ns,
                data,
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_run_on_across_episodes_as_the_recordings_log_times() {
        let mut c = LogClock::new(&Scenario::embedded_default());
        let dt = c.control_dt_ns();
        let at = |c: &mut LogClock, step| {
            c.stepped(step);
            c.now_ns()
        };
        c.start_episode();
        assert_eq!(at(&mut c, 0), dt);
        assert_eq!(at(&mut c, 9), 10 * dt);
        // Episode 1 starts after episode 0's ten steps.
        c.end_episode();
        c.start_episode();
        assert_eq!(at(&mut c, 0), 11 * dt);
        assert_eq!(at(&mut c, 4), 15 * dt);
        c.end_episode();
        c.start_episode();
        assert_eq!(at(&mut c, 0), 16 * dt);
    }
}
