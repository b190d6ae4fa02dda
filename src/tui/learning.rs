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

/// Real time kept by the dashboard while `l` trains (`skyhaul bench --dashboard-training`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct TrainingRealtime {
    /// The mode flown while training.
    pub mode: String,
    /// Transitions the model trained on.
    pub rows: usize,
    /// Simulated seconds flown before `l` (flat out).
    pub flown_before_s: f64,
    /// Wall time of the training, s.
    pub training_wall_s: f64,
    /// Simulated over wall time while training, at 1×.
    pub realtime_factor: f64,
    /// The lowest factor of any second of the training.
    pub worst_second: f64,
    /// Simulated over wall time at 1× in the 5 s before `l`, for comparison.
    pub before_training: f64,
    /// The training settings.
    pub model: String,
}

/// Flies the dashboard's simulation thread (no terminal) in `mode` — teleop from the scripted
/// operator, or MPC — for `flown_before_s` simulated seconds flat out, then at 1×; presses `l`
/// and measures how much real time the flight keeps while the model trains.
pub fn bench_dashboard_training(
    s: &Scenario,
    mode: crate::control::Mode,
    mpc: Result<super::live::MpcSetup, String>,
    learning: LiveLearning,
    flown_before_s: f64,
) -> Result<TrainingRealtime, super::TuiError> {
    use super::keys::KeyAction;
    use super::live::{LiveOptions, SimCommand, REAL_TIME, SPEEDS};
    use std::time::{Duration, Instant};
    let dir = std::env::temp_dir().join(format!("skyhaul-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let cfg = &learning.train;
    let model = format!(
        "{} x {} x {}, {} epochs, batch {}, {} thread(s)",
        cfg.ensemble, cfg.hidden_layers, cfg.hidden_units, cfg.epochs, cfg.batch_size, cfg.threads
    );
    let opts = LiveOptions {
        scenario: s.clone(),
        seed: 1,
        record: Some(dir.join("session.mcap")),
        mode: crate::control::Mode::Teleop,
        command_line: "skyhaul bench --dashboard-training".into(),
        speed: SPEEDS.len() - 1,
        bus: None,
        mpc,
        learning: LiveLearning {
            models_prefix: dir.join("session"),
            ..learning
        },
        script: Some(operator_flight()),
    };
    let super::live::SimulationThread {
        dashboard,
        commands: tx,
        handle: sim,
        ..
    } = super::live::spawn_simulation(opts)?;
    let send = |k: KeyAction| {
        let _ = tx.send(SimCommand::Key(k));
    };
    let now = || dashboard.lock().expect("dashboard lock").session_time_s;
    let stopped = || sim.is_finished();
    while now() < flown_before_s && !stopped() {
        std::thread::sleep(Duration::from_millis(10));
    }
    if mode == crate::control::Mode::Mpc {
        send(KeyAction::Mpc);
    }
    for _ in REAL_TIME..SPEEDS.len() - 1 {
        send(KeyAction::Slower);
    }
    std::thread::sleep(Duration::from_secs(1));
    let window = |seconds: f64| -> Vec<(Instant, f64)> {
        let mut samples = vec![(Instant::now(), now())];
        while samples[0].0.elapsed().as_secs_f64() < seconds && !stopped() {
            std::thread::sleep(Duration::from_millis(100));
            samples.push((Instant::now(), now()));
        }
        samples
    };
    let factor =
        |a: &(Instant, f64), b: &(Instant, f64)| (b.1 - a.1) / (b.0 - a.0).as_secs_f64().max(1e-9);
    let before = window(5.0);
    let before_training = factor(&before[0], before.last().expect("a sample"));
    send(KeyAction::Learn);
    let started = Instant::now();
    let mut samples = vec![(started, now())];
    let rows: Result<usize, String> = loop {
        std::thread::sleep(Duration::from_millis(100));
        samples.push((Instant::now(), now()));
        let d = dashboard.lock().expect("dashboard lock");
        match &d.learned {
            Some(Ok((_, rows))) => break Ok(*rows),
            Some(Err(why)) => break Err(format!("learning failed: {why}")),
            None if stopped() => break Ok(0),
            None => {}
        }
    };
    let training_wall_s = started.elapsed().as_secs_f64();
    let _ = tx.send(SimCommand::Quit);
    let result = sim
        .join()
        .map_err(|_| super::TuiError::Other("the simulation thread panicked".into()))?;
    let _ = std::fs::remove_dir_all(&dir);
    result?;
    let rows = rows.map_err(super::TuiError::Other)?;
    let last = samples.last().expect("a sample");
    let mut worst = f64::INFINITY;
    for (i, a) in samples.iter().enumerate() {
        if let Some(b) = samples[i..]
            .iter()
            .find(|b| (b.0 - a.0).as_secs_f64() >= 1.0)
        {
            worst = worst.min(factor(a, b));
        }
    }
    Ok(TrainingRealtime {
        mode: mode.name().into(),
        rows,
        flown_before_s,
        training_wall_s,
        realtime_factor: factor(&samples[0], last),
        worst_second: if worst.is_finite() { worst } else { 0.0 },
        before_training,
        model,
    })
}
