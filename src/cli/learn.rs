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
    /// Initial data from a data plan (TOML, as `collect --plan` flies it). Given no data at
    /// all, `learn` flies the swing planner's recipe for the scenario
    /// (`DataPlan::recipe`: its PID, faster references, other winds, heavier payloads).
    #[arg(long)]
    pub plan: Option<PathBuf>,
    /// Simulated seconds of initial PID data (with `--action-noise`), on top of the data
    /// given; given instead of the recipe when there is none (0: none).
    #[arg(long)]
    pub initial_s: Option<f64>,
    /// Exploration noise on the leader's stick while collecting the initial PID data.
    #[arg(long, default_value_t = 0.1)]
    pub action_noise: f32,
    /// Aggregation iterations K [default: 1; 8 when the initial data is under 30 min of
    /// flight, a keyboard session, say].
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Simulated seconds of MPC flight per iteration [default: 600; 200 when the initial data
    /// is under 30 min of flight].
    #[arg(long)]
    pub iteration_s: Option<f64>,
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

/// Initial data under this much simulated flight, s, is a small start.
const SMALL_DATA_S: f64 = 1800.0;
/// Iterations and seconds of MPC flight per iteration after a small start.
const SMALL_DATA_SCHEDULE: (usize, f64) = (8, 200.0);
/// The same after a large one (the recipe, a data plan): one iteration of the swing planner.
const LARGE_DATA_SCHEDULE: (usize, f64) = (1, 600.0);

/// The iterations and seconds of MPC flight per iteration after `given_s` seconds of initial
/// data (the recipe's or a plan's included), each unless given.
fn schedule(given_s: f64, iterations: Option<usize>, iteration_s: Option<f64>) -> (usize, f64) {
    let (k, s) = if given_s < SMALL_DATA_S {
        SMALL_DATA_SCHEDULE
    } else {
        LARGE_DATA_SCHEDULE
    };
    (iterations.unwrap_or(k), iteration_s.unwrap_or(s))
}

pub(super) fn learn_cmd(args: LearnArgs) -> anyhow::Result<ExitCode> {
    use crate::pets::learn::{learn, LearnPlan, LearnProgress};
    let scenario = load_scenario_with_duration(&args.scenario, args.episode_s, "--episode-s")?;
    let per_episode = scenario.episode.duration_s as f64;
    let initial_s = args.initial_s.unwrap_or(0.0);
    anyhow::ensure!(
        initial_s >= 0.0 && initial_s.is_finite(),
        "--initial-s: {initial_s} is not a duration"
    );
    // Wall time per phase, on stderr (stdout's iteration lines stay the same run to run).
    let started = std::time::Instant::now();
    let mut initial_data = initial_data(&args, &scenario)?;
    let recipe = (initial_data.is_empty() && args.initial_s.is_none())
        .then(|| crate::pets::data_plan::DataPlan::recipe(&scenario));
    if let Some((label, plan)) = match (&args.plan, recipe) {
        (Some(path), _) => Some((
            format!("plan {}", path.display()),
            crate::pets::data_plan::DataPlan::from_file(path)?,
        )),
        (None, Some(recipe)) => Some(("recipe".to_string(), recipe)),
        (None, None) => None,
    } {
        let phase_started = std::time::Instant::now();
        eprintln!("{label}: {}", plan.description);
        let d = fly_plan(&plan, &scenario, Mode::Pid, &InputScript::default())?;
        eprintln!(
            "{label}: {} rows, {:.0} s of flight: {:.1} s",
            d.len(),
            d.header.sim_time_s,
            phase_started.elapsed().as_secs_f64()
        );
        initial_data.push((label, d));
    }
    // A small start (minutes of keyboard flight) learns in more, shorter iterations: each
    // model flies where the last one was wrong (docs/experiments.md, 2026-12-25).
    let given_s: f64 = initial_data
        .iter()
        .map(|(_, d)| d.header.sim_time_s)
        .sum::<f64>()
        + initial_s;
    let (iterations, iteration_s) = schedule(given_s, args.iterations, args.iteration_s);
    anyhow::ensure!(
        iteration_s > 0.0 && iteration_s.is_finite(),
        "--iteration-s: {iteration_s} is not a duration"
    );
    let plan = LearnPlan {
        seed: args.seed,
        initial_data,
        initial_episodes: if initial_s == 0.0 {
            0
        } else {
            (initial_s / per_episode).floor().max(1.0) as u64
        },
        action_noise: args.action_noise,
        iterations,
        mpc_episodes: (iteration_s / per_episode).floor().max(1.0) as u64,
        // `--threads` serves the planner and the training alike.
        train: args
            .train
            .config(args.seed, args.planner.threads.unwrap_or(0))?,
        planner: args.planner.config(&scenario, args.seed),
    };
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_small_start_learns_in_more_shorter_iterations_unless_told() {
        // 2 min of keyboard flight; the recipe's 6,490 s; given values win.
        assert_eq!(schedule(120.0, None, None), SMALL_DATA_SCHEDULE);
        assert_eq!(schedule(6490.0, None, None), LARGE_DATA_SCHEDULE);
        assert_eq!(schedule(120.0, Some(3), None), (3, SMALL_DATA_SCHEDULE.1));
        assert_eq!(schedule(6490.0, None, Some(60.0)), (1, 60.0));
        // The budget the keyboard loop is held to: 30 simulated minutes in all.
        let (k, s) = SMALL_DATA_SCHEDULE;
        assert!(120.0 + k as f64 * s <= 1800.0);
    }
}
