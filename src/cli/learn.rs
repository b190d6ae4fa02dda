//! `skyhaul learn`: the PETS loop, with a progress bar per phase and wall time per phase.

use super::*;

/// Arguments of `skyhaul learn`.
#[derive(Debug, Clone, clap::Args)]
pub struct LearnArgs {
    /// The scenario and its overrides.
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Seed of data collection, training and planning.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Initial data from a dataset file (`collect`'s output); repeatable.
    #[arg(long)]
    pub data: Vec<PathBuf>,
    /// Initial data from a recording (a teleop session, say); repeatable.
    #[arg(long = "from-recording")]
    pub from_recording: Vec<PathBuf>,
    /// Simulated seconds of initial PID data, on top of `--data`/`--from-recording`
    /// (0: none).
    #[arg(long, default_value_t = 120.0)]
    pub initial_s: f64,
    /// Exploration noise on the leader's stick while collecting the initial PID data.
    #[arg(long, default_value_t = 0.1)]
    pub action_noise: f32,
    /// Aggregation iterations K.
    #[arg(long, default_value_t = 10)]
    pub iterations: usize,
    /// Simulated seconds of MPC flight per iteration.
    #[arg(long, default_value_t = 60.0)]
    pub iteration_s: f64,
    /// Length of each episode, s (default: the scenario's).
    #[arg(long)]
    pub episode_s: Option<f32>,
    /// Sizes.
    #[command(flatten)]
    pub train: TrainOpts,
    /// Planner.
    #[command(flatten)]
    pub planner: PlannerArgs,
    /// The final model file.
    #[arg(short, long)]
    pub output: PathBuf,
}

pub(super) fn learn_cmd(args: LearnArgs) -> anyhow::Result<ExitCode> {
    use crate::pets::learn::{learn, LearnPlan, LearnProgress};
    let scenario = load_scenario_with_duration(&args.scenario, args.episode_s, "--episode-s")?;
    let per_episode = scenario.episode.duration_s as f64;
    anyhow::ensure!(
        args.initial_s >= 0.0 && args.initial_s.is_finite(),
        "--initial-s: {} is not a duration",
        args.initial_s
    );
    let initial_data = initial_data(&args, &scenario)?;
    let plan = LearnPlan {
        seed: args.seed,
        initial_data,
        initial_episodes: if args.initial_s == 0.0 {
            0
        } else {
            (args.initial_s / per_episode).floor().max(1.0) as u64
        },
        action_noise: args.action_noise,
        iterations: args.iterations,
        mpc_episodes: (args.iteration_s / per_episode).floor().max(1.0) as u64,
        // `--threads` serves the planner and the training alike.
        train: args
            .train
            .config(args.seed, args.planner.threads.unwrap_or(0))?,
        planner: args.planner.config(&scenario, args.seed),
    };
    // Wall time per phase, on stderr (stdout's iteration lines stay the same run to run).
    let started = std::time::Instant::now();
    let mut phase_started = std::time::Instant::now();
    let mut progress_bar: Option<indicatif::ProgressBar> = None;
    let mut printed: anyhow::Result<()> = Ok(());
    let model = learn(&scenario, &plan, &mut |p| match p {
        LearnProgress::Begin { phase, total } => {
            progress_bar = Some(bar(total, phase));
            phase_started = std::time::Instant::now();
        }
        LearnProgress::Tick => {
            if let Some(b) = &progress_bar {
                b.inc(1);
            }
        }
        LearnProgress::End { phase } => {
            if let Some(b) = progress_bar.take() {
                b.finish_and_clear();
            }
            eprintln!("{phase}: {:.1} s", phase_started.elapsed().as_secs_f64());
        }
        LearnProgress::Iteration(report) => {
            if printed.is_ok() {
                printed = serde_json::to_string(report)
                    .map_err(anyhow::Error::from)
                    .map(|line| println!("{line}"));
            }
        }
    })?;
    printed?;
    model.save(&args.output)?;
    eprintln!(
        "model written to {} ({:.1} s in all)",
        args.output.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}

/// The datasets and recordings given as initial data, each with its source label. Data from
/// another scenario (another hash) is used, with a warning: the model will say it was trained
/// on `scenario`.
fn initial_data(
    args: &LearnArgs,
    scenario: &Scenario,
) -> anyhow::Result<Vec<(String, crate::pets::dataset::Dataset)>> {
    let mut out = Vec::new();
    for f in &args.data {
        let d = crate::pets::dataset::Dataset::load(f)?;
        out.push((format!("data {}", f.display()), d));
    }
    for f in &args.from_recording {
        let rec = read_recording(f)?;
        let d = crate::record::dataset_from_recording(&rec, &f.display().to_string())?;
        out.push((format!("recording {}", f.display()), d));
    }
    for (source, d) in &out {
        if !crate::pets::dataset::same_world(d.header.scenario_hash, scenario) {
            eprintln!(
                "warning: {source} was flown in scenario `{}` (another hash than `{}`'s)",
                d.header.scenario, scenario.name
            );
        }
        anyhow::ensure!(!d.is_empty(), "{source}: no transitions");
    }
    Ok(out)
}
