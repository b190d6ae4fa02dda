//! `skyhaul attach`: live sessions on the bus.

use super::*;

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
    pub mode: Option<Mode>,
    /// Show the session in the read-only terminal dashboard.
    #[arg(long, conflicts_with_all = ["json", "list", "count"])]
    pub tui: bool,
}

pub(super) fn attach_cmd(args: AttachArgs) -> anyhow::Result<ExitCode> {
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
        mode: args.mode,
    };
    if opts.tui {
        require_terminal()?;
        install_interrupt_handler();
    }
    let stdout = std::io::stdout();
    let dashboard = |session: &zenoh::Session, id: &str, endpoint: &str| {
        crate::tui::attached::run_attached(session, id, endpoint, &INTERRUPTED)
            .map_err(|e| Box::new(e) as Box<dyn std::error::Error + Send + Sync>)
    };
    let code = crate::bus::attach::run_attach(&opts, &mut stdout.lock(), &dashboard)?;
    Ok(ExitCode::from(code))
}
