//! `skyhaul collect` and `skyhaul train`: transition datasets and the ensemble trained on them.

use super::*;

/// Arguments of `skyhaul collect`.
#[derive(Debug, Clone, clap::Args)]
pub struct CollectArgs {
    /// The scenario and its overrides.
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Episodes to fly.
    #[arg(long, default_value_t = 5)]
    pub episodes: u64,
    /// Base seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Episode length, s.
    #[arg(long)]
    pub duration: Option<f32>,
    /// pid, or teleop with --script.
    #[arg(long, value_enum, default_value = "pid")]
    pub controller: Mode,
    /// Operator inputs for teleop.
    #[arg(long)]
    pub script: Option<PathBuf>,
    /// Exploration: Gaussian noise of this standard deviation added to the leader's stick.
    #[arg(long, default_value_t = 0.0)]
    pub action_noise: f32,
    /// Build the dataset from recordings instead of flying.
    #[arg(long = "from-recording")]
    pub from_recording: Vec<PathBuf>,
    /// Fly a data plan (TOML): segments of seeds, each with its own overrides and noise, joined
    /// in order (`assets/data/default_model.toml`); `--set` and `--duration` apply to all.
    #[arg(long, conflicts_with_all = ["from_recording", "episodes", "seed", "action_noise"])]
    pub plan: Option<PathBuf>,
    /// The dataset file to write.
    #[arg(short, long)]
    pub output: PathBuf,
}

/// Arguments of `skyhaul train`.
#[derive(Debug, Clone, clap::Args)]
pub struct TrainArgs {
    /// Dataset files.
    #[arg(long, required = true)]
    pub data: Vec<PathBuf>,
    /// Scenario file the data came from; default: the embedded default.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Sizes.
    #[command(flatten)]
    pub train: TrainOpts,
    /// Threads the members are trained on (default: every core; the model is the same bits
    /// for any count).
    #[arg(long)]
    pub threads: Option<usize>,
    /// The model file to write.
    #[arg(short, long)]
    pub output: PathBuf,
}

/// Arguments of `skyhaul model-error`.
#[derive(Debug, Clone, clap::Args)]
pub struct ModelErrorArgs {
    /// The model (default: the one shipped for the scenario).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Dataset files (`collect`) to measure on: flights the model was not trained on.
    #[arg(long)]
    pub data: Vec<PathBuf>,
    /// Recordings to measure on (their flights, as `collect --from-recording` reads them).
    #[arg(long = "from-recording")]
    pub from_recording: Vec<PathBuf>,
    /// Scenario the model and data belong to; default: the embedded default.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Control steps predicted ahead.
    #[arg(long, default_value_t = 30)]
    pub horizon: usize,
    /// A window starts at every this many rows.
    #[arg(long, default_value_t = 5)]
    pub stride: usize,
    /// Print one JSON line per step instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Dataset files, then the datasets of recordings, joined in that order; `None` if there are
/// none.
fn joined_datasets(
    files: &[PathBuf],
    recordings: &[PathBuf],
) -> anyhow::Result<Option<crate::pets::dataset::Dataset>> {
    let mut all = None;
    for f in files {
        join_into(&mut all, crate::pets::dataset::Dataset::load(f)?)?;
    }
    for f in recordings {
        let rec = read_recording(f)?;
        let d = crate::record::dataset_from_recording(&rec, &f.display().to_string())?;
        join_into(&mut all, d)?;
    }
    Ok(all)
}

/// Appends `d` to the datasets joined so far (the first one starts them).
fn join_into(
    all: &mut Option<crate::pets::dataset::Dataset>,
    d: crate::pets::dataset::Dataset,
) -> anyhow::Result<()> {
    match all.as_mut() {
        Some(a) => a.extend(&d)?,
        None => *all = Some(d),
    }
    Ok(())
}

pub(super) fn model_error_cmd(args: ModelErrorArgs) -> anyhow::Result<ExitCode> {
    let scenario = load_scenario(args.scenario.as_ref())?;
    let (model, label) = load_model(args.model.as_ref(), &scenario)?;
    let Some(data) = joined_datasets(&args.data, &args.from_recording)? else {
        anyhow::bail!("nothing to measure on: give --data FILE or --from-recording FILE");
    };
    if !crate::pets::dataset::same_world(data.header.scenario_hash, &scenario) {
        eprintln!(
            "note: the data is of scenario `{}`, the model of `{}` (another hash): measuring how it carries over",
            data.header.scenario, model.scenario
        );
    }
    let dt = scenario.world.control_dt_s as f64;
    let errors =
        crate::pets::model_error::open_loop_error(&model, &data, args.horizon, args.stride, dt)?;
    if args.json {
        for e in &errors {
            println!("{}", serde_json::to_string(e)?);
        }
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "{label} on {} rows, {} windows of {} steps (every {} rows); members' mean rollouts under the flown actions:",
        data.len(),
        errors[0].windows,
        args.horizon,
        args.stride
    );
    println!("| ahead | payload position | payload velocity | pendulum angle | members' spread | constant velocity |");
    println!("|---|---|---|---|---|---|");
    for e in &errors {
        if e.steps == 1 || e.steps % 5 == 0 || e.steps == errors.len() {
            println!(
                "| {:.2} s | {:.3} m | {:.3} m/s | {:.2}° | {:.3} m | {:.3} m |",
                e.seconds,
                e.payload_position_rmse_m,
                e.payload_velocity_rmse_m_s,
                e.pendulum_angle_rmse_deg,
                e.member_spread_m,
                e.constant_velocity_rmse_m
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

pub(super) fn collect_cmd(args: CollectArgs) -> anyhow::Result<ExitCode> {
    let scenario = load_scenario_with_duration(&args.scenario, args.duration, "--duration")?;
    let script = match &args.script {
        Some(p) => InputScript::from_file(p)?,
        None => InputScript::default(),
    };
    anyhow::ensure!(
        args.controller != Mode::Mpc || !args.from_recording.is_empty(),
        "collect flies pid or teleop; MPC data comes from `learn` or recordings"
    );
    let data = if let Some(data) = joined_datasets(&[], &args.from_recording)? {
        data
    } else if let Some(path) = &args.plan {
        let plan = crate::pets::data_plan::DataPlan::from_file(path)?;
        fly_plan(&plan, &scenario, args.controller, &script)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?
    } else {
        let base = args.seed.unwrap_or(scenario.seeds.base);
        fly_pid_dataset(
            &scenario,
            args.controller,
            &script,
            args.action_noise,
            base,
            args.episodes,
        )?
    };
    data.save(&args.output)?;
    println!(
        "{}",
        serde_json::json!({ "output": args.output, "rows": data.len(), "sim_time_s": data.header.sim_time_s, "state_dim": data.header.state_dim, "action_dim": data.header.action_dim })
    );
    Ok(ExitCode::SUCCESS)
}

/// Flies a data plan over `scenario` (the command's overrides, then each segment's) with a
/// progress bar, printing each segment's rows.
pub(super) fn fly_plan(
    plan: &crate::pets::data_plan::DataPlan,
    scenario: &Scenario,
    mode: Mode,
    script: &InputScript,
) -> anyhow::Result<crate::pets::dataset::Dataset> {
    let b = bar(plan.steps(scenario), "collect");
    let data = plan.fly(
        scenario,
        mode,
        &|e, k| script.at(e, k),
        &mut |n, segment, d| {
            b.suspend(|| {
                eprintln!(
                    "segment {} {}: seeds {}..{}, {} rows",
                    n + 1,
                    segment.label,
                    segment.seed,
                    segment.seed + segment.episodes,
                    d.len()
                )
            })
        },
        &mut || b.inc(1),
    )?;
    b.finish_and_clear();
    Ok(data)
}

/// Flies `episodes` episodes from seed `base` of `scenario` with the PID team (or the scripted
/// operator), `noise` on the leader's stick, into a dataset.
fn fly_pid_dataset(
    scenario: &Scenario,
    mode: Mode,
    script: &InputScript,
    noise: f32,
    base: u64,
    episodes: u64,
) -> anyhow::Result<crate::pets::dataset::Dataset> {
    let modal = ModalController::new(scenario, mode);
    let mut controller = crate::control::Explore::new(modal, scenario.team.leader, noise, base);
    let mut builder = crate::pets::dataset::DatasetBuilder::new(scenario);
    let b = bar(episodes * scenario.control_steps_per_episode(), "collect");
    fly_into_dataset(
        scenario,
        &mut controller,
        base..base + episodes,
        script,
        &mut builder,
        &b,
    )?;
    b.finish_and_clear();
    eprintln!("dropped {} rows by the filter", builder.dropped);
    Ok(builder.finish())
}

pub(super) fn train_cmd(args: TrainArgs) -> anyhow::Result<ExitCode> {
    let scenario = load_scenario(args.scenario.as_ref())?;
    let data = joined_datasets(&args.data, &[])?.expect("clap requires --data");
    let cfg = args.train.config(args.seed, args.threads.unwrap_or(0))?;
    let b = bar(
        cfg.for_rows(data.len(), cfg.min_steps).epochs as u64,
        "train",
    );
    let (model, report) = crate::pets::trainer::train(&data, &scenario, &cfg, &mut |p| {
        b.inc(1);
        b.set_message(format!("mse {:.3}", p.validation_mse));
    })?;
    b.finish_and_clear();
    model.save(&args.output)?;
    println!("{}", serde_json::to_string(&report)?);
    Ok(ExitCode::SUCCESS)
}

/// Flies `episodes` episodes of `s` with `controller` and adds their transitions to `builder`;
/// returns the summaries.
pub(super) fn fly_into_dataset(
    s: &Scenario,
    controller: &mut dyn Controller,
    seeds: std::ops::Range<u64>,
    script: &InputScript,
    builder: &mut crate::pets::dataset::DatasetBuilder,
    bar: &indicatif::ProgressBar,
) -> anyhow::Result<Vec<EpisodeSummary>> {
    Ok(
        builder.fly(s, controller, seeds, &|e, k| script.at(e, k), &mut || {
            bar.inc(1)
        })?,
    )
}
