//! `skyhaul bench --dashboard-training`: the dashboard's simulation thread (no terminal) flown
//! while `l` trains a model, and how much real time it keeps. It drives the live loop
//! (`live`) and reads what learning (`learning`) reports, so it sits above both.

use super::learning::{operator_flight, LiveLearning};
use crate::scenario::Scenario;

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
        split: Default::default(),
        mode: crate::control::Mode::Teleop,
        command_line: "skyhaul bench --dashboard-training".into(),
        speed: SPEEDS.len() - 1,
        bus: None,
        foxglove: None,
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
