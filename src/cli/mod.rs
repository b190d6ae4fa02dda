//! The command line: `skyhaul` and its subcommands.

use crate::bench::bench_simulation;
use crate::bus::{default_session_id, Bus, BusOptions, RemoteCommand};
use crate::control::modal::ModalController;
use crate::control::script::InputScript;
use crate::control::{Controller, Mode, OperatorInput};
use crate::episode::EpisodeSummary;
use crate::pets::planner::PlannerConfig;
use crate::record::reader::Inspection;
use crate::record::{
    default_recording_path, inspect, recorded_files_label, recover, Recorder, Recording,
    SessionInfo,
};
use crate::scenario::Scenario;
use crate::session::{replay, Pacer, Session, SessionParts};
use clap::{Parser, Subcommand};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

mod attach;
mod bench;
mod check;
mod data;
mod fly;
mod learn;
mod options;
mod recording;
mod sweep;
mod tui;

use attach::*;
use bench::*;
use check::*;
use data::*;
use fly::*;
use learn::*;
pub use options::{
    load_model, mpc_planner, FoxgloveArgs, PlannerArgs, PlannerWithAttachment, SplitArgs,
    TrainOpts, ZenohArgs, DASHBOARD_SPLIT_S,
};
use recording::*;
use sweep::*;
use tui::*;

/// skyhaul: a team of quadrotors carries a cable-suspended payload.
#[derive(Debug, Parser)]
#[command(
    name = "skyhaul",
    version,
    about,
    args_conflicts_with_subcommands = true
)]
pub struct Cli {
    /// What to do; without one, the live dashboard (`skyhaul [FLAGS]` is `skyhaul tui [FLAGS]`).
    #[command(subcommand)]
    pub command: Option<Command>,
    /// The dashboard's flags, when no subcommand is given.
    #[command(flatten)]
    pub tui: TuiArgs,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Open the live terminal dashboard (what `skyhaul` alone does).
    Tui(TuiArgs),
    /// Fly episodes headless, print one summary per episode, record the session.
    Fly(FlyArgs),
    /// Play a recording back (`--verify`: prove it replays bit for bit).
    Replay(ReplayArgs),
    /// Show a recording's channels, counts, duration, scenario and episodes (of each piece of a
    /// split one, and whether the pieces join up).
    Inspect {
        /// The recording, its pieces, or a folder of them (its `.mcap` files in name order).
        #[arg(required = true, value_name = "FILE|DIR")]
        files: Vec<PathBuf>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Write every complete message of a damaged recording to a new, valid file.
    Recover {
        /// The damaged recording.
        file: PathBuf,
        /// Where to write the recovered file.
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Write a recording as a ROS 2 bag (`--ros2`): `-o OUT.mcap` one file, `-o DIR` a bag
    /// directory with its metadata.yaml.
    Export {
        /// The recording.
        file: PathBuf,
        /// As a ROS 2 bag (MCAP, CDR): the only format so far.
        #[arg(long, required = true)]
        ros2: bool,
        /// Where to write it: `OUT.mcap`, or a directory.
        #[arg(short, long)]
        output: PathBuf,
    },
    /// List live sessions on the bus, stream one's messages, or send it a command.
    Attach(AttachArgs),
    /// Fly PID (or scripted teleop) episodes, or read recordings, into a transition dataset.
    Collect(CollectArgs),
    /// Train the dynamics ensemble on datasets.
    Train(TrainArgs),
    /// The PETS loop: initial PID data, then K iterations of train → fly MPC → add data.
    Learn(LearnArgs),
    /// How far a model's open-loop predictions drift from flown data over a horizon (payload
    /// position and velocity, pendulum angle), step by step.
    ModelError(ModelErrorArgs),
    /// Measure simulation speed (steps per second, real-time factor) for 1, 3 and 8 drones.
    Bench(BenchArgs),
    /// Run a sweep (a grid of fly or learn jobs) on local workers or a Ray cluster; resumable.
    Sweep(SweepArgs),
    /// Check scenario files and report the first problem of each.
    Check {
        /// Scenario files.
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
    /// Check the physics against known answers (a pendulum's period, the payload's statics,
    /// slack cables, free fall, a rotor's torque, the wind's statistics, energy); exits 1 if
    /// any check fails.
    Validate {
        /// Print JSON (one object: the checks and whether all passed).
        #[arg(long)]
        json: bool,
        /// The scenario whose drone, payload, cable and gravity are checked.
        #[command(flatten)]
        scenario: ScenarioArgs,
    },
}

/// Arguments as the flags' defaults give them (so a `Default` cannot drift from the flags).
fn flag_defaults<T: clap::Args + clap::FromArgMatches>() -> T {
    let matches = T::augment_args(clap::Command::new("defaults")).get_matches_from(["defaults"]);
    T::from_arg_matches(&matches).expect("the flags' defaults parse")
}

/// Set by Ctrl-C or SIGTERM; the flight loop ends the episode and closes the recording.
static INTERRUPTED: AtomicBool = AtomicBool::new(false);

fn install_interrupt_handler() {
    // Fails only if a handler is already installed, which is fine.
    let _ = ctrlc::set_handler(|| INTERRUPTED.store(true, Ordering::SeqCst));
}

/// Runs the command line; errors are printed and give a non-zero exit.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        None => tui_cmd(cli.tui),
        Some(Command::Tui(args)) => tui_cmd(args),
        Some(Command::Fly(args)) => fly_cmd(args),
        Some(Command::Replay(args)) => replay_cmd(args),
        Some(Command::Inspect { files, json }) => inspect_cmd(&files, json),
        Some(Command::Recover { file, output }) => recover_cmd(&file, &output),
        Some(Command::Export { file, output, .. }) => export_cmd(&file, &output),
        Some(Command::Attach(args)) => attach_cmd(args),
        Some(Command::Collect(args)) => collect_cmd(args),
        Some(Command::Train(args)) => train_cmd(args),
        Some(Command::Learn(args)) => learn_cmd(args),
        Some(Command::ModelError(args)) => model_error_cmd(args),
        Some(Command::Sweep(args)) => sweep_cmd(args),
        Some(Command::Bench(args)) => bench_cmd(args),
        Some(Command::Check { files }) => check_cmd(&files),
        Some(Command::Validate { json, scenario }) => validate_cmd(&scenario, json),
    }
}

/// `--scenario FILE` and `--set FIELD=VALUE`, as every command that flies takes them.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ScenarioArgs {
    /// Scenario file (TOML); default: the embedded default scenario.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Override a scenario field, `FIELD=VALUE` (`--set reward.swing_weight=0.8`; repeatable).
    #[arg(long = "set", value_name = "FIELD=VALUE")]
    pub set: Vec<String>,
}

impl ScenarioArgs {
    /// The scenario file (or the embedded default) with the overrides applied.
    pub fn load(&self) -> anyhow::Result<Scenario> {
        Ok(load_scenario(self.scenario.as_ref())?.with_overrides(&self.set)?)
    }
}

/// Loads a scenario and applies an episode-length override (`flag` names it in errors).
fn load_scenario_with_duration(
    args: &ScenarioArgs,
    duration_s: Option<f32>,
    flag: &str,
) -> anyhow::Result<Scenario> {
    let mut scenario = args.load()?;
    if let Some(d) = duration_s {
        scenario.episode.duration_s = d;
        scenario
            .validate()
            .map_err(|(f, m)| anyhow::anyhow!("{flag}: field `{f}`: {m}"))?;
    }
    Ok(scenario)
}

/// Loads the scenario named on the command line, or the embedded default.
pub fn load_scenario(path: Option<&PathBuf>) -> anyhow::Result<Scenario> {
    match path {
        Some(p) => Ok(Scenario::from_file(p)?),
        None => Ok(Scenario::embedded_default()),
    }
}

fn command_line() -> String {
    std::env::args().collect::<Vec<_>>().join(" ")
}

/// Opens the bus of a session unless `--no-zenoh`.
fn open_bus(z: &ZenohArgs, scenario: &Scenario) -> anyhow::Result<Option<Bus>> {
    if z.no_zenoh {
        return Ok(None);
    }
    let id = z
        .session_id
        .clone()
        .unwrap_or_else(|| default_session_id(&scenario.name));
    let bus = Bus::open(&z.options()?, &id, scenario)?;
    eprintln!(
        "zenoh: session {} on {} (key skyhaul/{}/…)",
        bus.id(),
        bus.endpoint(),
        bus.id()
    );
    if let Some(node) = bus.ros_node() {
        let n = node.node();
        eprintln!(
            "ros2: node /{} in domain {} (rmw_zenoh; topics /tf, /skyhaul/…)",
            n.name, n.domain
        );
    }
    Ok(Some(bus))
}

/// Starts the live Foxglove server of a session if `--foxglove`.
fn open_foxglove(
    f: &FoxgloveArgs,
    z: &ZenohArgs,
    scenario: &Scenario,
) -> anyhow::Result<Option<std::sync::Arc<crate::bus::foxglove::FoxgloveLive>>> {
    let Some(address) = &f.foxglove else {
        return Ok(None);
    };
    let (host, port) =
        crate::bus::foxglove::check_address(address, z.insecure).map_err(anyhow::Error::msg)?;
    let live = crate::bus::foxglove::FoxgloveLive::start(&host, port, scenario, &scenario.name)
        .map_err(anyhow::Error::msg)?;
    eprintln!(
        "foxglove: {} (Foxglove app: Open connection → Foxglove WebSocket)",
        live.address()
    );
    Ok(Some(std::sync::Arc::new(live)))
}

fn bar(len: u64, what: &str) -> indicatif::ProgressBar {
    let b = indicatif::ProgressBar::new(len);
    b.set_style(
        indicatif::ProgressStyle::with_template(
            "{msg:>12} [{bar:30}] {pos}/{len} {elapsed_precise}",
        )
        .expect("a valid template")
        .progress_chars("=> "),
    );
    b.set_message(what.to_string());
    b
}
