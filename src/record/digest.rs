//! A fingerprint of a flown episode: SHA-256 over every step's state and action bits, in step
//! order. The flight computes it as it goes (`fly --json` prints it as `trace_sha256`) and a
//! recording gives the same one back, so two runs of one job (on two machines, two sweep
//! backends) can be compared without moving the recordings.

use super::messages::{ActionMsg, StateMsg};
use super::{schema, Recording};
use crate::episode::StepReport;
use sha2::{Digest, Sha256};

/// The running fingerprint of one episode.
#[derive(Clone, Default)]
pub struct TraceDigest {
    hasher: Sha256,
}

impl TraceDigest {
    /// An empty fingerprint.
    pub fn new() -> TraceDigest {
        TraceDigest::default()
    }

    /// Adds a step as the recording holds it.
    pub fn add(&mut self, state: &StateMsg, action: &ActionMsg) {
        // A non-finite value is recorded as null and read back as NaN: every NaN counts alike.
        let bits = |x: f32| {
            if x.is_nan() { f32::NAN } else { x }
                .to_bits()
                .to_le_bytes()
        };
        self.hasher.update(state.step.to_le_bytes());
        state.for_each_value(|v| self.hasher.update(bits(v)));
        for stick in &action.sticks {
            for v in stick {
                self.hasher.update(bits(v.0));
            }
        }
    }

    /// Adds a step as it was flown.
    pub fn add_report(&mut self, episode: u64, step: u64, report: &StepReport) {
        let state = StateMsg::new(episode, step, report.time_s, &report.state);
        let action = ActionMsg::new(episode, step, report.time_s, "", &report.actions);
        self.add(&state, &action);
    }

    /// The fingerprint, as 64 hex digits.
    pub fn hex(self) -> String {
        hex(&self.hasher.finalize())
    }

    /// The fingerprint of episode `episode` of a recording (None if it holds no step of it).
    pub fn of_recording(rec: &Recording, episode: u64) -> Result<Option<String>, String> {
        let states: Vec<StateMsg> = rec.decode(schema::STATE.name)?;
        let actions: Vec<ActionMsg> = rec.decode(schema::ACTION.name)?;
        let actions: std::collections::BTreeMap<u64, &ActionMsg> = actions
            .iter()
            .filter(|a| a.episode == episode)
            .map(|a| (a.step, a))
            .collect();
        let mut digest = TraceDigest::new();
        let mut steps = 0;
        for s in states.iter().filter(|s| s.episode == episode) {
            let a = actions
                .get(&s.step)
                .ok_or_else(|| format!("episode {episode} step {}: no action", s.step))?;
            digest.add(s, a);
            steps += 1;
        }
        Ok((steps > 0).then(|| digest.hex()))
    }
}

/// Bytes as lowercase hex digits, two per byte.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}
