//! `skyhaul bench`: simulation speed for teams of 1, 3 and 8 drones, flown by the PID team on the
//! default scenario (wind and noise on). Wall time is measured here, outside the simulation.

use crate::control::team::TeamController;
use crate::episode::{episode_seed, run_episode};
use crate::scenario::Scenario;
use serde::Serialize;
use std::time::Instant;

/// One team size's figures.
#[derive(Debug, Clone, Serialize)]
pub struct SimBenchResult {
    /// Drones in the team.
    pub drones: usize,
    /// Physics step, s.
    pub physics_dt_s: f32,
    /// Simulated time flown, s.
    pub sim_time_s: f64,
    /// Wall time it took, s.
    pub wall_time_s: f64,
    /// Physics steps per wall second (with controllers, metrics and rewards in the loop).
    pub physics_steps_per_s: f64,
    /// Control steps per wall second.
    pub control_steps_per_s: f64,
    /// Simulated seconds per wall second.
    pub realtime_factor: f64,
}

/// The default scenario resized to `drones` drones in a regular polygon.
pub fn scenario_with_drones(base: &Scenario, drones: usize) -> Scenario {
    let mut s = base.clone();
    s.team.drones = drones;
    s.team.leader = 0;
    s.team.formation_offsets_m.clear();
    s.payload.attachment_points_m.clear();
    s.team.formation_radius_m = if drones > 4 { 1.0 } else { 0.8 };
    s
}

/// Flies at least `sim_seconds` of simulated time with `drones` drones and times it.
pub fn bench_simulation(
    base: &Scenario,
    drones: usize,
    sim_seconds: f64,
) -> anyhow::Result<SimBenchResult> {
    let s = scenario_with_drones(base, drones);
    s.validate()
        .map_err(|(f, m)| anyhow::anyhow!("bench scenario: {f}: {m}"))?;
    let mut controller = TeamController::new(&s);
    let mut sim_time = 0.0;
    let mut control_steps = 0u64;
    let start = Instant::now();
    let mut episode = 0;
    while sim_time < sim_seconds {
        let summary = run_episode(
            &s,
            &mut controller,
            episode,
            episode_seed(1, episode),
            &mut |_| {},
        )?;
        sim_time += summary.sim_time_s;
        control_steps += summary.steps;
        episode += 1;
    }
    let wall = start.elapsed().as_secs_f64();
    let physics_steps = control_steps * s.physics_steps_per_control() as u64;
    Ok(SimBenchResult {
        drones,
        physics_dt_s: s.world.physics_dt_s,
        sim_time_s: sim_time,
        wall_time_s: wall,
        physics_steps_per_s: physics_steps as f64 / wall,
        control_steps_per_s: control_steps as f64 / wall,
        realtime_factor: sim_time / wall,
    })
}

/// Recording cost on the 3-drone default scenario.
#[derive(Debug, Clone, Serialize)]
pub struct RecordingBenchResult {
    /// Simulated time flown per run, s.
    pub sim_time_s: f64,
    /// Real-time factor flying without recording.
    pub realtime_factor_plain: f64,
    /// Real-time factor flying and recording.
    pub realtime_factor_recording: f64,
    /// Slow-down from recording, % of the plain simulation speed.
    pub overhead_percent: f64,
    /// Recording size per simulated minute, bytes.
    pub bytes_per_sim_minute: f64,
    /// Speed of `replay --verify` (read, re-simulate, compare), simulated seconds per wall second.
    pub replay_verify_realtime_factor: f64,
}

/// Flies the default scenario with and without recording, then verifies the recording.
pub fn bench_recording(base: &Scenario, sim_seconds: f64) -> anyhow::Result<RecordingBenchResult> {
    use crate::control::modal::ModalController;
    use crate::control::{Controller, Mode};
    use crate::episode::EpisodeRunner;
    use crate::record::{replay, Recorder, Recording, SessionInfo};
    let s = base.clone();
    let episodes = (sim_seconds / s.episode.duration_s as f64).ceil().max(1.0) as u64;
    let info = SessionInfo {
        scenario_toml: s.to_toml_string(),
        scenario_name: s.name.clone(),
        base_seed: 1,
        episodes,
        controller: "pid".into(),
        command_line: "skyhaul bench".into(),
    };
    let dir = std::env::temp_dir().join(format!("skyhaul-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let path = dir.join("bench.mcap");
    let run = |record: bool| -> anyhow::Result<(f64, f64)> {
        let mut recorder = if record {
            Some(Recorder::create(&path, &s, &info)?)
        } else {
            None
        };
        let mut controller = ModalController::new(&s, Mode::Pid);
        let mut sim_time = 0.0;
        let start = Instant::now();
        for episode in 0..episodes {
            let mut runner = EpisodeRunner::new(&s, episode, episode_seed(1, episode))?;
            controller.reset();
            if let Some(r) = recorder.as_mut() {
                r.episode_start(&runner, controller.name())?;
            }
            while !runner.is_done() {
                let report = runner.step(&mut controller, &[])?;
                if let Some(r) = recorder.as_mut() {
                    r.step(episode, &report, &[])?;
                }
            }
            if let Some(r) = recorder.as_mut() {
                r.episode_end(&runner.summary())?;
            }
            sim_time += runner.summary().sim_time_s;
        }
        if let Some(r) = recorder {
            r.finish()?;
        }
        Ok((sim_time, start.elapsed().as_secs_f64()))
    };
    let (sim_time, plain_wall) = run(false)?;
    let (_, recording_wall) = run(true)?;
    let bytes = std::fs::metadata(&path)?.len() as f64;
    let start = Instant::now();
    let rec = Recording::read(&path)?;
    let outcome = replay(&rec, "bench", false)?;
    let verify_wall = start.elapsed().as_secs_f64();
    anyhow::ensure!(
        outcome.first_difference.is_none(),
        "bench recording does not replay: {:?}",
        outcome.first_difference
    );
    std::fs::remove_dir_all(&dir).ok();
    Ok(RecordingBenchResult {
        sim_time_s: sim_time,
        realtime_factor_plain: sim_time / plain_wall,
        realtime_factor_recording: sim_time / recording_wall,
        overhead_percent: 100.0 * (recording_wall - plain_wall) / plain_wall,
        bytes_per_sim_minute: bytes / (sim_time / 60.0),
        replay_verify_realtime_factor: sim_time / verify_wall,
    })
}
