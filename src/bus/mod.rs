//! The bus: each session publishes its state, action, reward, metrics and events over Zenoh under
//! `skyhaul/<session-id>/…`, declares a liveliness token, answers queries for its scenario and
//! latest state, and — only when the user enables it — takes remote commands, which enter the
//! simulation as operator inputs at a step and are recorded, so replay stays bit for bit.
//!
//! Defaults keep traffic on this machine: peer mode, multicast scouting off, listening on
//! `tcp/127.0.0.1:7447` only.

pub mod attach;
pub mod foxglove;
mod outbox;
pub mod ros;

use crate::control::{Mode, OperatorInput};
use crate::episode::StepReport;
use crate::record::messages::{ActionMsg, EpisodeEventMsg, MetricsMsg, RewardMsg, StateMsg};
use serde::Serialize;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use zenoh::bytes::Encoding;
use zenoh::handlers::FifoChannelHandler;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::Queryable;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

/// The default endpoint a session listens on (loopback only).
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7447";
/// The default endpoint `attach` connects to.
pub const DEFAULT_CONNECT: &str = DEFAULT_LISTEN;
/// Steps' samples published per second of wall time at most, by default: every step at 16x
/// real time (320 per second) passes; a flight flown flat out is thinned to this.
pub const DEFAULT_MAX_RATE_HZ: f64 = 400.0;
/// Key prefix of every skyhaul key.
pub const PREFIX: &str = "skyhaul";

/// How to reach the network.
#[derive(Debug, Clone, PartialEq)]
pub struct BusOptions {
    /// Endpoints to listen on (default `tcp/127.0.0.1:7447`).
    pub listen: Vec<String>,
    /// Endpoints to connect to.
    pub connect: Vec<String>,
    /// A Zenoh configuration file (JSON5) to start from: TLS, authentication, access control.
    pub config_file: Option<PathBuf>,
    /// Whether `cmd/waypoint` and `cmd/mode` are honoured.
    pub accept_remote_commands: bool,
    /// Publish every this many control steps (1: every step).
    pub publish_every: u64,
    /// At most this many steps' samples per second of wall time (`None`: no limit).
    pub max_rate_hz: Option<f64>,
    /// Allow listening beyond this machine without TLS (`--insecure`).
    pub insecure: bool,
    /// Appear in the ROS 2 graph over rmw_zenoh (`--ros2`).
    pub ros2: Option<ros::RosOptions>,
}

impl Default for BusOptions {
    fn default() -> Self {
        BusOptions {
            listen: vec![DEFAULT_LISTEN.into()],
            connect: Vec::new(),
            config_file: None,
            accept_remote_commands: false,
            publish_every: 1,
            max_rate_hz: Some(DEFAULT_MAX_RATE_HZ),
            insecure: false,
            ros2: None,
        }
    }
}

/// A bus that could not be opened or used.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The Zenoh configuration is invalid.
    #[error("zenoh configuration: {0}")]
    Config(String),
    /// The session could not be opened (a port in use, an unreachable endpoint).
    #[error("cannot open the zenoh session ({endpoints}): {why}")]
    Open {
        /// The endpoints tried.
        endpoints: String,
        /// What Zenoh said, with a hint.
        why: String,
    },
    /// Declaring a publisher, token or queryable failed.
    #[error("zenoh: {0}")]
    Declare(String),
}

/// Steps the rate limit lets through at once (a burst after a pause).
const BURST_STEPS: f64 = 20.0;

/// A token bucket: `rate` admissions per second, up to [`BURST_STEPS`] at once.
#[derive(Debug, Clone, Copy)]
struct TokenBucket {
    tokens: f64,
    last: std::time::Instant,
}

impl TokenBucket {
    fn full(now: std::time::Instant) -> TokenBucket {
        TokenBucket {
            tokens: BURST_STEPS,
            last: now,
        }
    }

    /// Whether one more is admitted at `now`.
    fn admit(&mut self, rate: f64, now: std::time::Instant) -> bool {
        let elapsed = now.saturating_duration_since(self.last).as_secs_f64();
        self.tokens = (self.tokens + elapsed * rate).min(BURST_STEPS);
        self.last = now;
        let admitted = self.tokens >= 1.0;
        if admitted {
            self.tokens -= 1.0;
        }
        admitted
    }
}

/// Builds a Zenoh configuration: the file (if any) for everything but the endpoints, then peer
/// mode (unless the file sets a mode), multicast scouting off, and the endpoints of `opts` —
/// endpoints always come from the command line, so no file can make a session listen beyond
/// what was asked.
pub fn zenoh_config(opts: &BusOptions) -> Result<zenoh::Config, BusError> {
    let mut c = match &opts.config_file {
        Some(p) => zenoh::Config::from_file(p)
            .map_err(|e| BusError::Config(format!("{}: {e}", p.display())))?,
        None => zenoh::Config::default(),
    };
    let set = |c: &mut zenoh::Config, key: &str, value: String| {
        c.insert_json5(key, &value)
            .map_err(|e| BusError::Config(format!("{key} = {value}: {e}")))
    };
    let file_sets_mode =
        opts.config_file.is_some() && c.get_json("mode").is_ok_and(|m| m != "null");
    if !file_sets_mode {
        set(&mut c, "mode", "\"peer\"".into())?;
    }
    set(&mut c, "scouting/multicast/enabled", "false".into())?;
    let list = |v: &[String]| serde_json::to_string(v).expect("strings serialize");
    set(&mut c, "listen/endpoints", list(&opts.listen))?;
    set(&mut c, "connect/endpoints", list(&opts.connect))?;
    // A state sample for a subscriber whose queue is full waits 1 ms by default before it is
    // dropped: with one stalled subscriber that alone would hold every sample 1 ms (a ceiling
    // of ~250 steps/s for everyone). 50 us, unless a configuration file chose otherwise.
    let drop_wait = "transport/link/tx/queue/congestion_control/drop/wait_before_drop";
    if c.get_json(drop_wait).is_ok_and(|v| v == "1000") {
        set(&mut c, drop_wait, "50".into())?;
    }
    Ok(c)
}

/// Whether a listen endpoint (`proto/host:port`, `proto/[v6]:port`, `unixsock-stream/path`)
/// stays on this machine: a loopback address, `localhost`, or a Unix socket.
pub fn is_local_endpoint(endpoint: &str) -> bool {
    let Some((proto, rest)) = endpoint.split_once('/') else {
        return false;
    };
    if proto.starts_with("unixsock") || proto == "vsock" {
        return true;
    }
    // Zenoh's `?metadata` and `#config` suffixes are not part of the address.
    let address = rest.split(['?', '#']).next().unwrap_or("");
    let host = match address.strip_prefix('[') {
        Some(v6) => v6.split(']').next().unwrap_or(""),
        None => address.rsplit_once(':').map_or(address, |(h, _)| h),
    };
    host.eq_ignore_ascii_case("localhost")
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

/// A session listens beyond this machine only over TLS (`tls/`, `quic/`: Zenoh's TLS, with the
/// certificates and user/password of a `--zenoh-config`; docs/zenoh.md), unless `--insecure`.
pub fn check_listen(opts: &BusOptions) -> Result<(), BusError> {
    let open = opts.listen.iter().find(|e| {
        let encrypted = e.starts_with("tls/") || e.starts_with("quic/");
        !encrypted && !is_local_endpoint(e)
    });
    match open {
        Some(e) if !opts.insecure => Err(BusError::Config(format!(
            "--zenoh-listen {e} listens beyond this machine without TLS: use a tls/ (or quic/) \
             endpoint with a --zenoh-config that sets its certificate and user/password \
             (docs/zenoh.md), or say --insecure"
        ))),
        _ => Ok(()),
    }
}

/// Where a ROS 2 user's router (`rmw_zenohd`, or any Zenoh router) already listens on an
/// endpoint this session would listen on, connects to it instead and listens on a free port of
/// the same host (for the direct peer links rmw_zenoh's sessions make): the session then joins
/// that router's ROS graph. Only loopback TCP endpoints are probed. Returns the routers joined.
pub fn join_local_routers(opts: &mut BusOptions) -> Vec<String> {
    let mut joined = Vec::new();
    for endpoint in opts.listen.iter_mut() {
        let Some(rest) = endpoint.strip_prefix("tcp/") else {
            continue;
        };
        // Zenoh's `?metadata` and `#config` suffixes are kept on the endpoint that replaces it.
        let cut = rest.find(['?', '#']).unwrap_or(rest.len());
        let (address, suffix) = (rest[..cut].to_string(), rest[cut..].to_string());
        if !is_local_endpoint(endpoint) {
            continue;
        }
        let Some(socket) = std::net::ToSocketAddrs::to_socket_addrs(&address)
            .ok()
            .and_then(|mut a| a.next())
        else {
            continue;
        };
        let timeout = std::time::Duration::from_millis(300);
        if std::net::TcpStream::connect_timeout(&socket, timeout).is_ok() {
            joined.push(endpoint.clone());
            *endpoint = format!("tcp/{}{suffix}", std::net::SocketAddr::new(socket.ip(), 0));
        }
    }
    opts.connect.extend(joined.iter().cloned());
    joined
}

/// Opens a Zenoh session with a clear error for the usual failures.
pub fn open_session(opts: &BusOptions) -> Result<Session, BusError> {
    check_listen(opts)?;
    let config = zenoh_config(opts)?;
    zenoh::open(config).wait().map_err(|e| {
        let why = e.to_string();
        let hint = if why.contains("in use") || why.contains("Address") || why.contains("bind") {
            " — the port is taken (another skyhaul session?): pick another with --zenoh-listen, or use --no-zenoh"
        } else {
            ""
        };
        BusError::Open {
            endpoints: opts.listen.iter().chain(opts.connect.iter()).cloned().collect::<Vec<_>>().join(", "),
            why: format!("{why}{hint}"),
        }
    })
}

/// A session id: letters, digits, `-` and `_` (a single key chunk).
pub fn valid_session_id(id: &str) -> bool {
    !id.is_empty()
        && id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

/// A default session id: the scenario name and the process id.
pub fn default_session_id(scenario: &str) -> String {
    let safe: String = scenario
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    format!("{safe}-{}", std::process::id())
}

/// What a session's bus has sent and let go (see [`Bus::traffic`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct BusTraffic {
    /// Steps whose samples were not published: over `--publish-max-rate`.
    pub steps_thinned: u64,
    /// State, action, reward and metrics samples put on the bus.
    pub samples_sent: u64,
    /// Samples let go because the sender fell behind the flight.
    pub samples_dropped: u64,
    /// Samples waiting.
    pub samples_queued: u64,
    /// Events put on the bus.
    pub events_sent: u64,
    /// Events waiting (a subscriber that stopped reading holds them until Zenoh closes it).
    pub events_queued: u64,
}

/// A remote command as received, before it is accepted or rejected.
#[derive(Debug, Clone, PartialEq)]
pub enum RemoteCommand {
    /// Accepted: enters the simulation as this operator input.
    Accepted(OperatorInput),
    /// Rejected, with the reason (nothing changes).
    Rejected(String),
}

/// A waypoint inside the world's bounds is accepted; anything else is rejected with why.
fn waypoint_command(goal_m: [f64; 3], bounds: ([f32; 3], [f32; 3])) -> RemoteCommand {
    let (lo, hi) = bounds;
    let inside = (0..3)
        .all(|k| goal_m[k].is_finite() && goal_m[k] > lo[k] as f64 && goal_m[k] < hi[k] as f64);
    if inside {
        RemoteCommand::Accepted(OperatorInput::Waypoint { goal_m })
    } else {
        RemoteCommand::Rejected(format!(
            "waypoint {goal_m:?} is outside the world bounds {lo:?}..{hi:?}"
        ))
    }
}

/// Parses a command sample (`cmd/waypoint` `{"goal_m":[x,y,z]}`, `cmd/mode` `{"mode":"pid"}`).
pub fn parse_command(key: &str, payload: &[u8], bounds: ([f32; 3], [f32; 3])) -> RemoteCommand {
    #[derive(serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Waypoint {
        goal_m: [f64; 3],
    }
    #[derive(serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct SetMode {
        mode: Mode,
    }
    let kind = key.rsplit('/').next().unwrap_or("");
    match kind {
        "waypoint" => match serde_json::from_slice::<Waypoint>(payload) {
            Ok(w) => waypoint_command(w.goal_m, bounds),
            Err(e) => RemoteCommand::Rejected(format!(
                "cmd/waypoint: {e} (expected {{\"goal_m\": [x, y, z]}})"
            )),
        },
        "mode" => match serde_json::from_slice::<SetMode>(payload) {
            Ok(m) => RemoteCommand::Accepted(OperatorInput::Mode { mode: m.mode }),
            Err(e) => RemoteCommand::Rejected(format!(
                "cmd/mode: {e} (expected {{\"mode\": \"pid\" | \"teleop\" | \"mpc\"}})"
            )),
        },
        other => RemoteCommand::Rejected(format!(
            "unknown command `{other}` (cmd/waypoint, cmd/mode)"
        )),
    }
}

/// A live session on the bus.
pub struct Bus {
    session: Session,
    id: String,
    /// State, action, reward and metrics samples (publishers 0–3), dropped where they cannot go.
    samples: outbox::Outbox,
    /// Episode events and notes: every one reaches every live subscriber.
    events: outbox::Outbox,
    _alive: LivelinessToken,
    _scenario: Queryable<()>,
    _latest_query: Queryable<()>,
    latest: Arc<Mutex<Option<Vec<u8>>>>,
    _episode_query: Queryable<()>,
    episode: Arc<Mutex<Option<Vec<u8>>>>,
    commands: Subscriber<FifoChannelHandler<Sample>>,
    accept_remote_commands: bool,
    publish_every: u64,
    /// The limit on samples per second of wall time, and its bucket.
    max_rate_hz: Option<f64>,
    bucket: Mutex<TokenBucket>,
    thinned: std::sync::atomic::AtomicU64,
    bounds: ([f32; 3], [f32; 3]),
    endpoint: String,
    /// The ROS 2 node (`--ros2`).
    ros: Option<ros::RosNode>,
    /// The goal of the last step (a ROS goal on the ground keeps its height).
    goal_m: Mutex<Option<[f64; 3]>>,
}

impl Bus {
    /// Opens the session `id` and declares its keys, token and queryables.
    pub fn open(
        opts: &BusOptions,
        id: &str,
        scenario: &crate::scenario::Scenario,
    ) -> Result<Bus, BusError> {
        let scenario_toml = scenario.to_toml_string();
        let bounds = (scenario.world.bounds_min_m, scenario.world.bounds_max_m);
        if !valid_session_id(id) {
            return Err(BusError::Declare(format!(
                "session id `{id}`: use letters, digits, '-' and '_'"
            )));
        }
        let mut opts = opts.clone();
        let joined = match opts.ros2 {
            Some(_) => join_local_routers(&mut opts),
            None => Vec::new(),
        };
        let opts = &opts;
        let session = open_session(opts).map_err(|e| match e {
            BusError::Open { endpoints, why } if !joined.is_empty() => BusError::Open {
                endpoints,
                why: format!(
                    "{why} — --ros2 found {} taken and tried to join it as a Zenoh router (as \
                     rmw_zenohd is); if it is not one, pick another --zenoh-listen",
                    joined.join(", ")
                ),
            },
            other => other,
        })?;
        let d = |e: zenoh::Error| BusError::Declare(e.to_string());
        let publisher = |topic: &str,
                         congestion: CongestionControl,
                         priority: Priority|
         -> Result<Publisher<'static>, BusError> {
            session
                .declare_publisher(format!("{PREFIX}/{id}/{topic}"))
                .encoding(Encoding::APPLICATION_JSON)
                .congestion_control(congestion)
                .priority(priority)
                .wait()
                .map_err(d)
        };
        let sample = |topic: &str| publisher(topic, CongestionControl::Drop, Priority::Data);
        let samples = vec![
            sample("state")?,
            sample("action")?,
            sample("reward")?,
            sample("metrics")?,
        ];
        let event = publisher("event", CongestionControl::Block, Priority::InteractiveHigh)?;
        let outbox_err = |e: std::io::Error| BusError::Declare(format!("a sender thread: {e}"));
        // A second of samples at 16x the control rate waits at most; older ones go first.
        let samples = outbox::Outbox::start("skyhaul-bus-samples", samples, Some(4 * 320))
            .map_err(outbox_err)?;
        let events =
            outbox::Outbox::start("skyhaul-bus-events", vec![event], None).map_err(outbox_err)?;
        let alive = session
            .liveliness()
            .declare_token(format!("{PREFIX}/{id}/alive"))
            .wait()
            .map_err(d)?;
        let scenario_text = scenario_toml;
        let scenario_queryable = session
            .declare_queryable(format!("{PREFIX}/{id}/scenario"))
            .callback(move |query| {
                let _ = query
                    .reply(query.key_expr().clone(), scenario_text.clone())
                    .encoding(Encoding::TEXT_PLAIN)
                    .wait();
            })
            .wait()
            .map_err(d)?;
        // Late attachers ask for the latest state and the current episode's start event.
        let latest_queryable = |topic: &str, what: &'static str| {
            let store: Arc<Mutex<Option<Vec<u8>>>> = Arc::new(Mutex::new(None));
            let answer = store.clone();
            session
                .declare_queryable(format!("{PREFIX}/{id}/{topic}"))
                .callback(move |query| {
                    let latest = answer.lock().map(|l| l.clone()).unwrap_or(None);
                    match latest {
                        Some(bytes) => {
                            let _ = query
                                .reply(query.key_expr().clone(), bytes)
                                .encoding(Encoding::APPLICATION_JSON)
                                .wait();
                        }
                        None => {
                            let _ = query.reply_err(what).wait();
                        }
                    }
                })
                .wait()
                .map_err(d)
                .map(|q| (q, store))
        };
        let (latest_query, latest) = latest_queryable("latest", "no state yet")?;
        let (episode_query, episode) = latest_queryable("episode", "no episode yet")?;
        let commands = session
            .declare_subscriber(format!("{PREFIX}/{id}/cmd/*"))
            .wait()
            .map_err(d)?;
        let endpoint = if !joined.is_empty() {
            format!("router {}", joined.join(","))
        } else if opts.listen.is_empty() {
            opts.connect.join(",")
        } else {
            opts.listen.join(",")
        };
        let ros = match &opts.ros2 {
            Some(r) => Some(
                ros::RosNode::declare(&session, r, id, scenario)
                    .map_err(|e| BusError::Declare(format!("the ROS 2 node: {e}")))?,
            ),
            None => None,
        };
        Ok(Bus {
            session,
            id: id.to_string(),
            samples,
            events,
            _alive: alive,
            _scenario: scenario_queryable,
            _latest_query: latest_query,
            latest,
            _episode_query: episode_query,
            episode,
            commands,
            accept_remote_commands: opts.accept_remote_commands,
            publish_every: opts.publish_every.max(1),
            max_rate_hz: opts.max_rate_hz,
            bucket: Mutex::new(TokenBucket::full(std::time::Instant::now())),
            thinned: Default::default(),
            bounds,
            endpoint,
            ros,
            goal_m: Mutex::new(None),
        })
    }

    /// The ROS 2 node, with `--ros2`.
    pub fn ros_node(&self) -> Option<&ros::RosNode> {
        self.ros.as_ref()
    }

    /// The session id.
    pub fn id(&self) -> &str {
        &self.id
    }

    /// Where the session listens (for the status line).
    pub fn endpoint(&self) -> &str {
        &self.endpoint
    }

    fn json<T: Serialize>(message: &T) -> Vec<u8> {
        serde_json::to_vec(message).expect("messages serialize")
    }

    /// Publishes one control step (every `publish_every` steps). Only queues: a slow
    /// subscriber never holds the flight.
    pub fn publish_step(&self, episode: u64, r: &StepReport) {
        let stamp_ns = self.ros.as_ref().map(|n| n.count_step(r.step));
        if self.ros.is_some() {
            if let Ok(mut g) = self.goal_m.lock() {
                *g = Some([r.goal_m.x as f64, r.goal_m.y as f64, r.goal_m.z as f64]);
            }
        }
        if !r.step.is_multiple_of(self.publish_every) || !self.within_rate() {
            return;
        }
        let (state, reward, metrics) = (
            StateMsg::new(episode, r.step, r.time_s, &r.state),
            RewardMsg::new(episode, r),
            MetricsMsg::new(episode, r),
        );
        if let (Some(node), Some(stamp_ns)) = (&self.ros, stamp_ns) {
            node.publish(stamp_ns, &state, &metrics, &reward);
        }
        let state = Self::json(&state);
        if let Ok(mut l) = self.latest.lock() {
            *l = Some(state.clone());
        }
        self.samples.send_all([
            (0, state),
            (1, Self::json(&ActionMsg::of_report(episode, r))),
            (2, Self::json(&reward)),
            (3, Self::json(&metrics)),
        ]);
    }

    /// Whether this step's samples fit the rate limit (outside the simulation: the wall clock
    /// only decides what the bus sends, never what is flown or recorded).
    fn within_rate(&self) -> bool {
        let admitted = match (self.max_rate_hz, self.bucket.lock()) {
            (Some(rate), Ok(mut bucket)) => bucket.admit(rate, std::time::Instant::now()),
            _ => true,
        };
        if !admitted {
            self.thinned
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
        admitted
    }

    /// What the bus let go so far: samples dropped because the sender fell behind, and
    /// messages sent (samples, events).
    pub fn traffic(&self) -> BusTraffic {
        BusTraffic {
            steps_thinned: self.thinned.load(std::sync::atomic::Ordering::Relaxed),
            samples_sent: self.samples.sent(),
            samples_dropped: self.samples.dropped(),
            samples_queued: self.samples.queued() as u64,
            events_sent: self.events.sent(),
            events_queued: self.events.queued() as u64,
        }
    }

    /// Publishes an episode event (start or end); a start is also kept for `episode` queries.
    pub fn publish_event(&self, event: &EpisodeEventMsg) {
        if let (Some(node), "start" | "end") = (&self.ros, event.event.as_str()) {
            node.count_episode(event.event == "start");
        }
        let bytes = Self::json(event);
        self.events.send(0, bytes.clone());
        if event.event == "start" {
            if let Ok(mut e) = self.episode.lock() {
                *e = Some(bytes);
            }
        }
    }

    /// Publishes a free-form event (a rejected command, a note).
    pub fn publish_note(&self, note: &serde_json::Value) {
        self.events.send(0, Self::json(note));
    }

    /// Remote commands received since the last call: accepted ones become operator inputs
    /// (only with `--accept-remote-commands`), others are rejected with a reason.
    pub fn poll_commands(&self) -> Vec<RemoteCommand> {
        let mut received = Vec::new();
        while let Ok(Some(sample)) = self.commands.try_recv() {
            let key = sample.key_expr().as_str().to_string();
            let payload = sample.payload().to_bytes();
            received.push((key.clone(), parse_command(&key, &payload, self.bounds)));
        }
        for goal in self.ros.iter().flat_map(|n| n.poll_goals()) {
            let key = crate::ros2::messages::GOAL.name.to_string();
            let current = self.goal_m.lock().ok().and_then(|g| *g);
            let parsed = match goal {
                // rviz2's "2D Goal Pose" sends a pose on the ground: keep the goal's height.
                Ok([x, y, z]) if z == 0.0 && current.is_some() => {
                    let height = current.map_or(z, |c| c[2]);
                    waypoint_command([x, y, height], self.bounds)
                }
                Ok(goal_m) => waypoint_command(goal_m, self.bounds),
                Err(why) => RemoteCommand::Rejected(format!("{key}: {why}")),
            };
            received.push((key, parsed));
        }
        let mut out = Vec::new();
        for (key, parsed) in received {
            let result = match parsed {
                RemoteCommand::Accepted(_) if !self.accept_remote_commands => RemoteCommand::Rejected(format!(
                    "{key}: remote commands are off (start the session with --accept-remote-commands)"
                )),
                other => other,
            };
            if let RemoteCommand::Rejected(why) = &result {
                self.publish_note(
                    &serde_json::json!({ "event": "command_rejected", "key": key, "reason": why }),
                );
            }
            out.push(result);
        }
        out
    }

    /// Puts what is queued, then closes the session (the liveliness token goes with it). A
    /// subscriber that stopped reading holds neither for long: queued samples get half a
    /// second, events two, and the session's close two more (Zenoh's own default is 10 s,
    /// spent in full on a link that does not read).
    pub fn close(self) {
        let Bus {
            session,
            mut samples,
            mut events,
            ros,
            ..
        } = self;
        if let Some(node) = ros {
            node.close();
        }
        samples.close(std::time::Duration::from_millis(500));
        events.close(std::time::Duration::from_secs(2));
        // Zenoh's close cannot be given a shorter timeout in its stable API: it runs on a
        // thread of its own, waited for two seconds, and finishes there if it takes longer.
        let (done, closed) = std::sync::mpsc::channel();
        let closing = std::thread::Builder::new()
            .name("skyhaul-bus-close".into())
            .spawn(move || {
                let _ = session.close().wait();
                let _ = done.send(());
            });
        if closing.is_ok() {
            let _ = closed.recv_timeout(std::time::Duration::from_secs(2));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rate_limit_admits_a_burst_then_its_rate() {
        let t0 = std::time::Instant::now();
        let mut bucket = TokenBucket::full(t0);
        let burst = (0..100).filter(|_| bucket.admit(400.0, t0)).count();
        assert_eq!(burst, BURST_STEPS as usize);
        // One second later: 400 more at most, however many are asked for.
        let t1 = t0 + std::time::Duration::from_secs(1);
        let admitted = (0..1000).filter(|_| bucket.admit(400.0, t1)).count();
        assert_eq!(
            admitted, BURST_STEPS as usize,
            "the bucket holds at most a burst"
        );
        // Steps every 2.5 ms (400/s) all pass; every 1 ms (1000/s), 40 % do.
        let mut steady = TokenBucket::full(t0);
        let at = |ms: f64| t0 + std::time::Duration::from_secs_f64(ms * 1e-3);
        let paced = (1..=4000)
            .filter(|k| steady.admit(400.0, at(*k as f64 * 2.5)))
            .count();
        assert_eq!(paced, 4000);
        let mut fast = TokenBucket::full(t0);
        let flat_out = (1..=10_000)
            .filter(|k| fast.admit(400.0, at(*k as f64)))
            .count();
        assert!(
            (4000..=4000 + BURST_STEPS as usize).contains(&flat_out),
            "{flat_out}"
        );
    }

    #[test]
    fn a_router_on_the_listen_endpoint_is_joined_not_fought_over() {
        let router = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let taken = format!("tcp/{}", router.local_addr().unwrap());
        let free = {
            let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
            format!("tcp/{}", l.local_addr().unwrap())
        };
        let mut opts = BusOptions {
            listen: vec![taken.clone(), free.clone(), "tcp/0.0.0.0:1".into()],
            ..BusOptions::default()
        };
        let joined = join_local_routers(&mut opts);
        assert_eq!(joined, std::slice::from_ref(&taken));
        assert_eq!(opts.connect, [taken]);
        // It listens on a free port of the same host instead; the rest are untouched (and an
        // address beyond loopback is never probed).
        assert_eq!(
            opts.listen,
            ["tcp/127.0.0.1:0".to_string(), free, "tcp/0.0.0.0:1".into()]
        );
        // Zenoh's `#config` suffix stays on the endpoint that replaces it.
        let mut with_config = BusOptions {
            listen: vec![format!("{}#iface=lo", opts.connect[0])],
            ..BusOptions::default()
        };
        join_local_routers(&mut with_config);
        assert_eq!(with_config.listen, ["tcp/127.0.0.1:0#iface=lo"]);
    }

    #[test]
    fn only_loopback_and_unix_sockets_are_local() {
        for local in [
            "tcp/127.0.0.1:7447",
            "tcp/127.3.2.1:7447",
            "udp/localhost:7447",
            "tcp/[::1]:7447",
            "tcp/127.0.0.1:7447#iface=lo",
            "unixsock-stream/tmp/skyhaul.sock",
        ] {
            assert!(is_local_endpoint(local), "{local}");
        }
        for open in [
            "tcp/0.0.0.0:7447",
            "tcp/192.168.1.20:7447",
            "tcp/[::]:7447",
            "tcp/example.org:7447",
            "7447",
        ] {
            assert!(!is_local_endpoint(open), "{open}");
        }
    }

    #[test]
    fn listening_beyond_loopback_needs_tls_or_insecure() {
        let listen = |e: &str, insecure: bool| BusOptions {
            listen: vec![DEFAULT_LISTEN.into(), e.into()],
            insecure,
            ..BusOptions::default()
        };
        let refused = check_listen(&listen("tcp/0.0.0.0:7447", false)).unwrap_err();
        assert!(
            refused.to_string().contains("tcp/0.0.0.0:7447")
                && refused.to_string().contains("--insecure"),
            "{refused}"
        );
        assert!(check_listen(&listen("tcp/0.0.0.0:7447", true)).is_ok());
        assert!(check_listen(&listen("tls/0.0.0.0:7447", false)).is_ok());
        assert!(check_listen(&listen("quic/10.0.0.2:7447", false)).is_ok());
        assert!(check_listen(&BusOptions::default()).is_ok());
    }
}
