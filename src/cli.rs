//! The command line: `skyhaul` and its subcommands.

use crate::bench::bench_simulation;
use crate::bus::{default_session_id, Bus, BusOptions, RemoteCommand};
use crate::control::modal::ModalController;
use crate::control::{Controller, Mode, OperatorInput};
use crate::episode::EpisodeSummary;
use crate::pets::planner::PlannerConfig;
use crate::record::reader::Inspection;
use crate::record::{
    default_recording_path, inspect, recover, replay, Recorder, Recording, SessionInfo,
};
use crate::scenario::Scenario;
use crate::session::{Pacer, Session, SessionParts};
use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};
use serde::Deserialize;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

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
    /// Show a recording's channels, counts, duration, scenario and episodes.
    Inspect {
        /// The recording.
        file: PathBuf,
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
    /// List live sessions on the bus, stream one's messages, or send it a command.
    Attach(AttachArgs),
    /// Fly PID (or scripted teleop) episodes, or read recordings, into a transition dataset.
    Collect(CollectArgs),
    /// Train the dynamics ensemble on datasets.
    Train(TrainArgs),
    /// The PETS loop: initial PID data, then K iterations of train → fly MPC → add data.
    Learn(LearnArgs),
    /// Measure simulation speed (steps per second, real-time factor) for 1, 3 and 8 drones.
    Bench(BenchArgs),
    /// Check scenario files and report the first problem of each.
    Check {
        /// Scenario files.
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
}

/// Which controller flies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ControllerKind {
    /// Leader PID to the waypoint, followers in formation.
    Pid,
    /// The leader flies by operator input (from `--script`), followers in formation.
    Teleop,
    /// The leader flies by the PETS model-predictive controller (`--model`), followers in formation.
    Mpc,
}

impl ControllerKind {
    /// The flight mode this controller starts in.
    pub fn start_mode(self) -> Mode {
        match self {
            ControllerKind::Pid => Mode::Pid,
            ControllerKind::Teleop => Mode::Teleop,
            ControllerKind::Mpc => Mode::Mpc,
        }
    }

    /// The flight mode of a PID or teleop controller (`what` says why MPC is refused here).
    pub fn mode(self, what: &str) -> anyhow::Result<Mode> {
        match self {
            ControllerKind::Pid => Ok(Mode::Pid),
            ControllerKind::Teleop => Ok(Mode::Teleop),
            ControllerKind::Mpc => anyhow::bail!("{what}"),
        }
    }
}

/// Planner options of `--controller mpc`.
#[derive(Debug, Clone, clap::Args)]
pub struct PlannerArgs {
    /// The learned model (default: the shipped model of the scenario, `assets/models/<scenario>.json`).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Plan with the simulator itself as the model instead of a learned one: a check of the
    /// planner and the reward that leaves learning out (slow: one world per rollout).
    #[arg(long, conflicts_with = "model")]
    pub oracle: bool,
    /// Optimizer.
    #[arg(long, value_enum, default_value_t = DEFAULT_PLANNER.optimizer)]
    pub optimizer: crate::pets::planner::Optimizer,
    /// Horizon H, control steps.
    #[arg(long, default_value_t = DEFAULT_PLANNER.horizon)]
    pub horizon: usize,
    /// Sequences N (random shooting) or population (CEM).
    #[arg(long, default_value_t = DEFAULT_PLANNER.sequences)]
    pub sequences: usize,
    /// Particles P.
    #[arg(long, default_value_t = DEFAULT_PLANNER.particles)]
    pub particles: usize,
    /// Trajectory sampling.
    #[arg(long, value_enum, default_value_t = DEFAULT_PLANNER.propagation)]
    pub propagation: crate::pets::planner::Propagation,
    /// CEM elites.
    #[arg(id = "cem_elites", long = "cem-elites", default_value_t = DEFAULT_PLANNER.elites)]
    pub elites: usize,
    /// CEM iterations.
    #[arg(id = "cem_iterations", long = "cem-iterations", default_value_t = DEFAULT_PLANNER.iterations)]
    pub iterations: usize,
    /// Threads the planner's rollouts are split over (default: every core). The plans are the
    /// same bits for any count.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Score plans against a reference that moves from the payload toward the goal at this
    /// speed, m/s, as the PID leader follows one (default: the scenario's
    /// `pid.reference_speed_m_s`); 0 scores against the goal itself.
    #[arg(long)]
    pub reference_speed: Option<f32>,
    /// The reference's acceleration limit, m/s² (default: the scenario's
    /// `pid.reference_accel_m_s2`).
    #[arg(long)]
    pub reference_accel: Option<f32>,
    /// Integral action on the payload's error near the goal, 1/s, like the PID team's (clipped
    /// at the scenario's `pid.payload_correction_limit_m`); default none (measured: 0.15 took
    /// the mean final error from 0.213 to 0.195 m, 0.4 made the team unstable).
    #[arg(long)]
    pub payload_ki: Option<f32>,
    /// The network's arithmetic in the rollouts: f32 (the same bits on every x86-64 CPU) or
    /// bf16 on AMX (faster; needs a CPU with AMX to make or re-make the plans).
    #[arg(long, value_enum, default_value_t = DEFAULT_PLANNER.precision)]
    pub precision: crate::pets::planner::Precision,
}

/// Arguments as the flags' defaults give them (so a `Default` cannot drift from the flags).
fn flag_defaults<T: clap::Args + clap::FromArgMatches>() -> T {
    let matches = T::augment_args(clap::Command::new("defaults")).get_matches_from(["defaults"]);
    T::from_arg_matches(&matches).expect("the flags' defaults parse")
}

/// The library's planner defaults, which the flags' defaults are.
static DEFAULT_PLANNER: std::sync::LazyLock<PlannerConfig> =
    std::sync::LazyLock::new(PlannerConfig::default);

impl Default for PlannerArgs {
    /// The flags' defaults (the library's [`PlannerConfig`] defaults).
    fn default() -> Self {
        flag_defaults()
    }
}

impl PlannerArgs {
    /// The planner configuration for `scenario`: the library's default for it
    /// ([`PlannerConfig::for_scenario`]) with the flags applied.
    pub fn config(&self, scenario: &Scenario, seed: u64) -> PlannerConfig {
        let base = PlannerConfig::for_scenario(scenario, seed);
        PlannerConfig {
            optimizer: self.optimizer,
            horizon: self.horizon,
            sequences: self.sequences,
            particles: self.particles,
            propagation: self.propagation,
            elites: self.elites,
            iterations: self.iterations,
            threads: self.threads.unwrap_or(0),
            reference: match (self.reference_speed, base.reference) {
                (Some(v), _) if v <= 0.0 => None,
                (speed, Some(r)) => Some(crate::pets::planner::ReferenceLimits {
                    speed_m_s: speed.unwrap_or(r.speed_m_s),
                    accel_m_s2: self.reference_accel.unwrap_or(r.accel_m_s2),
                }),
                (_, None) => None,
            },
            integral: match self.payload_ki.unwrap_or(0.0) {
                ki if ki > 0.0 && scenario.pid.payload_correction_limit_m > 0.0 => {
                    Some(crate::pets::planner::IntegralGain {
                        ki,
                        limit_m: scenario.pid.payload_correction_limit_m,
                    })
                }
                _ => None,
            },
            precision: self.precision,
            ..base
        }
    }
}

/// A planner and the bytes a recording attaches so that replay can rebuild it.
pub type PlannerWithAttachment = (Box<dyn Controller>, Option<Vec<u8>>);

/// The MPC of `--controller mpc` and what a recording attaches so that replay can rebuild it
/// (nothing for `--oracle`, which plans with the simulator). `deadline_s`: live flight's time
/// limit per plan (see `PlannerConfig::deadline_s`).
pub fn mpc_planner(
    args: &PlannerArgs,
    scenario: &Scenario,
    seed: u64,
    deadline_s: Option<f32>,
) -> anyhow::Result<PlannerWithAttachment> {
    let mut cfg = args.config(scenario, seed);
    cfg.deadline_s = deadline_s;
    if args.oracle {
        let mpc = crate::pets::planner::MpcController::with_simulator(scenario, cfg)?;
        return Ok((Box::new(mpc), None));
    }
    let (model, _) = load_model(args.model.as_ref(), scenario)?;
    let bytes = crate::pets::planner::recording_attachment(&model, &cfg)?;
    let mpc = crate::pets::planner::MpcController::new(scenario, model, cfg)?;
    Ok((Box::new(mpc), Some(bytes)))
}

/// The model for a scenario and a label for it: the given file; else the model embedded in the
/// binary for the scenario's name; else `models/<name>.json` beside the binary, then in the
/// user's data directory (`$XDG_DATA_HOME/skyhaul/models`, `~/.local/share/skyhaul/models`);
/// else a clear error saying where it looked.
pub fn load_model(
    path: Option<&PathBuf>,
    scenario: &Scenario,
) -> anyhow::Result<(crate::pets::model::Ensemble, String)> {
    use crate::pets::model::Ensemble;
    let file_name = format!("{}.json", scenario.name);
    let (model, label) = match path {
        Some(p) => (Ensemble::load(p)?, p.display().to_string()),
        None => match Ensemble::shipped(&scenario.name) {
            Some(model) => {
                eprintln!(
                    "using the shipped model `{}` (inside the binary)",
                    scenario.name
                );
                (model?, format!("shipped {file_name}"))
            }
            None => {
                let places = model_dirs();
                let found = places
                    .iter()
                    .map(|d| d.join(&file_name))
                    .find(|p| p.exists());
                let Some(found) = found else {
                    anyhow::bail!(
                        "no model fits scenario `{}`: none is shipped for it, and none is in {}; \
                         learn one with `skyhaul learn` and pass --model",
                        scenario.name,
                        places
                            .iter()
                            .map(|d| d.join(&file_name).display().to_string())
                            .collect::<Vec<_>>()
                            .join(" or ")
                    );
                };
                eprintln!("using the model {}", found.display());
                (Ensemble::load(&found)?, found.display().to_string())
            }
        },
    };
    model
        .check_fits(scenario)
        .map_err(|e| anyhow::anyhow!("{label}: {e}"))?;
    if !model.same_scenario(scenario) {
        eprintln!(
            "note: {label} was trained on a different version of scenario `{}`",
            model.scenario
        );
    }
    Ok((model, label))
}

/// Where models that are not shipped are looked for: beside the binary, then the user's data
/// directory.
fn model_dirs() -> Vec<PathBuf> {
    let mut dirs = Vec::new();
    if let Some(bin) = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(Path::to_path_buf))
    {
        dirs.push(bin.join("models"));
    }
    let data = std::env::var_os("XDG_DATA_HOME")
        .map(PathBuf::from)
        .filter(|p| p.is_absolute())
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/share")));
    if let Some(d) = data {
        dirs.push(d.join("skyhaul/models"));
    }
    dirs
}

/// Arguments of `skyhaul fly`.
#[derive(Debug, Clone, clap::Args)]
pub struct FlyArgs {
    /// Scenario file (TOML); default: the embedded default scenario.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Controller (the mode the session starts in).
    #[arg(long, value_enum, default_value = "pid")]
    pub controller: ControllerKind,
    /// Number of episodes.
    #[arg(long, default_value_t = 1)]
    pub episodes: u64,
    /// Base seed (episode k uses seed + k); default: the scenario's `seeds.base`.
    #[arg(long)]
    pub seed: Option<u64>,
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
    /// Pace the flight to the wall clock: 1 = real time, 2 = twice as fast (default: flat out).
    #[arg(long, num_args = 0..=1, default_missing_value = "1")]
    pub realtime: Option<f64>,
    /// Zenoh options.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// Planner options (with `--controller mpc`).
    #[command(flatten)]
    pub planner: PlannerArgs,
}

/// Network and training sizes.
#[derive(Debug, Clone, clap::Args)]
pub struct TrainOpts {
    /// Ensemble members B.
    #[arg(long, default_value_t = 5)]
    pub ensemble: usize,
    /// Hidden layers.
    #[arg(long, default_value_t = 3)]
    pub layers: usize,
    /// Units per hidden layer.
    #[arg(long, default_value_t = 128)]
    pub units: usize,
    /// Passes over the data.
    #[arg(long, default_value_t = 40)]
    pub epochs: usize,
    /// Rows per gradient step and member.
    #[arg(long, default_value_t = 256)]
    pub batch: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = 1e-3)]
    pub learning_rate: f32,
    /// Loss: nll (PETS) or mse (the thesis).
    #[arg(long, default_value = "nll")]
    pub loss: String,
}

impl TrainOpts {
    /// The training configuration (`threads`: 0 for every core).
    pub fn config(
        &self,
        seed: u64,
        threads: usize,
    ) -> anyhow::Result<crate::pets::model::TrainConfig> {
        let loss = match self.loss.as_str() {
            "nll" => crate::pets::model::Loss::Nll,
            "mse" => crate::pets::model::Loss::Mse,
            other => anyhow::bail!("--loss: `{other}` is not nll or mse"),
        };
        Ok(crate::pets::model::TrainConfig {
            ensemble: self.ensemble,
            hidden_layers: self.layers,
            hidden_units: self.units,
            loss,
            learning_rate: self.learning_rate,
            batch_size: self.batch,
            epochs: self.epochs,
            holdout_fraction: 0.1,
            seed,
            threads,
        })
    }
}

/// Arguments of `skyhaul collect`.
#[derive(Debug, Clone, clap::Args)]
pub struct CollectArgs {
    /// Scenario file; default: the embedded default.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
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
    pub controller: ControllerKind,
    /// Operator inputs for teleop.
    #[arg(long)]
    pub script: Option<PathBuf>,
    /// Exploration: Gaussian noise of this standard deviation added to the leader's stick.
    #[arg(long, default_value_t = 0.0)]
    pub action_noise: f32,
    /// Build the dataset from recordings instead of flying.
    #[arg(long = "from-recording")]
    pub from_recording: Vec<PathBuf>,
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

/// Arguments of `skyhaul learn`.
#[derive(Debug, Clone, clap::Args)]
pub struct LearnArgs {
    /// Scenario file; default: the embedded default.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Seed of data collection, training and planning.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Simulated seconds of initial PID data.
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

/// Zenoh options of a session.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ZenohArgs {
    /// Do not open a Zenoh session.
    #[arg(long)]
    pub no_zenoh: bool,
    /// Endpoint to listen on (repeatable; default tcp/127.0.0.1:7447).
    #[arg(long = "zenoh-listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Endpoint to connect to (repeatable).
    #[arg(long = "zenoh-connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// A Zenoh configuration file (JSON5), e.g. for TLS, user/password or access control.
    #[arg(long = "zenoh-config", value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// The session id in keys `skyhaul/<id>/…` (default: `<scenario>-<pid>`).
    #[arg(long)]
    pub session_id: Option<String>,
    /// Honour remote commands (`cmd/waypoint`, `cmd/mode`).
    #[arg(long)]
    pub accept_remote_commands: bool,
    /// Publish every this many control steps.
    #[arg(long, default_value_t = 1)]
    pub publish_every: u64,
}

impl ZenohArgs {
    /// The bus options these flags describe.
    pub fn options(&self) -> BusOptions {
        let listen = if self.listen.is_empty() {
            vec![crate::bus::DEFAULT_LISTEN.to_string()]
        } else {
            self.listen.clone()
        };
        BusOptions {
            listen,
            connect: self.connect.clone(),
            config_file: self.config.clone(),
            accept_remote_commands: self.accept_remote_commands,
            publish_every: self.publish_every.max(1),
        }
    }
}

/// Arguments of `skyhaul attach`.
#[derive(Debug, Clone, clap::Args)]
pub struct AttachArgs {
    /// Endpoint of the session to reach.
    #[arg(long, default_value = crate::bus::DEFAULT_CONNECT)]
    pub connect: String,
    /// A Zenoh configuration file (JSON5).
    #[arg(long = "zenoh-config", value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// The session (default: the only live one).
    #[arg(long)]
    pub session: Option<String>,
    /// JSON lines `{"key", "topic", "message"}`.
    #[arg(long)]
    pub json: bool,
    /// List live sessions and exit.
    #[arg(long)]
    pub list: bool,
    /// Stop after this many state messages.
    #[arg(long)]
    pub count: Option<u64>,
    /// Wait this long for a session to appear, s.
    #[arg(long, default_value_t = 10.0)]
    pub wait: f64,
    /// Send a new waypoint (x y z, m) and exit (the session must accept remote commands).
    #[arg(long, num_args = 3, value_names = ["X", "Y", "Z"], allow_negative_numbers = true)]
    pub waypoint: Option<Vec<f64>>,
    /// Switch the session's mode and exit.
    #[arg(long, value_enum)]
    pub mode: Option<ControllerKind>,
    /// Show the session in the read-only terminal dashboard.
    #[arg(long, conflicts_with_all = ["json", "list", "count"])]
    pub tui: bool,
}

/// Arguments of `skyhaul tui`.
#[derive(Debug, Clone, clap::Args)]
pub struct TuiArgs {
    /// Scenario file (TOML); default: the embedded default scenario.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Base seed; default: the scenario's `seeds.base`.
    #[arg(long)]
    pub seed: Option<u64>,
    /// The mode to start in.
    #[arg(long, value_enum, default_value = "pid")]
    pub controller: ControllerKind,
    /// Record to this file (default: `recordings/<UTC time>-<scenario>-<seed>.mcap`).
    #[arg(long, conflicts_with = "no_record")]
    pub record: Option<PathBuf>,
    /// Do not record.
    #[arg(long)]
    pub no_record: bool,
    /// Zenoh options.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// The MPC mode's model and planner.
    #[command(flatten)]
    pub planner: PlannerArgs,
}

impl Default for TuiArgs {
    /// The flags' defaults.
    fn default() -> Self {
        flag_defaults()
    }
}

/// Arguments of `skyhaul replay`.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The recording.
    pub file: PathBuf,
    /// Compare every replayed state with the recording bit for bit; exit 1 at the first difference.
    #[arg(long)]
    pub verify: bool,
    /// Re-run the controllers too and compare their actions bit for bit (implies --verify).
    #[arg(long)]
    pub replan: bool,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
    /// Play it back in the terminal dashboard (pause, step, speed, seek).
    #[arg(long, conflicts_with_all = ["verify", "replan", "json"])]
    pub tui: bool,
}

/// Arguments of `skyhaul bench`.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
    /// Simulated seconds flown per measurement.
    #[arg(long, default_value_t = 120.0)]
    pub sim_seconds: f64,
    /// Episodes of live MPC with the shipped model.
    #[arg(long, default_value_t = 2)]
    pub mpc_episodes: u64,
    /// Only the live-MPC measurement.
    #[arg(long)]
    pub mpc_only: bool,
    /// Only the planning, forward and training measurements.
    #[arg(long, conflicts_with = "mpc_only")]
    pub planning_only: bool,
    /// Planner settings of the live-MPC measurement (and `--threads` for every planning one);
    /// `--model` picks the model it flies.
    #[command(flatten)]
    pub planner: PlannerArgs,
    /// Timed planning steps per optimizer (after one warm-up); the median is reported.
    #[arg(long, default_value_t = 5)]
    pub plans: usize,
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
        None => tui(cli.tui),
        Some(Command::Tui(args)) => tui(args),
        Some(Command::Fly(args)) => fly(args),
        Some(Command::Replay(args)) => replay_cmd(args),
        Some(Command::Inspect { file, json }) => inspect_cmd(&file, json),
        Some(Command::Recover { file, output }) => recover_cmd(&file, &output),
        Some(Command::Attach(args)) => attach_cmd(args),
        Some(Command::Collect(args)) => collect_cmd(args),
        Some(Command::Train(args)) => train_cmd(args),
        Some(Command::Learn(args)) => learn_cmd(args),
        Some(Command::Bench(args)) => bench(args),
        Some(Command::Check { files }) => check(&files),
    }
}

/// Loads a scenario and applies an episode-length override (`flag` names it in errors).
fn load_scenario_with_duration(
    path: Option<&PathBuf>,
    duration_s: Option<f32>,
    flag: &str,
) -> anyhow::Result<Scenario> {
    let mut scenario = load_scenario(path)?;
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

/// One scripted operator input: at control step `step` of episode `episode` (every episode when
/// left out).
#[derive(Debug, Clone, Deserialize)]
pub struct ScriptEntry {
    /// Episode it applies to (all when absent).
    pub episode: Option<u64>,
    /// Control step at whose start it takes effect.
    pub step: u64,
    /// The input (`kind = "sticks" | "hover" | "waypoint" | "mode"` and its fields).
    #[serde(flatten)]
    pub input: OperatorInput,
}

/// A script of operator inputs (`[[input]]` tables).
#[derive(Debug, Clone, Default, Deserialize)]
pub struct InputScript {
    /// The inputs.
    #[serde(default)]
    pub input: Vec<ScriptEntry>,
}

impl InputScript {
    /// Reads a script file.
    pub fn from_file(path: &Path) -> anyhow::Result<InputScript> {
        let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
        toml::from_str(&text)
            .with_context(|| format!("{}: not a valid input script", path.display()))
    }

    /// The inputs that take effect at `step` of `episode`.
    pub fn at(&self, episode: u64, step: u64) -> Vec<OperatorInput> {
        self.input
            .iter()
            .filter(|e| e.step == step && e.episode.is_none_or(|x| x == episode))
            .map(|e| e.input.clone())
            .collect()
    }
}

/// Refuses to open the UI without a terminal (CI, pipes) instead of hanging.
fn require_terminal() -> anyhow::Result<()> {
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

fn tui(args: TuiArgs) -> anyhow::Result<ExitCode> {
    require_terminal()?;
    let scenario = load_scenario(args.scenario.as_ref())?;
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
    if let (ControllerKind::Mpc, Err(why)) = (args.controller, &mpc) {
        anyhow::bail!("--controller mpc: {why}");
    }
    install_interrupt_handler();
    let scenario_for_bus = scenario.clone();
    let opts = crate::tui::LiveOptions {
        scenario,
        seed,
        record,
        mode: args.controller.start_mode(),
        mpc,
        command_line: command_line(),
        speed: crate::tui::live::REAL_TIME,
        bus: open_bus(&args.zenoh, &scenario_for_bus)?.map(std::sync::Arc::new),
    };
    if let Some(path) = crate::tui::run_live(opts, &INTERRUPTED)? {
        eprintln!("recorded to {}", path.display());
    }
    Ok(ExitCode::SUCCESS)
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
    let bus = Bus::open(&z.options(), &id, scenario)?;
    eprintln!(
        "zenoh: session {} on {} (key skyhaul/{}/…)",
        bus.id(),
        bus.endpoint(),
        bus.id()
    );
    Ok(Some(bus))
}

fn fly(args: FlyArgs) -> anyhow::Result<ExitCode> {
    let scenario =
        load_scenario_with_duration(args.scenario.as_ref(), args.duration, "--duration")?;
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
        ControllerKind::Pid => (ModalController::new(&scenario, Mode::Pid), "pid"),
        ControllerKind::Teleop => (ModalController::new(&scenario, Mode::Teleop), "teleop"),
        ControllerKind::Mpc => {
            // Paced flight plans within the control period (80 % of it, the rest for physics,
            // recording and publishing); flat-out flight keeps the fixed budget.
            let deadline = args
                .realtime
                .map(|f| 0.8 * scenario.world.control_dt_s / f as f32);
            let (planner, bytes) = mpc_planner(&args.planner, &scenario, base_seed, deadline)?;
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
    let recorder = if args.no_record {
        None
    } else {
        let path = args.record.clone().unwrap_or_else(|| {
            default_recording_path(Path::new("recordings"), &scenario.name, base_seed)
        });
        let mut r = Recorder::create(&path, &scenario, &info)?;
        if let Some(bytes) = &attachment {
            r.attach(
                crate::record::schema::MODEL_ATTACHMENT,
                "application/json",
                bytes,
            )?;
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
    let mut session = Session::start(SessionParts {
        scenario,
        base_seed,
        controller,
        recorder,
        bus: bus.map(std::sync::Arc::new),
        hold_mode: false,
    })?;
    let mut summaries = Vec::new();
    let mut interrupted = false;
    for episode in 0..args.episodes {
        if episode > 0 {
            session.next_episode()?;
        }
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
            session.step(&inputs)?;
        }
        let summary = session.end_episode()?;
        if args.json {
            writeln!(out, "{}", serde_json::to_string(&summary)?)?;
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
    if let Some(path) = session.finish("the session ended")? {
        eprintln!("recorded to {}", path.display());
    }
    Ok(if interrupted {
        ExitCode::from(130)
    } else {
        ExitCode::SUCCESS
    })
}

/// Flies `episodes` episodes of `s` with `controller` and adds their transitions to `builder`;
/// returns the summaries.
fn fly_into_dataset(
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

fn collect_cmd(args: CollectArgs) -> anyhow::Result<ExitCode> {
    let scenario =
        load_scenario_with_duration(args.scenario.as_ref(), args.duration, "--duration")?;
    let data = if !args.from_recording.is_empty() {
        let mut all: Option<crate::pets::dataset::Dataset> = None;
        for f in &args.from_recording {
            let rec = read_recording(f)?;
            let d = crate::record::dataset_from_recording(&rec, &f.display().to_string())?;
            match all.as_mut() {
                Some(a) => a.extend(&d)?,
                None => all = Some(d),
            }
        }
        all.expect("at least one recording")
    } else {
        let script = match &args.script {
            Some(p) => InputScript::from_file(p)?,
            None => InputScript::default(),
        };
        let mode = args
            .controller
            .mode("collect flies pid or teleop; MPC data comes from `learn` or recordings")?;
        let modal = ModalController::new(&scenario, mode);
        let base = args.seed.unwrap_or(scenario.seeds.base);
        let mut controller =
            crate::control::Explore::new(modal, scenario.team.leader, args.action_noise, base);
        let mut builder = crate::pets::dataset::DatasetBuilder::new(&scenario);
        let b = bar(
            args.episodes * scenario.control_steps_per_episode(),
            "collect",
        );
        fly_into_dataset(
            &scenario,
            &mut controller,
            base..base + args.episodes,
            &script,
            &mut builder,
            &b,
        )?;
        b.finish_and_clear();
        eprintln!("dropped {} rows by the filter", builder.dropped);
        builder.finish()
    };
    data.save(&args.output)?;
    println!(
        "{}",
        serde_json::json!({ "output": args.output, "rows": data.len(), "sim_time_s": data.header.sim_time_s, "state_dim": data.header.state_dim, "action_dim": data.header.action_dim })
    );
    Ok(ExitCode::SUCCESS)
}

fn train_cmd(args: TrainArgs) -> anyhow::Result<ExitCode> {
    let scenario = load_scenario(args.scenario.as_ref())?;
    let mut data = crate::pets::dataset::Dataset::load(&args.data[0])?;
    for f in &args.data[1..] {
        data.extend(&crate::pets::dataset::Dataset::load(f)?)?;
    }
    let cfg = args.train.config(args.seed, args.threads.unwrap_or(0))?;
    let b = bar(cfg.epochs as u64, "train");
    let (model, report) = crate::pets::model::train(&data, &scenario, &cfg, &mut |_, mse| {
        b.inc(1);
        b.set_message(format!("mse {mse:.3}"));
    })?;
    b.finish_and_clear();
    model.save(&args.output)?;
    println!("{}", serde_json::to_string(&report)?);
    Ok(ExitCode::SUCCESS)
}

fn learn_cmd(args: LearnArgs) -> anyhow::Result<ExitCode> {
    let scenario =
        load_scenario_with_duration(args.scenario.as_ref(), args.episode_s, "--episode-s")?;
    let per_episode = scenario.episode.duration_s as f64;
    let initial_episodes = (args.initial_s / per_episode).floor().max(1.0) as u64;
    let mpc_episodes = (args.iteration_s / per_episode).floor().max(1.0) as u64;
    let steps = scenario.control_steps_per_episode();
    let none = InputScript::default();
    // Wall time per phase, on stderr (stdout's iteration lines stay the same run to run).
    let started = std::time::Instant::now();
    let mut phase = std::time::Instant::now();
    let mut lap = |what: &str| {
        eprintln!("{what}: {:.1} s", phase.elapsed().as_secs_f64());
        phase = std::time::Instant::now();
    };
    let mut builder = crate::pets::dataset::DatasetBuilder::new(&scenario);
    let b = bar(initial_episodes * steps, "PID data");
    let mut pid = crate::control::Explore::new(
        ModalController::new(&scenario, Mode::Pid),
        scenario.team.leader,
        args.action_noise,
        args.seed,
    );
    fly_into_dataset(
        &scenario,
        &mut pid,
        args.seed..args.seed + initial_episodes,
        &none,
        &mut builder,
        &b,
    )?;
    b.finish_and_clear();
    lap("PID data");
    let mut data = builder.finish();
    // `--threads` serves the planner and the training alike.
    let cfg = args
        .train
        .config(args.seed, args.planner.threads.unwrap_or(0))?;
    for k in 1..=args.iterations {
        let b = bar(cfg.epochs as u64, &format!("train {k}"));
        let (m, report) = crate::pets::model::train(&data, &scenario, &cfg, &mut |_, _| b.inc(1))?;
        b.finish_and_clear();
        lap(&format!("iteration {k}: training"));
        let mut mpc = crate::pets::planner::MpcController::new(
            &scenario,
            m,
            args.planner.config(&scenario, args.seed + k as u64),
        )?;
        let mut fresh = crate::pets::dataset::DatasetBuilder::new(&scenario);
        let b = bar(mpc_episodes * steps, &format!("MPC {k}"));
        let first = 1_000_000 * k as u64 + args.seed;
        let summaries = fly_into_dataset(
            &scenario,
            &mut mpc,
            first..first + mpc_episodes,
            &none,
            &mut fresh,
            &b,
        )?;
        b.finish_and_clear();
        lap(&format!("iteration {k}: MPC flight"));
        data.extend(&fresh.finish())?;
        let successes = summaries.iter().filter(|s| s.success).count();
        let held = summaries.iter().filter(|s| s.held_at_end).count();
        println!(
            "{}",
            serde_json::json!({
                "iteration": k,
                "dataset_rows": data.len(),
                "validation_mse": report.validation_mse,
                "validation_nll": report.validation_nll,
                "constant_baseline_mse": report.constant_baseline_mse,
                "episode_returns": summaries.iter().map(|s| s.return_).collect::<Vec<_>>(),
                "final_errors_m": summaries.iter().map(|s| s.final_payload_error_m).collect::<Vec<_>>(),
                "success_rate": successes as f64 / summaries.len().max(1) as f64,
                "held_at_end_rate": held as f64 / summaries.len().max(1) as f64,
            })
        );
    }
    // The final model learns from everything gathered.
    let b = bar(cfg.epochs as u64, "final train");
    let (m, _) = crate::pets::model::train(&data, &scenario, &cfg, &mut |_, _| b.inc(1))?;
    b.finish_and_clear();
    lap("final training");
    m.save(&args.output)?;
    eprintln!(
        "model written to {} ({:.1} s in all)",
        args.output.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}

fn attach_cmd(args: AttachArgs) -> anyhow::Result<ExitCode> {
    let mut bus = BusOptions {
        listen: Vec::new(),
        connect: vec![args.connect.clone()],
        ..BusOptions::default()
    };
    bus.config_file = args.zenoh_config.clone();
    let opts = crate::bus::attach::AttachOptions {
        bus,
        session: args.session,
        tui: args.tui,
        json: args.json,
        list: args.list,
        count: args.count,
        wait_s: args.wait,
        waypoint: args.waypoint.map(|v| [v[0], v[1], v[2]]),
        mode: args.mode.map(ControllerKind::start_mode),
    };
    if opts.tui {
        require_terminal()?;
    }
    let stdout = std::io::stdout();
    let dashboard = |session: &zenoh::Session, id: &str, endpoint: &str| {
        crate::tui::attached::run_attached(session, id, endpoint, &AtomicBool::new(false))
    };
    let code = crate::bus::attach::run_attach(&opts, &mut stdout.lock(), &dashboard)?;
    Ok(ExitCode::from(code))
}

fn totals(summaries: &[EpisodeSummary]) -> String {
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

fn table_header() -> String {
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

fn table_row(s: &EpisodeSummary) -> String {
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

fn read_recording(file: &Path) -> anyhow::Result<Recording> {
    let rec = Recording::read(file)?;
    if let Some(damage) = &rec.damage {
        eprintln!(
            "warning: {}: {damage}; using the {} messages before it",
            file.display(),
            rec.messages.len()
        );
    }
    Ok(rec)
}

fn replay_cmd(args: ReplayArgs) -> anyhow::Result<ExitCode> {
    let rec = read_recording(&args.file)?;
    let name = args.file.display().to_string();
    if args.tui {
        require_terminal()?;
        let player = crate::tui::replay::Player::new(&rec, &name)?;
        install_interrupt_handler();
        crate::tui::replay::run_replay(&player, &INTERRUPTED)?;
        return Ok(ExitCode::SUCCESS);
    }
    let outcome = replay(&rec, &name, args.replan)?;
    let verifying = args.verify || args.replan;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&outcome)?);
    } else if !verifying {
        println!("{}", table_header());
        for s in &outcome.summaries {
            println!("{}", table_row(s));
        }
        if !outcome.summaries.is_empty() {
            println!("{}", totals(&outcome.summaries));
        }
    }
    if let Some(d) = &outcome.first_difference {
        eprintln!("{name}: replay differs: {d}");
        return Ok(ExitCode::from(1));
    }
    if verifying && !args.json {
        println!(
            "{name}: {} episodes, {} steps replayed bit for bit ({})",
            outcome.episodes,
            outcome.steps,
            if args.replan {
                "physics and controllers"
            } else {
                "physics"
            }
        );
    }
    Ok(if rec.damage.is_some() {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

fn print_inspection(file: &Path, i: &Inspection) {
    println!(
        "{}: {} bytes, {} messages, {:.2} s of simulated time",
        file.display(),
        i.size_bytes,
        i.messages,
        i.duration_s
    );
    let s = &i.session;
    let get = |k: &str| s.get(k).map(String::as_str).unwrap_or("?");
    println!(
        "session: scenario {}, seed {}, {} episodes planned, controller {}, skyhaul {}, format {}",
        get("scenario_name"),
        get("base_seed"),
        get("episodes"),
        get("controller"),
        get("skyhaul_version"),
        get("format_version")
    );
    println!("command: {}", get("command_line"));
    println!("channels:");
    for c in &i.channels {
        println!(
            "  {:<26} {:<32} {:>8} messages",
            c.topic, c.schema, c.messages
        );
    }
    for (name, media, bytes) in &i.attachments {
        println!("attachment: {name} ({media}, {bytes} bytes)");
    }
    println!("episodes:");
    for e in &i.episodes {
        match &e.summary {
            Some(s) => println!(
                "  {:>3} seed {:<6} {:<12} success {:<5} held at end {:<5} final error {:.3} m, max swing {:.1}°, formation {:.3} m, return {:.2}, {} steps",
                e.episode,
                e.seed,
                s.termination,
                s.success,
                s.held_at_end,
                s.final_payload_error_m,
                s.max_swing_deg,
                s.mean_formation_error_m,
                s.return_,
                s.steps
            ),
            None => println!("  {:>3} seed {:<6} incomplete (no end recorded)", e.episode, e.seed),
        }
    }
    for p in &i.problems {
        println!("problem: {p}");
    }
    if let Some(d) = &i.damage {
        println!("damage: {d}");
    }
}

fn inspect_cmd(file: &Path, json: bool) -> anyhow::Result<ExitCode> {
    let rec = Recording::read(file)?;
    let report = inspect(&rec);
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_inspection(file, &report);
    }
    if let Err(e) = rec.session(&file.display().to_string()) {
        eprintln!("error: {e}");
        return Ok(ExitCode::from(1));
    }
    if let Some(d) = &report.damage {
        eprintln!("error: {}: {d}", file.display());
        return Ok(ExitCode::from(1));
    }
    Ok(if report.problems.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn recover_cmd(file: &Path, output: &Path) -> anyhow::Result<ExitCode> {
    let rec = Recording::read(file)?;
    let written = recover(&rec, output).map_err(anyhow::Error::msg)?;
    match &rec.damage {
        Some(d) => println!(
            "{}: {d}; recovered {written} messages to {}",
            file.display(),
            output.display()
        ),
        None => println!(
            "{}: no damage found; copied {written} messages to {}",
            file.display(),
            output.display()
        ),
    }
    Ok(ExitCode::SUCCESS)
}

fn bench(args: BenchArgs) -> anyhow::Result<ExitCode> {
    let base = Scenario::embedded_default();
    // The shipped model at the default planner settings: does live MPC keep up?
    let threads = args
        .planner
        .threads
        .unwrap_or_else(crate::pets::planner::default_threads);
    // Live flight: the planner works to the deadline of a paced session.
    let measure_live_mpc = |model| {
        let mut cfg = args.planner.config(&base, 1);
        cfg.threads = threads;
        cfg.deadline_s = Some(0.8 * base.world.control_dt_s);
        crate::bench::bench_live_mpc(&base, model, cfg, args.mpc_episodes)
    };
    if args.mpc_only {
        let (model, _) = load_model(args.planner.model.as_ref(), &base)?;
        println!(
            "{}",
            serde_json::to_string_pretty(&measure_live_mpc(model)?)?
        );
        return Ok(ExitCode::SUCCESS);
    }
    if args.planning_only {
        let planning = crate::bench::bench_planning(&base, threads, args.plans)?;
        println!("{}", serde_json::to_string_pretty(&planning)?);
        return Ok(ExitCode::SUCCESS);
    }
    let mut results = Vec::new();
    for drones in [1, 3, 8] {
        let r = bench_simulation(&base, drones, args.sim_seconds)?;
        if !args.json {
            println!(
                "{} drones: {:.0} physics steps/s, {:.0}× real time ({:.1} s simulated in {:.2} s)",
                r.drones, r.physics_steps_per_s, r.realtime_factor, r.sim_time_s, r.wall_time_s
            );
        }
        results.push(r);
    }
    let recording = crate::bench::bench_recording(&base, args.sim_seconds)?;
    if !args.json {
        println!(
            "recording (3 drones): {:.0}× real time recording vs {:.0}× without ({:.1}% overhead), {:.0} bytes per simulated minute; replay --verify {:.0}× real time",
            recording.realtime_factor_recording,
            recording.realtime_factor_plain,
            recording.overhead_percent,
            recording.bytes_per_sim_minute,
            recording.replay_verify_realtime_factor
        );
    }
    let bus = crate::bench::bench_bus(&base, 10.0, args.sim_seconds)?;
    if !args.json {
        println!(
            "zenoh (3 drones, loopback): latency p50 {:.3} ms p99 {:.3} ms, {} of {} states received, {:.0} msg/s at the control rate; {:.0}× real time publishing vs {:.0}× without",
            bus.latency_p50_ms,
            bus.latency_p99_ms,
            bus.states_received,
            bus.states_sent,
            bus.messages_per_s,
            bus.realtime_factor_publishing,
            bus.realtime_factor_plain
        );
    }
    let planning = crate::bench::bench_planning(&base, threads, args.plans)?;
    if !args.json {
        println!(
            "planning ({}, {} threads, {} kernel, FMA peak {:.0} GFLOP/s; 45-state, 12-action, 5 × 4×200 SiLU): random shooting N=1000 H=15 P=20 {:.0} ms ({:.0}% of peak); CEM 400×5 it, 40 elites, H=15 P=20 {:.0} ms ({:.0}% of peak); forward {:.1} GFLOP/s on one thread vs {:.1} dfdx ({:.2}× faster); training {:.0} samples/s",
            planning.cpu.model,
            planning.threads,
            planning.kernel,
            planning.fma_peak_gflops,
            planning.random_shooting_ms,
            planning.random_shooting.percent_of_peak,
            planning.cem_ms,
            planning.cem.percent_of_peak,
            planning.forward_gflops,
            planning.dfdx_forward_gflops,
            planning.fused_speedup,
            planning.training_samples_per_s
        );
    }
    let live_mpc = match load_model(None, &base) {
        Ok((model, _)) => {
            let r = measure_live_mpc(model)?;
            if !args.json {
                println!(
                    "live MPC (shipped model {}, default planner): {:.1} ms per control step (p50 {:.1}, p99 {:.1}, {} of {} over) of a {:.0} ms period, {:.2}× real time, {}/{} episodes succeeded, {} held at end",
                    r.network,
                    r.step_ms_mean,
                    r.step_ms_p50,
                    r.step_ms_p99,
                    r.steps_over_period,
                    r.steps,
                    r.control_period_ms,
                    r.realtime_factor,
                    r.successes,
                    r.episodes,
                    r.held_at_end
                );
            }
            Some(r)
        }
        Err(e) => {
            eprintln!("live MPC not measured: {e}");
            None
        }
    };
    if args.json {
        let profile = if cfg!(debug_assertions) {
            "debug"
        } else {
            "release"
        };
        let doc = serde_json::json!({
            "bench": "simulation", "profile": profile, "threads": threads,
            "results": results, "recording": recording, "zenoh": bus, "planning": planning,
            "live_mpc": live_mpc,
        });
        println!("{}", serde_json::to_string_pretty(&doc)?);
    }
    Ok(ExitCode::SUCCESS)
}

fn check(files: &[PathBuf]) -> anyhow::Result<ExitCode> {
    let mut bad = 0;
    for f in files {
        match Scenario::from_file(f) {
            Ok(s) => println!("{}: ok ({}, {} drones)", f.display(), s.name, s.team.drones),
            Err(e) => {
                println!("{e}");
                bad += 1;
            }
        }
    }
    Ok(if bad == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
