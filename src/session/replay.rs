//! Replaying a recording: rebuild the world from the recorded scenario and seeds, apply the
//! recorded operator inputs at their steps and the recorded actions, and compare every state bit
//! for bit. With `replan`, the controllers are re-run too and their actions compared.

use super::{Session, SessionError, SessionParts};
use crate::control::modal::ModalController;
use crate::control::{Controller, Mode, OperatorInput};
use crate::episode::EpisodeSummary;
use crate::record::messages::{ActionMsg, ControllerMsg, EpisodeEventMsg, InputMsg, StateMsg};
use crate::record::{schema, Recording, RecordingError};
use crate::scenario::Scenario;
use serde::Serialize;
use std::collections::BTreeMap;

/// The first place where the replay differs from the recording.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Difference {
    /// Episode.
    pub episode: u64,
    /// Control step.
    pub step: u64,
    /// Topic.
    pub channel: String,
    /// Field within the message.
    pub field: String,
    /// What the recording holds.
    pub recorded: String,
    /// What the replay gave.
    pub replayed: String,
}

impl std::fmt::Display for Difference {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "episode {} step {}: {} field {}: recorded {}, replayed {}",
            self.episode, self.step, self.channel, self.field, self.recorded, self.replayed
        )
    }
}

/// The outcome of a replay.
#[derive(Debug, Clone, Serialize)]
pub struct ReplayOutcome {
    /// Episodes replayed.
    pub episodes: u64,
    /// Control steps compared.
    pub steps: u64,
    /// Whether the controllers were re-run.
    pub replanned: bool,
    /// The first difference, if any.
    pub first_difference: Option<Difference>,
    /// The replayed episodes' summaries.
    pub summaries: Vec<EpisodeSummary>,
    /// What was wrong with the file (the replay covers what could be read).
    pub damage: Option<String>,
}

/// A recording that cannot be replayed.
pub type ReplayError = RecordingError;

fn sim_error(e: SessionError) -> ReplayError {
    ReplayError::Invalid(e.to_string())
}

fn bits_equal(recorded: f32, replayed: f32) -> bool {
    // A non-finite value is recorded as null (read back as NaN): any NaN matches it.
    recorded.to_bits() == replayed.to_bits() || (recorded.is_nan() && replayed.is_nan())
}

fn show(x: f32) -> String {
    format!("{x:e} (bits {:#010x})", x.to_bits())
}

/// The controller a session starts with, rebuilt for `--replan`: the modal controller in the
/// recorded mode, with an MPC for every model attached to the recording (the start model and
/// those learned in the session, chosen by the recorded `model` inputs); a session that started
/// in MPC must have its start model.
pub fn session_controller(
    scenario: &Scenario,
    name: &str,
    rec: &Recording,
) -> Result<ModalController, String> {
    let mode = match name {
        "pid" => Mode::Pid,
        "teleop" => Mode::Teleop,
        "mpc" => Mode::Mpc,
        other => return Err(format!("cannot re-run controller `{other}`")),
    };
    let mut planners: Vec<(String, Box<dyn Controller>)> = Vec::new();
    for attachment in rec
        .attachments
        .iter()
        .filter(|a| schema::is_model_attachment(&a.name))
    {
        let a = crate::pets::planner::ModelAttachment::from_bytes(&attachment.data)
            .map_err(|e| format!("model attachment `{}`: {e}", attachment.name))?;
        let mpc = match a.model {
            Some(model) => crate::pets::planner::MpcController::new(scenario, model, a.planner),
            None => crate::pets::planner::MpcController::with_simulator(scenario, a.planner),
        }
        .map_err(|e| e.to_string())?;
        planners.push((attachment.name.clone(), Box::new(mpc)));
    }
    let start = planners
        .iter()
        .position(|(n, _)| n == schema::MODEL_ATTACHMENT)
        .map(|i| planners.remove(i).1);
    if start.is_none() && mode == Mode::Mpc {
        return Err("the MPC's model is not attached to the recording".into());
    }
    let mut controller = ModalController::with_planner(scenario, mode, start);
    for (name, planner) in planners {
        controller.add_planner(&name, planner);
    }
    // A piece of a split recording starts with the planner chosen in an earlier piece.
    let selected = rec
        .metadata
        .get(schema::SESSION_METADATA)
        .and_then(|m| m.get(schema::SELECTED_PLANNER));
    if let Some(name) = selected {
        if controller.planner_name() != Some(name.as_str()) {
            controller.on_input(&OperatorInput::Model { name: name.clone() });
            if controller.planner_name() != Some(name.as_str()) {
                return Err(format!(
                    "the piece starts with planner `{name}`, which is not attached to it"
                ));
            }
        }
    }
    Ok(controller)
}

/// A recording re-simulates only with the simulation version that made it: another version's
/// steps differ by design, and saying so beats reporting the first diverging step.
pub fn same_simulation(recorded: u32, path: &str) -> Result<(), ReplayError> {
    let current = crate::sim::SIMULATION_VERSION;
    if recorded == current {
        return Ok(());
    }
    Err(ReplayError::Invalid(format!(
        "{path} was recorded by simulation version {recorded} and this skyhaul simulates version \
         {current}: its physics steps differ, so it cannot replay bit for bit (`inspect` still \
         reads it; replay it with a skyhaul of version {recorded})"
    )))
}

/// Replays a recording through a [`Session`] (no recorder, no bus). `path` names it in errors.
pub fn replay(rec: &Recording, path: &str, replan: bool) -> Result<ReplayOutcome, ReplayError> {
    let info = rec.session(path)?;
    same_simulation(rec.simulation_version()?, path)?;
    let scenario =
        Scenario::from_recorded_toml(&info.scenario_toml, &format!("{path} (recorded scenario)"))
            .map_err(|e| ReplayError::Invalid(e.to_string()))?;
    let invalid = ReplayError::Invalid;
    let events: Vec<EpisodeEventMsg> = rec.decode(schema::EPISODE.name).map_err(invalid)?;
    let actions: Vec<ActionMsg> = rec.decode(schema::ACTION.name).map_err(invalid)?;
    let states: Vec<StateMsg> = rec.decode(schema::STATE.name).map_err(invalid)?;
    let inputs: Vec<InputMsg> = rec.decode(schema::INPUT.name).map_err(invalid)?;
    let diagnostics: Vec<ControllerMsg> = rec.decode(schema::CONTROLLER.name).map_err(invalid)?;
    let diagnostics_at: BTreeMap<(u64, u64), &serde_json::Value> = diagnostics
        .iter()
        .map(|d| ((d.episode, d.step), &d.diagnostics))
        .collect();
    let mut actions_at: BTreeMap<(u64, u64), &ActionMsg> = BTreeMap::new();
    for a in &actions {
        actions_at.insert((a.episode, a.step), a);
    }
    let mut states_at: BTreeMap<(u64, u64), &StateMsg> = BTreeMap::new();
    for s in &states {
        states_at.insert((s.episode, s.step), s);
    }
    // The controller's recorded decisions (detections, a re-formed team), for the metrics of a
    // replay that does not re-run it.
    let mut decisions_at: BTreeMap<(u64, u64), Vec<crate::control::TeamDecision>> = BTreeMap::new();
    for e in &events {
        if let Some(d) = e
            .team
            .as_ref()
            .and_then(|t| t.decision().map(|d| (t.step, d)))
        {
            decisions_at.entry((e.episode, d.0)).or_default().push(d.1);
        }
    }
    let mut inputs_at: BTreeMap<(u64, u64), Vec<(OperatorInput, &'static str)>> = BTreeMap::new();
    for i in &inputs {
        inputs_at
            .entry((i.episode, i.step))
            .or_default()
            .push((i.input.clone(), "recording"));
    }
    // Without --replan the controller is never consulted: the recorded actions fly.
    let controller = if replan {
        session_controller(&scenario, &info.controller, rec).map_err(invalid)?
    } else {
        ModalController::with_planner(&scenario, Mode::Pid, None)
    };

    let mut outcome = ReplayOutcome {
        episodes: 0,
        steps: 0,
        replanned: replan,
        first_difference: None,
        summaries: Vec::new(),
        damage: rec.damage.clone(),
    };
    let mut parts = Some(SessionParts {
        scenario,
        base_seed: 0,
        controller,
        recorder: None,
        bus: None,
        foxglove: None,
        hold_mode: false,
    });
    let mut session: Option<Session> = None;
    for start in events.iter().filter(|e| e.event == "start") {
        let episode = start.episode;
        let started = match (session.as_mut(), parts.take()) {
            (Some(s), _) => s.next_episode_at(episode, start.seed),
            (None, Some(p)) => Session::start_at(p, episode, start.seed).map(|s| {
                session = Some(s);
            }),
            (None, None) => unreachable!("the session starts with the first episode"),
        };
        started.map_err(|e| ReplayError::Invalid(format!("episode {episode}: {e}")))?;
        let session = session.as_mut().expect("started above");
        outcome.episodes += 1;
        let mut step = 0u64;
        while let Some(recorded_action) = actions_at.get(&(episode, step)) {
            if session.episode_done() {
                return Err(ReplayError::Invalid(format!(
                    "episode {episode}: the replay ended at step {step} but the recording goes on"
                )));
            }
            let step_inputs = inputs_at.get(&(episode, step)).map_or(&[][..], |v| v);
            let report = if replan {
                if let Some(d) = diagnostics_at.get(&(episode, step)) {
                    session.follow_recorded(d);
                }
                let report = session.step(step_inputs).map_err(sim_error)?;
                let replanned = ActionMsg {
                    releases: report.releases.clone(),
                    ..ActionMsg::new(episode, step, 0.0, "", &report.actions)
                };
                if let Some(d) = first_action_difference(recorded_action, &replanned) {
                    outcome.first_difference = Some(d);
                    return Ok(outcome);
                }
                report
            } else {
                let releases = recorded_action.releases.clone();
                let decisions = decisions_at.remove(&(episode, step)).unwrap_or_default();
                session
                    .step_recorded(
                        step_inputs,
                        recorded_action.to_sticks(),
                        releases,
                        decisions,
                    )
                    .map_err(sim_error)?
            };
            outcome.steps += 1;
            if let Some(recorded_state) = states_at.get(&(episode, step)) {
                let replayed = StateMsg::new(episode, step, report.time_s, &report.state);
                if let Some(d) = first_state_difference(recorded_state, &replayed) {
                    outcome.first_difference = Some(d);
                    return Ok(outcome);
                }
            }
            step += 1;
        }
        // A complete episode must also end the same way.
        let recorded_end = events
            .iter()
            .find(|e| e.event == "end" && e.episode == episode)
            .and_then(|e| e.summary.clone());
        let summary = session.runner().summary();
        if let Some(end) = recorded_end {
            let interrupted = end.termination == "interrupted";
            if !interrupted && end.termination != summary.termination {
                outcome.first_difference = Some(Difference {
                    episode,
                    step,
                    channel: schema::EPISODE.name.into(),
                    field: "summary.termination".into(),
                    recorded: end.termination.clone(),
                    replayed: summary.termination.clone(),
                });
                return Ok(outcome);
            }
        }
        outcome.summaries.push(summary);
    }
    Ok(outcome)
}

/// The first stick whose bits differ between the recorded and the re-run action, else the
/// releases if they differ.
fn first_action_difference(recorded: &ActionMsg, replanned: &ActionMsg) -> Option<Difference> {
    let difference = |field: String, recorded_value: String, replayed: String| Difference {
        episode: recorded.episode,
        step: recorded.step,
        channel: schema::ACTION.name.into(),
        field,
        recorded: recorded_value,
        replayed,
    };
    for (d, (rec_stick, new_stick)) in recorded.sticks.iter().zip(&replanned.sticks).enumerate() {
        for (k, name) in ["roll", "pitch", "yaw_rate", "throttle"].iter().enumerate() {
            if !bits_equal(rec_stick[k].0, new_stick[k].0) {
                let (a, b) = (show(rec_stick[k].0), show(new_stick[k].0));
                return Some(difference(format!("sticks[{d}].{name}"), a, b));
            }
        }
    }
    (recorded.releases != replanned.releases).then(|| {
        let (a, b) = (
            format!("{:?}", recorded.releases),
            format!("{:?}", replanned.releases),
        );
        difference("releases".into(), a, b)
    })
}

/// The first state value whose bits differ between the recording and the replay.
fn first_state_difference(recorded: &StateMsg, replayed: &StateMsg) -> Option<Difference> {
    let (episode, step) = (recorded.episode, recorded.step);
    let difference = |field: String, recorded: String, replayed: String| Difference {
        episode,
        step,
        channel: schema::STATE.name.into(),
        field,
        recorded,
        replayed,
    };
    let want = recorded.named_values();
    let got = replayed.named_values();
    if want.len() != got.len() {
        return Some(difference(
            "(number of values)".into(),
            want.len().to_string(),
            got.len().to_string(),
        ));
    }
    want.iter()
        .zip(&got)
        .find(|((_, w), (_, g))| !bits_equal(*w, *g))
        .map(|((name, w), (_, g))| difference(name.clone(), show(*w), show(*g)))
}
