//! What recording costs: the same flights without and with an MCAP recording, alternating.

use super::*;

/// Recording cost on the 3-drone default scenario.
#[derive(Debug, Clone, Serialize)]
pub struct RecordingBenchResult {
    /// Simulated time flown per run, s.
    pub sim_time_s: f64,
    /// Real-time factor flying without recording.
    pub realtime_factor_plain: f64,
    /// Real-time factor flying and recording.
    pub realtime_factor_recording: f64,
    /// Slow-down from recording, % of the plain flight's wall time (medians of alternating
    /// runs, the recording's writer thread and the file's finishing included).
    pub overhead_percent: f64,
    /// Recording size per simulated minute, bytes.
    pub bytes_per_sim_minute: f64,
    /// Speed of `replay --verify` (read, re-simulate, compare), simulated seconds per wall second.
    pub replay_verify_realtime_factor: f64,
}

/// Plain and recording flights per recording measurement (alternating; medians are reported).
const RECORDING_ROUNDS: usize = 5;

/// Flies the default scenario without and with recording (alternating, [`RECORDING_ROUNDS`]
/// times each; medians), then verifies the recording.
pub fn bench_recording(base: &Scenario, sim_seconds: f64) -> anyhow::Result<RecordingBenchResult> {
    use crate::control::modal::ModalController;
    use crate::control::Mode;
    use crate::record::{Recorder, Recording, SessionInfo};
    use crate::session::replay;
    use crate::session::{Session, SessionParts};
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
    // Both runs fly through the same session loop as `fly`; only the recorder differs.
    let run = |record: bool| -> anyhow::Result<(f64, f64)> {
        let recorder = if record {
            Some(Recorder::create(&path, &s, &info)?)
        } else {
            None
        };
        let mut sim_time = 0.0;
        let start = Instant::now();
        let mut session = Session::start(SessionParts {
            scenario: s.clone(),
            base_seed: 1,
            controller: ModalController::new(&s, Mode::Pid),
            recorder,
            bus: None,
            foxglove: None,
            hold_mode: false,
        })?;
        for episode in 0..episodes {
            if episode > 0 {
                session.next_episode()?;
            }
            while !session.episode_done() {
                session.step(&[])?;
            }
            sim_time += session.end_episode()?.sim_time_s;
        }
        session.finish("the bench ended")?;
        Ok((sim_time, start.elapsed().as_secs_f64()))
    };
    // Alternating runs, medians: the machine is shared and noisy.
    let mut plain = Vec::new();
    let mut recording = Vec::new();
    let mut sim_time = 0.0;
    for _ in 0..RECORDING_ROUNDS {
        let (t, wall) = run(false)?;
        sim_time = t;
        plain.push(wall);
        recording.push(run(true)?.1);
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (plain_wall, recording_wall) = (median(&mut plain), median(&mut recording));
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
