//! Options shared by several commands: the controller, the MPC's planner and model, Zenoh,
//! training.

use super::*;

/// Splitting a long session's recording into pieces (`run-000.mcap`, `run-001.mcap`, …), each a
/// whole recording of its episodes.
#[derive(Debug, Clone, clap::Args)]
pub struct SplitArgs {
    /// Go on in a new piece at the first episode boundary after this many simulated seconds in
    /// the current one (the dashboard: 3600 unless given; 0: never).
    #[arg(long, value_name = "S")]
    pub record_split_s: Option<f64>,
    /// Go on in a new piece at the first episode boundary after the current one reaches this
    /// many megabytes (10^6 bytes; 0: never).
    #[arg(long, value_name = "MB")]
    pub record_split_mb: Option<f64>,
    /// Keep only the newest N pieces: older ones are deleted as new ones start.
    #[arg(long, value_name = "N")]
    pub record_keep: Option<usize>,
}

impl SplitArgs {
    /// The split policy, with `default_s` as the time limit when none is given.
    pub fn policy(&self, default_s: Option<f64>) -> anyhow::Result<crate::record::SplitPolicy> {
        crate::record::SplitPolicy::from_flags(
            self.record_split_s.or(default_s),
            self.record_split_mb,
            self.record_keep,
        )
        .map_err(anyhow::Error::msg)
    }
}

/// The dashboard's recording splits every simulated hour unless told otherwise.
pub const DASHBOARD_SPLIT_S: f64 = 3600.0;

/// Planner options of `--controller mpc`: the model, and the planner's fields (`--planner` and
/// the rest, each laid over the scenario's `[planner]` section, itself laid over its preset).
#[derive(Debug, Clone, clap::Args)]
pub struct PlannerArgs {
    /// The learned model (default: the scenario's shipped model: built in, `models/` beside the
    /// binary, then the user's data directory).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Plan with the simulator itself as the model instead of a learned one: a check of the
    /// planner and the reward that leaves learning out (slow: one world per rollout).
    #[arg(long, conflicts_with = "model")]
    pub oracle: bool,
    /// Threads the planner's rollouts are split over (default: every core). The plans are the
    /// same bits for any count.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Live flight (dashboard, `--realtime`): the share of the control period a plan may take;
    /// CEM stops refining when one more iteration would end past it.
    #[arg(long, default_value_t = crate::pets::planner::DEFAULT_LIVE_SHARE)]
    pub live_share: f32,
    /// The planner's settings: a preset and the fields that differ from it (as the scenario's
    /// `[planner]` section writes them, `--set planner.FIELD=VALUE`).
    #[command(flatten)]
    pub settings: crate::scenario::PlannerSection,
}

impl Default for PlannerArgs {
    /// The flags' defaults (no planner field given: the scenario's planner).
    fn default() -> Self {
        flag_defaults()
    }
}

impl PlannerArgs {
    /// The planner configuration for `scenario`: its `[planner]` (a preset and its fields,
    /// [`PlannerConfig::resolve`]) with the flags laid over it.
    pub fn config(&self, scenario: &Scenario, seed: u64) -> PlannerConfig {
        PlannerConfig {
            threads: self.threads.unwrap_or(0),
            live_share: self.live_share,
            ..PlannerConfig::resolve(scenario, &self.settings, seed)
        }
    }
}

/// A planner and the bytes a recording attaches so that replay can rebuild it.
pub type PlannerWithAttachment = (Box<dyn Controller>, Option<Vec<u8>>);

/// The MPC of `--controller mpc` and what a recording attaches so that replay can rebuild it
/// (for `--oracle`, which plans with the simulator, the planner's settings alone).
/// `live_speed`: paced flight at that many times real time, whose plans keep to the live
/// deadline (see `PlannerConfig::deadline_s`).
pub fn mpc_planner(
    args: &PlannerArgs,
    scenario: &Scenario,
    seed: u64,
    live_speed: Option<f32>,
) -> anyhow::Result<PlannerWithAttachment> {
    let mut cfg = args.config(scenario, seed);
    cfg.deadline_s = live_speed.map(|f| cfg.live_deadline_s(scenario.world.control_dt_s, f));
    if args.oracle {
        let bytes = crate::pets::planner::ModelAttachment::simulator(&cfg).to_bytes();
        let mpc = crate::pets::planner::MpcController::with_simulator(scenario, cfg)?;
        return Ok((Box::new(mpc), Some(bytes)));
    }
    let (model, _) = load_model(args.model.as_ref(), scenario)?;
    let bytes = crate::pets::planner::ModelAttachment::new(&model, &cfg).to_bytes();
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
    let file_name = format!("{}.safetensors", scenario.name);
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
                    let paths: Vec<String> = places
                        .iter()
                        .map(|d| d.join(&file_name).display().to_string())
                        .collect();
                    anyhow::bail!(
                        "no model fits scenario `{}`: none is shipped for it, and none is in {}; \
                         learn one with `skyhaul learn --scenario FILE -o {}` (it is found \
                         there) or pass --model",
                        scenario.name,
                        paths.join(" or "),
                        paths.first().unwrap_or(&file_name)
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
pub(super) fn model_dirs() -> Vec<PathBuf> {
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

/// The live Foxglove view of a session.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct FoxgloveArgs {
    /// Serve the session on a Foxglove WebSocket at ADDR (default 127.0.0.1:8765) with the
    /// recording's channels (/tf, /scene, /points, /skyhaul/…): in Foxglove's app, Open
    /// connection → Foxglove WebSocket. Loopback only unless --insecure.
    #[arg(long, value_name = "ADDR", num_args = 0..=1,
          default_missing_value = crate::bus::foxglove::DEFAULT_ADDRESS)]
    pub foxglove: Option<String>,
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
    /// Publish at most this many steps' samples per second of wall time (0: no limit): a flight
    /// flown flat out thins its state stream instead of flooding its subscribers; episode
    /// events always go. The default passes every step at 16x.
    #[arg(long, default_value_t = crate::bus::DEFAULT_MAX_RATE_HZ)]
    pub publish_max_rate: f64,
    /// Allow `--zenoh-listen` on an address beyond this machine without TLS, or `--foxglove`
    /// beyond loopback (refused otherwise).
    #[arg(long)]
    pub insecure: bool,
    /// Appear in the ROS 2 graph over rmw_zenoh: /tf, /skyhaul/payload/pose, /skyhaul/markers,
    /// /skyhaul/metrics, /clock, and /skyhaul/goal (with --accept-remote-commands). Where a
    /// router (rmw_zenohd) already listens on the listen endpoint, the session joins it.
    #[arg(long, conflicts_with = "no_zenoh")]
    pub ros2: bool,
    /// The ROS 2 domain id (default: ROS_DOMAIN_ID, else 0).
    #[arg(long, value_name = "ID", requires = "ros2")]
    pub ros_domain_id: Option<u32>,
}

impl ZenohArgs {
    /// The bus options these flags describe (an out-of-range ROS domain is an error).
    pub fn options(&self) -> anyhow::Result<BusOptions> {
        let ros2 = if self.ros2 {
            let env = std::env::var("ROS_DOMAIN_ID").ok();
            let domain = crate::bus::ros::domain_from(self.ros_domain_id, env.as_deref())
                .map_err(anyhow::Error::msg)?;
            Some(crate::bus::ros::RosOptions { domain })
        } else {
            None
        };
        let listen = if self.listen.is_empty() {
            vec![crate::bus::DEFAULT_LISTEN.to_string()]
        } else {
            self.listen.clone()
        };
        Ok(BusOptions {
            listen,
            connect: self.connect.clone(),
            config_file: self.config.clone(),
            accept_remote_commands: self.accept_remote_commands,
            publish_every: self.publish_every.max(1),
            max_rate_hz: (self.publish_max_rate > 0.0).then_some(self.publish_max_rate),
            insecure: self.insecure,
            ros2,
        })
    }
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
    /// Passes over the data [default: 40, or more for a small dataset: at least 4,000
    /// gradient steps per member].
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Gradient steps per member a small dataset trains to at least, its epochs raised
    /// [default: 4,000 without `--epochs`, 0 with it].
    #[arg(long)]
    pub min_steps: Option<usize>,
    /// Rows per gradient step and member.
    #[arg(long, default_value_t = 256)]
    pub batch: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = 1e-3)]
    pub learning_rate: f32,
    /// Loss: nll (PETS) or mse (the thesis).
    #[arg(long, default_value = "nll")]
    pub loss: String,
    /// What computes the gradients: kernel (the planner's fixed-order kernel, fast) or dfdx
    /// (the reference, which made the shipped models).
    #[arg(long, value_enum, default_value_t = crate::pets::model::Trainer::default())]
    pub trainer: crate::pets::model::Trainer,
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
            epochs: self.epochs.unwrap_or(40),
            holdout_fraction: 0.1,
            seed,
            trainer: self.trainer,
            kernel: None,
            threads,
            // Given epochs are the epochs; left out, a small dataset gets enough steps.
            min_steps: match (self.min_steps, self.epochs) {
                (Some(n), _) => n,
                (None, Some(_)) => 0,
                (None, None) => crate::pets::model::MIN_GRADIENT_STEPS,
            },
        })
    }
}
