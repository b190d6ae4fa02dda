//! `skyhaul tui` (and `skyhaul` alone): the live dashboard.

use super::*;

/// Arguments of `skyhaul tui`.
#[derive(Debug, Clone, clap::Args)]
pub struct TuiArgs {
    /// The scenario and its overrides.
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Base seed; default: the scenario's `seeds.base`.
    #[arg(long)]
    pub seed: Option<u64>,
    /// The mode to start in.
    #[arg(long, value_enum, default_value = "pid")]
    pub controller: Mode,
    /// Record to this file (default: `recordings/<UTC time>-<scenario>-<seed>.mcap`).
    #[arg(long, conflicts_with = "no_record")]
    pub record: Option<PathBuf>,
    /// Do not record.
    #[arg(long)]
    pub no_record: bool,
    /// Splitting the recording into pieces.
    #[command(flatten, next_help_heading = "Recording in pieces")]
    pub split: SplitArgs,
    /// Zenoh options.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// The live Foxglove server.
    #[command(flatten)]
    pub foxglove: FoxgloveArgs,
    /// Scripted operator inputs (`[[input]]` tables, as for `fly --script`), taken at their
    /// episode and step beside the keyboard's.
    #[arg(long)]
    pub script: Option<PathBuf>,
    /// The MPC mode's model and planner.
    #[command(flatten)]
    pub planner: PlannerArgs,
    /// The models `l` learns (trained on half the cores, at the lowest priority).
    #[command(flatten, next_help_heading = "Learning in the dashboard (l)")]
    pub train: TrainOpts,
    /// `l` trains on the latest this many simulated seconds of the session (older flight is
    /// let go: memory and training time stay bounded).
    #[arg(
        long,
        default_value_t = 3600.0,
        help_heading = "Learning in the dashboard (l)"
    )]
    pub learn_window_s: f64,
}

impl Default for TuiArgs {
    /// The flags' defaults.
    fn default() -> Self {
        flag_defaults()
    }
}

/// Refuses to open the UI without a terminal (CI, pipes) instead of hanging.
pub(super) fn require_terminal() -> anyhow::Result<()> {
    use std::io::IsTerminal;
    if std::io::stdout().is_terminal() && std::io::stdin().is_terminal() {
        return Ok(());
    }
    anyhow::bail!(
        "the terminal UI needs a terminal, and stdin/stdout is not one (CI, a pipe?).\n\
         Headless: `skyhaul fly` flies episodes and prints their summaries (`skyhaul fly --help`);\n\
         `skyhaul replay FILE` plays a recording back; `skyhaul --help` lists everything."
    )
}

pub(super) fn tui_cmd(args: TuiArgs) -> anyhow::Result<ExitCode> {
    require_terminal()?;
    let scenario = args.scenario.load()?;
    let seed = args.seed.unwrap_or(scenario.seeds.base);
    let record = if args.no_record {
        None
    } else {
        Some(args.record.clone().unwrap_or_else(|| {
            default_recording_path(Path::new("recordings"), &scenario.name, seed)
        }))
    };
    let mpc = if args.planner.oracle {
        Err("the dashboard flies learned models only (--oracle is for `fly`)".to_string())
    } else {
        load_model(args.planner.model.as_ref(), &scenario)
            .map(|(model, label)| crate::tui::live::MpcSetup {
                label,
                model,
                planner: args.planner.config(&scenario, seed),
            })
            .map_err(|e| e.to_string())
    };
    if let (Mode::Mpc, Err(why)) = (args.controller, &mpc) {
        anyhow::bail!("--controller mpc: {why}");
    }
    let script = match &args.script {
        Some(p) => Some(InputScript::from_file(p)?),
        None => None,
    };
    let models_prefix = record
        .clone()
        .unwrap_or_else(|| default_recording_path(Path::new("recordings"), &scenario.name, seed))
        .with_extension("");
    let learning = crate::tui::learning::LiveLearning {
        train: args
            .train
            .config(seed, (crate::nn::cpu::default_threads() / 2).max(1))?,
        planner: match &mpc {
            Ok(m) => m.planner.clone(),
            Err(_) => args.planner.config(&scenario, seed),
        },
        models_prefix,
        window_s: args.learn_window_s,
    };
    install_interrupt_handler();
    let scenario_for_bus = scenario.clone();
    let opts = crate::tui::LiveOptions {
        scenario,
        seed,
        record,
        split: args.split.policy(Some(DASHBOARD_SPLIT_S))?,
        mode: args.controller,
        mpc,
        learning,
        script,
        command_line: command_line(),
        speed: crate::tui::live::REAL_TIME,
        bus: open_bus(&args.zenoh, &scenario_for_bus)?.map(std::sync::Arc::new),
        foxglove: open_foxglove(&args.foxglove, &args.zenoh, &scenario_for_bus)?,
    };
    if let Some(recorded) = crate::tui::run_live(opts, &INTERRUPTED)? {
        eprintln!("recorded to {}", recorded_files_label(&recorded.files));
        for loss in &recorded.losses {
            eprintln!("error: {}", loss.describe());
        }
    }
    Ok(ExitCode::SUCCESS)
}
