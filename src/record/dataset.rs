//! Flight data for learning from a recording: the transitions of its states and actions.

use super::messages::{ActionMsg, StateMsg};
use super::replay::ReplayError;
use super::{schema, Recording};
use crate::pets::dataset::{Dataset, DatasetBuilder};
use crate::scenario::Scenario;

/// Builds a dataset from a recording's states and actions (teleop, PID or MPC sessions).
/// A recording that cannot be read, or holds no usable scenario, is an error saying so.
pub fn dataset_from_recording(rec: &Recording, name: &str) -> Result<Dataset, ReplayError> {
    let session = rec.session(name)?;
    let scenario = Scenario::from_recorded_toml(&session.scenario_toml, name)
        .map_err(|e| ReplayError::Invalid(e.to_string()))?;
    let states: Vec<StateMsg> = rec
        .decode(schema::STATE.name)
        .map_err(ReplayError::Invalid)?;
    let actions: Vec<ActionMsg> = rec
        .decode(schema::ACTION.name)
        .map_err(ReplayError::Invalid)?;
    let actions: std::collections::BTreeMap<(u64, u64), &ActionMsg> =
        actions.iter().map(|a| ((a.episode, a.step), a)).collect();
    let mut builder = DatasetBuilder::new(&scenario);
    let mut previous: Option<&StateMsg> = None;
    for s in &states {
        match previous {
            Some(p) if p.episode == s.episode && p.step + 1 == s.step => {
                if let Some(a) = actions.get(&(s.episode, s.step)) {
                    builder.push(&p.to_state(), &a.to_sticks(), &s.to_state());
                }
            }
            Some(p) if p.episode != s.episode => builder.end_episode(),
            _ => {}
        }
        previous = Some(s);
    }
    Ok(builder.finish())
}
