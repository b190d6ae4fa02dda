//! Flight data for learning from a recording: the transitions of its states and actions.

use super::messages::{ActionMsg, EpisodeEventMsg, StateMsg};
use super::reader::RecordingError;
use super::{schema, Recording};
use crate::pets::dataset::{Dataset, DatasetBuilder};
use crate::scenario::Scenario;

/// Builds a dataset from a recording's states and actions (teleop, PID or MPC sessions).
/// A recording that cannot be read, or holds no usable scenario, is an error saying so. The
/// state before an episode's first step is not recorded; it is rebuilt from the recorded
/// scenario and the episode's seed (the simulation starts the same way every time).
pub fn dataset_from_recording(rec: &Recording, name: &str) -> Result<Dataset, RecordingError> {
    let session = rec.session(name)?;
    let scenario = Scenario::from_recorded_toml(&session.scenario_toml, name)
        .map_err(|e| RecordingError::Invalid(e.to_string()))?;
    let states: Vec<StateMsg> = rec
        .decode(schema::STATE.name)
        .map_err(RecordingError::Invalid)?;
    let actions: Vec<ActionMsg> = rec
        .decode(schema::ACTION.name)
        .map_err(RecordingError::Invalid)?;
    let actions: std::collections::BTreeMap<(u64, u64), &ActionMsg> =
        actions.iter().map(|a| ((a.episode, a.step), a)).collect();
    let events: Vec<EpisodeEventMsg> = rec
        .decode(schema::EPISODE.name)
        .map_err(RecordingError::Invalid)?;
    let seeds: std::collections::BTreeMap<u64, u64> = events
        .iter()
        .filter(|e| e.event == "start")
        .map(|e| (e.episode, e.seed))
        .collect();
    let mut builder = DatasetBuilder::new(&scenario);
    let mut previous: Option<(u64, u64, crate::sim::state::TeamState)> = None;
    for s in &states {
        let before = match &previous {
            Some((episode, step, state)) if *episode == s.episode && step + 1 == s.step => {
                Some(state.clone())
            }
            _ if s.step == 0 => match seeds.get(&s.episode) {
                Some(&seed) => Some(
                    crate::episode::EpisodeRunner::new(&scenario, s.episode, seed)
                        .map_err(|e| {
                            RecordingError::Invalid(format!("episode {}: {e}", s.episode))
                        })?
                        .sim()
                        .true_state(),
                ),
                None => None,
            },
            _ => None,
        };
        if previous.as_ref().is_some_and(|p| p.0 != s.episode) {
            builder.end_episode();
        }
        let state = s.to_state();
        if let (Some(b), Some(a)) = (before, actions.get(&(s.episode, s.step))) {
            builder.push(&b, &a.to_sticks(), &state);
        }
        previous = Some((s.episode, s.step, state));
    }
    Ok(builder.finish())
}
