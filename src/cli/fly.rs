//! `skyhaul fly`: episodes headless, one summary per episode, through the session loop.

use super::*;
use crate::episode::episode_seed;
use crate::record::digest::TraceDigest;

/// Arguments of `skyhaul fly`.
#[derive(Debug, Clone, clap::Args)]
pub struct FlyArgs {
    /// The scenario and its overrides.
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Controller (the mode the session starts in).
    #[arg(long, value_enum, default_value = "pid")]
    pub controller: Mode,
    /// Number of episodes.
    #[arg(long, default_value_t = 1)]
    pub episodes: u64,
    /// Base seed (episode k uses seed + k); default: the scenario's `seeds.base`.
    #[arg(long)]
    pub seed: Option<u64>,
    /// The first episode's index: `--first-episode K --episodes 1` flies episode K of the run
    /// alone, exactly as the whole run flies it (a sweep's job).
    #[arg(long, default_value_t = 0)]
    pub first_episode: u64,
    /// Episode length in simulated seconds (overrides the scenario's `episode.duration_s`).
    #[arg(long)]
    pub duration: Option<f32>,
    /// Operator inputs to apply at given steps (TOML `[[input]]` list; see docs/recordings.md).
    #[arg(long)]
    pub script: Option<PathBuf>,
    /// One JSON object per episode on stdout instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Record to this file (default: `recordings/<UTC time>-<scenario>-<seed>.mcap`).
    #[arg(long, conflicts_with = "no_record")]
    pub record: Option<PathBuf>,
    /// Do not record.
    #[arg(long)]
    pub no_record: bool,
    /// Splitting the recording into pieces.
    #[command(flatten, next_help_heading = "Recording in pieces")]
    pub split: SplitArgs,
    /// Pace the flight to the wall clock: 1 = real time, 2 = twice as fast (default: flat out).
    #[arg(long, num_args = 0..=1, default_missing_value = "1")]
    pub realtime: Option<f64>,
    /// Zenoh options.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// The live Foxglove server.
    #[command(flatten)]
    pub foxglove: FoxgloveArgs,
    /// Planner options (with `--controller mpc`).
    #[command(flatten)]
    pub planner: PlannerArgs,
}

pub(super) fn fly_cmd(args: FlyArgs) -> anyhow::Result<ExitCode> {
    let scenario = load_scenario_with_duration(&args.scenario, args.duration, "--duration")?;
    if let Some(f) = args.realtime {
        anyhow::ensure!(
            f.is_finite() && f > 0.0,
            "--realtime: the factor must be positive, got {f}"
        );
    }
    let script = match &args.script {
        Some(p) => InputScript::from_file(p)?,
        None => InputScript::default(),
    };
    let base_seed = args.seed.unwrap_or(scenario.seeds.base);
    let mut attachment: Option<Vec<u8>> = None;
    let (controller, mode_name) = match args.controller {
        Mode::Pid => (ModalController::new(&scenario, Mode::Pid), "pid"),
        Mode::Teleop => (ModalController::new(&scenario, Mode::Teleop), "teleop"),
        Mode::Mpc => {
            // Paced flight plans within the control period (`--live-share` of it, the rest for
            // physics, recording and publishing); flat-out flight keeps the fixed budget.
            let live_speed = args.realtime.map(|f| f as f32);
            let (planner, bytes) = mpc_planner(&args.planner, &scenario, base_seed, live_speed)?;
            attachment = bytes;
            (
                ModalController::with_planner(&scenario, Mode::Mpc, Some(planner)),
                "mpc",
            )
        }
    };
    let info = SessionInfo {
        scenario_toml: scenario.to_toml_string(),
        scenario_name: scenario.name.clone(),
        base_seed,
        episodes: args.episodes,
        controller: mode_name.to_string(),
        command_line: command_line(),
    };
    let bus = open_bus(&args.zenoh, &scenario)?;
    let foxglove = open_foxglove(&args.foxglove, &args.zenoh, &scenario)?;
    let recorder = if args.no_record {
        None
    } else {
        let path = args.record.clone().unwrap_or_else(|| {
            default_recording_path(Path::new("recordings"), &scenario.name, base_seed)
        });
        let split = args.split.policy(None)?;
        let mut r = Recorder::create_split(&path, &scenario, &info, split)?;
        if let Some(bytes) = &attachment {
            r.attach_model(crate::record::schema::MODEL_ATTACHMENT, bytes)?;
        }
        Some(r)
    };
    install_interrupt_handler();

    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    if !args.json {
        writeln!(
            out,
            "scenario {} ({} drones), controller {}",
            scenario.name, scenario.team.drones, mode_name
        )?;
        writeln!(out, "{}", table_header())?;
    }
    let mut pacer = Pacer::new(scenario.world.control_dt_s);
    let first = args.first_episode;
    let parts = SessionParts {
        scenario,
        base_seed,
        controller,
        recorder,
        bus: bus.map(std::sync::Arc::new),
        foxglove,
        hold_mode: false,
    };
    let mut session = Session::start_at(parts, first, episode_seed(base_seed, first))?;
    let mut summaries = Vec::new();
    let mut interrupted = false;
    // What a failing disk lost, as told so far (a loss is told when it begins and when the
    // recording resumes).
    let mut told = Vec::new();
    for episode in first..first.saturating_add(args.episodes) {
        if episode > first {
            session.next_episode()?;
        }
        let mut trace = TraceDigest::new();
        while !session.episode_done() {
            if INTERRUPTED.load(Ordering::SeqCst) {
                session.interrupt("interrupted by signal (Ctrl-C or SIGTERM)");
                break;
            }
            if let Some(f) = args.realtime {
                pacer.wait(f);
            }
            let step = session.runner().steps();
            let mut inputs: Vec<(OperatorInput, &'static str)> = script
                .at(episode, step)
                .into_iter()
                .map(|i| (i, "script"))
                .collect();
            for command in session.bus().map(|b| b.poll_commands()).unwrap_or_default() {
                match command {
                    RemoteCommand::Accepted(input) => {
                        eprintln!(
                            "remote command accepted at episode {episode} step {step}: {input:?}"
                        );
                        inputs.push((input, "remote"));
                    }
                    RemoteCommand::Rejected(why) => eprintln!("remote command rejected: {why}"),
                }
            }
            let report = session.step(&inputs)?;
            trace.add_report(episode, step, &report);
        }
        let summary = session.end_episode()?;
        tell_losses(&session.recording_losses(), &mut told);
        if args.json {
            let line = FlyJson {
                summary: &summary,
                trace_sha256: trace.hex(),
            };
            writeln!(out, "{}", serde_json::to_string(&line)?)?;
        } else {
            writeln!(out, "{}", table_row(&summary))?;
        }
        out.flush()?;
        interrupted = summary.termination == "interrupted";
        summaries.push(summary);
        if interrupted {
            break;
        }
    }
    if !args.json && !summaries.is_empty() {
        writeln!(out, "{}", totals(&summaries))?;
    }
    let mut lost = false;
    if let Some(recorded) = session.finish("the session ended")? {
        tell_losses(&recorded.losses, &mut told);
        eprintln!("recorded to {}", recorded_files_label(&recorded.files));
        for loss in &recorded.losses {
            eprintln!("error: {}", loss.describe());
        }
        lost = !recorded.losses.is_empty();
    }
    Ok(if interrupted {
        ExitCode::from(130)
    } else if lost {
        // The flight is complete; its recording is not.
        ExitCode::from(3)
    } else {
        ExitCode::SUCCESS
    })
}

/// Prints each recording loss when it begins and again when the recording resumes.
fn tell_losses(
    losses: &[crate::record::RecordingLoss],
    told: &mut Vec<crate::record::RecordingLoss>,
) {
    for loss in losses {
        if !told.contains(loss) {
            eprintln!("warning: {}", loss.describe());
        }
    }
    *told = losses.to_vec();
}

/// One line of `fly --json`: the episode's summary and the fingerprint of its steps.
#[derive(serde::Serialize)]
struct FlyJson<'a> {
    #[serde(flatten)]
    summary: &'a EpisodeSummary,
    /// [`TraceDigest`] of the episode (the same from its recording).
    trace_sha256: String,
}

pub(super) fn totals(summaries: &[EpisodeSummary]) -> String {
    let n = summaries.len() as f32;
    let ok = summaries.iter().filter(|s| s.success).count();
    let held = summaries.iter().filter(|s| s.held_at_end).count();
    let mean_err = summaries
        .iter()
        .map(|s| s.final_payload_error_m)
        .sum::<f32>()
        / n;
    let max_swing = summaries
        .iter()
        .map(|s| s.max_swing_deg)
        .fold(0.0, f32::max);
    format!(
        "success {ok}/{n} · held at end {held}/{n} · mean final error {mean_err:.3} m · max swing \
         {max_swing:.1}°",
        n = summaries.len()
    )
}

pub(super) fn table_header() -> String {
    format!(
        "{:>4} {:>6} {:>7} {:>4} {:>10} {:>9} {:>11} {:>9} {:>6} {:>7}  {}",
        "ep",
        "seed",
        "success",
        "held",
        "final_err",
        "max_swing",
        "formation",
        "return",
        "steps",
        "time_s",
        "termination"
    )
}

pub(super) fn table_row(s: &EpisodeSummary) -> String {
    format!(
        "{:>4} {:>6} {:>7} {:>4} {:>8.3} m {:>7.1} ° {:>9.3} m {:>9.2} {:>6} {:>7.2}  {}",
        s.episode,
        s.seed,
        if s.success { "yes" } else { "no" },
        if s.held_at_end { "yes" } else { "no" },
        s.final_payload_error_m,
        s.max_swing_deg,
        s.mean_formation_error_m,
        s.return_,
        s.steps,
        s.sim_time_s,
        s.termination
    )
}
