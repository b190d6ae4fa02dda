//! Learning in the dashboard (`l`): a model trained on everything flown in the session so far,
//! in a worker thread at the lowest CPU priority (on Linux), so that the flight and the drawing
//! keep real time. The simulation thread keeps the session's transitions (teleop, PID and MPC
//! steps, filtered as for any dataset), starts a [`Trainer`] on a copy of them and polls it;
//! when a model is done it is saved beside the recording, attached to it and flown by `m`.

use crate::pets::dataset::Dataset;
use crate::pets::model::{Ensemble, TrainConfig};
use crate::pets::trainer::{train, EpochProgress, TrainReport};
use crate::scenario::Scenario;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, TryRecvError};
use std::thread::JoinHandle;

/// Transitions a session must have flown before `l` trains on them.
pub const MIN_ROWS: usize = 100;

/// How the dashboard learns.
#[derive(Debug, Clone)]
pub struct LiveLearning {
    /// Training settings (sizes, epochs, seed; `threads` 1 leaves the other cores to the
    /// flight).
    pub train: TrainConfig,
    /// The planner the learned models fly with.
    pub planner: crate::pets::planner::PlannerConfig,
    /// Learned model `k` is saved as `<prefix>.model-<k>.safetensors` (the prefix is the
    /// recording's path without `.mcap`).
    pub models_prefix: PathBuf,
    /// `l` trains on the latest this many simulated seconds of the session (older flight is let
    /// go, so memory and training time stay bounded in a long session).
    pub window_s: f64,
}

impl LiveLearning {
    /// The file of learned model `k`.
    pub fn model_path(&self, k: usize) -> PathBuf {
        let mut name = self
            .models_prefix
            .file_name()
            .map(|n| n.to_os_string())
            .unwrap_or_default();
        name.push(format!(".model-{k}.safetensors"));
        self.models_prefix.with_file_name(name)
    }
}

/// The name of learned model `k` (its attachment and its `model` input).
pub fn model_name(k: usize) -> String {
    format!("{}-{k}", crate::record::schema::MODEL_ATTACHMENT)
}

/// What the worker reports.
#[derive(Debug)]
pub enum TrainerEvent {
    /// An epoch is done.
    Epoch(EpochProgress),
    /// Training ended.
    Done(Result<Box<(Ensemble, TrainReport)>, String>),
}

/// A model being trained in the background.
pub struct Trainer {
    /// Which learned model of the session it is (1, 2, …).
    pub k: usize,
    /// Rows it trains on.
    pub rows: usize,
    events: Receiver<TrainerEvent>,
    handle: Option<JoinHandle<()>>,
}

impl Trainer {
    /// Starts training model `k` on `data`.
    pub fn start(
        k: usize,
        data: Dataset,
        scenario: &Scenario,
        cfg: &TrainConfig,
    ) -> std::io::Result<Trainer> {
        let (tx, rx) = mpsc::channel();
        let (scenario, cfg) = (scenario.clone(), cfg.clone());
        let rows = data.len();
        let handle = std::thread::Builder::new()
            .name("skyhaul-learn".into())
            .spawn(move || {
                lower_priority();
                let result = train(&data, &scenario, &cfg, &mut |p| {
                    let _ = tx.send(TrainerEvent::Epoch(*p));
                });
                let _ = tx.send(TrainerEvent::Done(
                    result.map(Box::new).map_err(|e| e.to_string()),
                ));
            })?;
        Ok(Trainer {
            k,
            rows,
            events: rx,
            handle: Some(handle),
        })
    }

    /// The next event, if one is waiting.
    pub fn poll(&mut self) -> Option<TrainerEvent> {
        match self.events.try_recv() {
            Ok(e) => Some(e),
            Err(TryRecvError::Empty) => None,
            Err(TryRecvError::Disconnected) => {
                let panicked = self.handle.take().is_some_and(|h| h.join().is_err());
                panicked.then(|| TrainerEvent::Done(Err("the training thread panicked".into())))
            }
        }
    }
}

/// The calling thread runs at the lowest priority (nice 19; Linux sets it per thread). Elsewhere
/// the worker keeps the normal priority.
fn lower_priority() {
    #[cfg(target_os = "linux")]
    // SAFETY: setpriority on the calling thread's id has no memory effects.
    unsafe {
        let _ = libc::setpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t, 19);
    }
}

/// Saves a learned model; the error names the file.
pub fn save_model(model: &Ensemble, path: &Path) -> Result<(), String> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    model.save(path).map_err(|e| e.to_string())
}

/// The scripted operator's flight (`assets/operator_flight.toml`), built in.
pub fn operator_flight() -> crate::control::script::InputScript {
    toml::from_str(include_str!("../../assets/operator_flight.toml"))
        .expect("the built-in operator flight is a valid script")
}
