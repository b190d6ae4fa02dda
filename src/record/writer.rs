//! Writing a session to MCAP: zstd chunks, one JSON channel per topic, the session's description
//! in a metadata record, a learned model as an attachment. The file is flushed (the open chunk
//! closed and written) at least once per second of wall time, so a process killed outright leaves
//! everything up to the last flush readable; dropping the recorder (panics included) finishes it.

use super::messages::{
    ActionMsg, ControllerMsg, EpisodeEventMsg, InputMsg, MetricsMsg, RewardMsg, StateMsg, F32,
};
use super::scene::{scene_messages, SceneGeometry};
use super::schema::{self, Topic, ALL_TOPICS, FORMAT_VERSION, SELECTED_PLANNER, SESSION_METADATA};
use crate::episode::{EpisodeRunner, EpisodeSummary, StepReport};
use crate::scenario::Scenario;
use crate::sim::state::TeamState;
use rapier3d::glamx::Vec3;
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime};

/// An error while writing a recording.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file could not be created or written.
    #[error("{path}: {source}")]
    Io {
        /// The recording's path.
        path: String,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The MCAP writer failed.
    #[error("{path}: MCAP: {source}")]
    Mcap {
        /// The recording's path.
        path: String,
        /// The underlying error.
        source: mcap::McapError,
    },
}

/// What a session is: stored in the `skyhaul.session` metadata record.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionInfo {
    /// The scenario, as TOML (what replay rebuilds the world from).
    pub scenario_toml: String,
    /// The scenario's name.
    pub scenario_name: String,
    /// Base seed: episode k uses base + k.
    pub base_seed: u64,
    /// Episodes planned (0 when open-ended, as in the UI).
    pub episodes: u64,
    /// The controller mode the session starts in (`pid`, `teleop`, ...).
    pub controller: String,
    /// The command line that started the session.
    pub command_line: String,
}

impl SessionInfo {
    /// The metadata record's key/value pairs.
    pub fn to_metadata(&self) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        m.insert("format_version".into(), FORMAT_VERSION.to_string());
        m.insert("skyhaul_version".into(), crate::VERSION.to_string());
        m.insert(
            "simulation_version".into(),
            crate::sim::SIMULATION_VERSION.to_string(),
        );
        m.insert("scenario_name".into(), self.scenario_name.clone());
        m.insert("scenario_toml".into(), self.scenario_toml.clone());
        m.insert("base_seed".into(), self.base_seed.to_string());
        m.insert("episodes".into(), self.episodes.to_string());
        m.insert("controller".into(), self.controller.clone());
        m.insert("command_line".into(), self.command_line.clone());
        m.insert(
            "log_time".into(),
            "simulated time since the session start, ns (epoch 0)".into(),
        );
        m
    }
}

/// The default recording path: `recordings/<UTC time>-<scenario>-<seed>.mcap`.
pub fn default_recording_path(dir: &Path, scenario: &str, seed: u64) -> PathBuf {
    let stamp = humantime::format_rfc3339_seconds(SystemTime::now())
        .to_string()
        .replace(['-', ':'], "");
    let safe: String = scenario
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    dir.join(format!("{stamp}-{safe}-{seed}.mcap"))
}

/// When a session's recording goes on in a new file (`--record-split-s`, `--record-split-mb`,
/// `--record-keep`). A split comes at the first episode boundary after a limit, so every piece
/// holds whole episodes and replays alone: each has the session's metadata (with its `piece`
/// number and the planner flying at its start) and every model attached so far.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SplitPolicy {
    /// A new piece after this much simulated time in the current one, s (the time its messages
    /// are logged at, as rosbag2's `--max-bag-duration`: a session at 16x splits 16x as often).
    pub every_s: Option<f64>,
    /// A new piece once the current one holds this many bytes.
    pub every_bytes: Option<u64>,
    /// Keep only the newest N pieces: older ones are deleted as new ones start.
    pub keep: Option<usize>,
}

impl SplitPolicy {
    /// Whether the recording is split at all (else it is one file, named as given).
    pub fn splits(&self) -> bool {
        self.every_s.is_some() || self.every_bytes.is_some()
    }

    /// The policy of the command-line flags (`0` turns a limit off), checked.
    pub fn from_flags(
        every_s: Option<f64>,
        every_mb: Option<f64>,
        keep: Option<usize>,
    ) -> Result<SplitPolicy, String> {
        let positive = |v: Option<f64>, flag: &str| match v {
            Some(x) if !x.is_finite() || x < 0.0 => {
                Err(format!("{flag} must be a non-negative number, got {x}"))
            }
            Some(0.0) => Ok(None),
            other => Ok(other),
        };
        let policy = SplitPolicy {
            every_s: positive(every_s, "--record-split-s")?,
            every_bytes: positive(every_mb, "--record-split-mb")?
                .map(|mb| (mb * 1e6).round().max(1.0) as u64),
            keep,
        };
        match keep {
            Some(0) => Err("--record-keep must keep at least 1 piece".into()),
            Some(_) if !policy.splits() => {
                Err("--record-keep needs --record-split-s or --record-split-mb".into())
            }
            _ => Ok(policy),
        }
    }
}

/// The file of piece `index` of a split recording named `path`: `run.mcap` → `run-003.mcap`.
pub fn piece_path(path: &Path, index: usize) -> PathBuf {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().into_owned())
        .unwrap_or_else(|| "mcap".into());
    path.with_file_name(format!("{stem}-{index:03}.{ext}"))
}

/// How the end of a session names what it recorded: the file, or the pieces kept.
pub fn recorded_files_label(files: &[PathBuf]) -> String {
    match files {
        [] => "nothing".into(),
        [one] => one.display().to_string(),
        [first, .., last] => format!(
            "{} pieces, {} … {}",
            files.len(),
            first.display(),
            last.display()
        ),
    }
}

/// Encodes a session's messages and writes them to the MCAP file. Runs in the recorder's own
/// thread (see [`Recorder`]); flushes at least once a second.
struct Encoder {
    writer: Option<mcap::Writer<BufWriter<File>>>,
    last_flush: Instant,
    /// The file being written (the current piece of a split recording).
    path: PathBuf,
    /// What every piece's header repeats: the session, and when to split.
    info: SessionInfo,
    split: SplitPolicy,
    /// The name the recording was given (pieces are named after it).
    base_path: PathBuf,
    /// The pieces written so far, oldest first (deleted ones left out); shared with the
    /// [`Recorder`], which reports them.
    pieces: std::sync::Arc<std::sync::Mutex<Vec<PathBuf>>>,
    piece: usize,
    /// Control steps before the current piece's first.
    steps_before_piece: u64,
    /// The current piece is closed; the next episode opens the next one.
    split_due: bool,
    /// Every attachment so far (models), for the pieces after the first (only when splitting).
    attachments: Vec<(String, String, Vec<u8>)>,
    channels: HashMap<&'static str, u16>,
    sequence: u32,
    control_dt_ns: u64,
    /// Control steps flown in earlier episodes: log time runs on across episodes.
    steps_before_episode: u64,
    steps_in_episode: u64,
    /// The current episode's seed (for its team events).
    episode_seed: u64,
    geometry: SceneGeometry,
}

impl Encoder {
    /// Creates the file (and its folder), writes the header, channels and session metadata.
    /// When `split` splits, the file is `path`'s piece 0 (`piece_path`).
    fn create(
        path: &Path,
        scenario: &Scenario,
        info: &SessionInfo,
        split: SplitPolicy,
    ) -> Result<Encoder, RecordError> {
        let geometry = SceneGeometry::of(scenario);
        let first = if split.splits() {
            piece_path(path, 0)
        } else {
            path.to_path_buf()
        };
        let mut recorder = Encoder {
            writer: None,
            last_flush: Instant::now(),
            path: first,
            info: info.clone(),
            split,
            base_path: path.to_path_buf(),
            pieces: Default::default(),
            piece: 0,
            steps_before_piece: 0,
            split_due: false,
            attachments: Vec::new(),
            channels: HashMap::new(),
            sequence: 0,
            control_dt_ns: (scenario.world.control_dt_s as f64 * 1e9).round() as u64,
            steps_before_episode: 0,
            episode_seed: 0,
            steps_in_episode: 0,
            geometry,
        };
        recorder.open_piece(None)?;
        Ok(recorder)
    }

    /// Opens `self.path`: header, schemas, channels, the session metadata (with the piece
    /// number and `planner`, the planner flying, when split), and the attachments so far;
    /// deletes the pieces `keep` no longer keeps.
    fn open_piece(&mut self, planner: Option<&str>) -> Result<(), RecordError> {
        let path = self.path.clone();
        let p = path.display().to_string();
        let io = |source| RecordError::Io {
            path: p.clone(),
            source,
        };
        let mc = |source| RecordError::Mcap {
            path: p.clone(),
            source,
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let file = File::create(&path).map_err(io)?;
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            // Level 1: measured as small as the default (3) on our messages, and faster.
            .compression_level(1)
            // zstd's own workers did not help (the writer thread already runs beside the flight).
            .compression_threads(0)
            .chunk_size(Some(256 * 1024))
            .profile("")
            .library(format!("skyhaul {}", crate::VERSION))
            .create(BufWriter::new(file))
            .map_err(mc)?;
        self.channels.clear();
        for topic in ALL_TOPICS {
            let (schema_encoding, schema_data, message_encoding) = topic.channel_schema();
            let schema_id = writer
                .add_schema(topic.schema_name, schema_encoding, &schema_data)
                .map_err(mc)?;
            let id = writer
                .add_channel(schema_id, topic.name, message_encoding, &BTreeMap::new())
                .map_err(mc)?;
            self.channels.insert(topic.name, id);
        }
        let mut metadata = self.info.to_metadata();
        if self.split.splits() {
            metadata.insert("piece".into(), self.piece.to_string());
            if let Some(name) = planner {
                metadata.insert(SELECTED_PLANNER.into(), name.to_string());
            }
        }
        writer
            .write_metadata(&mcap::records::Metadata {
                name: SESSION_METADATA.into(),
                metadata,
            })
            .map_err(mc)?;
        self.writer = Some(writer);
        self.steps_before_piece = self.steps_before_episode;
        // Every later piece carries the models the session has so far, for `replay --replan`.
        for (name, media, data) in std::mem::take(&mut self.attachments) {
            self.attach(&name, &media, &data)?;
        }
        if let Ok(mut pieces) = self.pieces.lock() {
            pieces.push(path);
            if let Some(keep) = self.split.keep {
                while pieces.len() > keep {
                    let old = pieces.remove(0);
                    // A piece already moved away (copied off and deleted) is no error.
                    match std::fs::remove_file(&old) {
                        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                            return Err(RecordError::Io {
                                path: old.display().to_string(),
                                source: e,
                            })
                        }
                        _ => {}
                    }
                }
            }
        }
        // The header, schemas, channels and metadata are on disk before the first step.
        self.flush()
    }

    /// At an episode's end: closes the piece if it has reached a limit of the split policy
    /// (the next episode's start opens the next one); an unsplit recording has no limits.
    fn split_if_due(&mut self) -> Result<(), RecordError> {
        let span_s = (self.steps_before_episode - self.steps_before_piece) as f64
            * self.control_dt_ns as f64
            * 1e-9;
        let by_time = self.split.every_s.is_some_and(|s| span_s >= s);
        let by_size = self
            .split
            .every_bytes
            .is_some_and(|b| std::fs::metadata(&self.path).is_ok_and(|m| m.len() >= b));
        if by_time || by_size {
            self.finish_in_place()?;
            self.split_due = true;
        }
        Ok(())
    }

    fn log_time_ns(&self, steps_into_episode: u64) -> u64 {
        (self.steps_before_episode + steps_into_episode) * self.control_dt_ns
    }

    fn write_json<T: Serialize>(
        &mut self,
        topic: Topic,
        log_time_ns: u64,
        message: &T,
    ) -> Result<(), RecordError> {
        let data = serde_json::to_vec(message).expect("messages serialize");
        self.write_raw(topic, log_time_ns, data)
    }

    fn write_raw(
        &mut self,
        topic: Topic,
        log_time_ns: u64,
        data: Vec<u8>,
    ) -> Result<(), RecordError> {
        let channel_id = self.channels[topic.name];
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        let result = match self.writer.as_mut() {
            Some(w) => w.write_to_known_channel(&header, &data),
            None => return Ok(()),
        };
        result.map_err(|e| self.mcap_err(e))?;
        if self.last_flush.elapsed() >= Duration::from_secs(1) {
            self.flush()?;
        }
        Ok(())
    }

    fn mcap_err(&self, source: mcap::McapError) -> RecordError {
        RecordError::Mcap {
            path: self.path.display().to_string(),
            source,
        }
    }

    /// Closes the open chunk and writes it to disk.
    fn flush(&mut self) -> Result<(), RecordError> {
        self.last_flush = Instant::now();
        let result = match self.writer.as_mut() {
            Some(w) => w.flush(),
            None => return Ok(()),
        };
        result.map_err(|e| self.mcap_err(e))
    }

    /// Records the start of an episode.
    fn episode_start(
        &mut self,
        msg: &EpisodeEventMsg,
        state: &TeamState,
        planner: Option<&str>,
    ) -> Result<(), RecordError> {
        if self.split_due {
            self.split_due = false;
            self.piece += 1;
            self.path = piece_path(&self.base_path, self.piece);
            self.open_piece(planner)?;
        }
        self.steps_in_episode = 0;
        self.episode_seed = msg.seed;
        let t = self.log_time_ns(0);
        self.write_json(schema::EPISODE, t, msg)?;
        let goal = Vec3::new(msg.goal_m[0].0, msg.goal_m[1].0, msg.goal_m[2].0);
        self.write_scene(t, state, goal)
    }

    /// Records one control step: its inputs, action, diagnostics, state, reward, metrics, scene.
    /// `sources[i]` says where `r.inputs[i]` came from (keyboard, script, remote).
    fn step(
        &mut self,
        episode: u64,
        r: &StepReport,
        sources: &[String],
    ) -> Result<(), RecordError> {
        let start_ns = self.log_time_ns(r.step);
        let end_ns = self.log_time_ns(r.step + 1);
        let start_s = r.start_time_s;
        for (i, input) in r.inputs.iter().enumerate() {
            let source = sources
                .get(i)
                .cloned()
                .unwrap_or_else(|| "operator".to_string());
            let msg = InputMsg {
                episode,
                step: r.step,
                time_s: start_s,
                input: input.clone(),
                source,
            };
            self.write_json(schema::INPUT, start_ns, &msg)?;
        }
        self.write_json(schema::ACTION, start_ns, &ActionMsg::of_report(episode, r))?;
        if !r.diagnostics.is_null() {
            let msg = ControllerMsg {
                episode,
                step: r.step,
                time_s: start_s,
                controller: r.controller.clone(),
                diagnostics: r.diagnostics.clone(),
            };
            self.write_json(schema::CONTROLLER, start_ns, &msg)?;
        }
        self.write_json(
            schema::STATE,
            end_ns,
            &StateMsg::new(episode, r.step, r.time_s, &r.state),
        )?;
        self.write_json(schema::REWARD, end_ns, &RewardMsg::new(episode, r))?;
        self.write_json(schema::METRICS, end_ns, &MetricsMsg::new(episode, r))?;
        self.write_scene(end_ns, &r.state, r.goal_m)?;
        for e in &r.events {
            let msg = EpisodeEventMsg::of_team_event(episode, self.episode_seed, r, e);
            self.write_json(schema::EPISODE, end_ns, &msg)?;
        }
        self.steps_in_episode = r.step + 1;
        Ok(())
    }

    /// Records the end of an episode with its summary.
    fn episode_end(&mut self, summary: &EpisodeSummary) -> Result<(), RecordError> {
        let msg = EpisodeEventMsg {
            event: "end".into(),
            episode: summary.episode,
            seed: summary.seed,
            time_s: summary.sim_time_s,
            goal_m: summary.goal_m.map(F32),
            controller: summary.controller.clone(),
            params: None,
            summary: Some(summary.clone()),
            team: None,
        };
        let t = self.log_time_ns(self.steps_in_episode);
        self.write_json(schema::EPISODE, t, &msg)?;
        self.steps_before_episode += self.steps_in_episode;
        self.steps_in_episode = 0;
        self.flush()?;
        self.split_if_due()
    }

    /// Stores a file (a learned model's weights) as an attachment.
    fn attach(&mut self, name: &str, media_type: &str, data: &[u8]) -> Result<(), RecordError> {
        if self.split.splits() {
            // A later attachment of the same name replaces the earlier one (as replay reads it).
            self.attachments.retain(|(n, _, _)| n != name);
            self.attachments
                .push((name.to_string(), media_type.to_string(), data.to_vec()));
        }
        let t = self.log_time_ns(self.steps_in_episode);
        let attachment = mcap::Attachment {
            log_time: t,
            create_time: t,
            name: name.to_string(),
            media_type: media_type.to_string(),
            data: std::borrow::Cow::Borrowed(data),
        };
        let result = match self.writer.as_mut() {
            Some(w) => w.attach(&attachment),
            None => return Ok(()),
        };
        result.map_err(|e| self.mcap_err(e))
    }

    fn finish_in_place(&mut self) -> Result<(), RecordError> {
        if let Some(mut w) = self.writer.take() {
            w.finish().map_err(|e| self.mcap_err(e))?;
            let mut inner = w.into_inner();
            std::io::Write::flush(&mut inner).map_err(|source| RecordError::Io {
                path: self.path.display().to_string(),
                source,
            })?;
        }
        Ok(())
    }

    /// Foxglove transforms (`/tf`), scene (`/scene`) and cloud (`/points`) of a state.
    fn write_scene(
        &mut self,
        log_time_ns: u64,
        state: &TeamState,
        goal_m: Vec3,
    ) -> Result<(), RecordError> {
        // Bodies follow their /tf frames, so their shapes are re-sent only once a second (and at
        // an episode's start); cables and goal change every step.
        let full = self.steps_in_episode.is_multiple_of(20);
        let [tf, scene, points] = scene_messages(&self.geometry, log_time_ns, state, goal_m, full);
        self.write_raw(schema::TF, log_time_ns, tf)?;
        self.write_raw(schema::SCENE, log_time_ns, scene)?;
        self.write_raw(schema::POINTS, log_time_ns, points)
    }
}

impl Drop for Encoder {
    fn drop(&mut self) {
        let _ = self.finish_in_place();
    }
}

/// What the recorder's thread is asked to do.
enum Event {
    EpisodeStart(Box<(EpisodeEventMsg, TeamState, Option<String>)>),
    Step(u64, Box<StepReport>, Vec<String>),
    EpisodeEnd(Box<EpisodeSummary>),
    Attach(String, String, Vec<u8>),
    Flush,
}

/// Writes one session to an MCAP file. The flight only hands each step over: the recorder's
/// own thread encodes, compresses and writes the messages, so recording costs the flight little. A write error is reported by the next call, and by [`Recorder::finish`];
/// dropping the recorder (a panic, an early return) still finishes the file.
pub struct Recorder {
    events: Option<std::sync::mpsc::Sender<Vec<Event>>>,
    handle: Option<std::thread::JoinHandle<Result<(), RecordError>>>,
    failed: std::sync::Arc<std::sync::Mutex<Option<String>>>,
    /// The files written so far (one, or the pieces of a split recording still kept).
    pieces: std::sync::Arc<std::sync::Mutex<Vec<PathBuf>>>,
    /// Events not yet handed over (one wake-up of the thread per batch), and when the last went.
    pending: Vec<Event>,
    pending_since: Instant,
    path: PathBuf,
}

impl Recorder {
    /// Creates the file (and its folder), writes the header, channels and session metadata.
    pub fn create(
        path: &Path,
        scenario: &Scenario,
        info: &SessionInfo,
    ) -> Result<Recorder, RecordError> {
        Recorder::create_split(path, scenario, info, SplitPolicy::default())
    }

    /// As [`Recorder::create`], going on in a new piece (`piece_path`) at the first episode
    /// boundary after each limit of `split`.
    pub fn create_split(
        path: &Path,
        scenario: &Scenario,
        info: &SessionInfo,
        split: SplitPolicy,
    ) -> Result<Recorder, RecordError> {
        let mut encoder = Encoder::create(path, scenario, info, split)?;
        let pieces = encoder.pieces.clone();
        let first = encoder.path.clone();
        let (events, queue) = std::sync::mpsc::channel::<Vec<Event>>();
        let failed = std::sync::Arc::new(std::sync::Mutex::new(None::<String>));
        let report = failed.clone();
        let handle = std::thread::Builder::new()
            .name("skyhaul-recorder".into())
            .spawn(move || {
                let mut result = Ok(());
                loop {
                    // Idle (a paused session): flush once a second all the same.
                    let batch = match queue.recv_timeout(Duration::from_secs(1)) {
                        Ok(batch) => batch,
                        Err(std::sync::mpsc::RecvTimeoutError::Timeout) => vec![Event::Flush],
                        Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
                    };
                    if result.is_err() {
                        continue;
                    }
                    for event in batch {
                        let done = match event {
                            Event::EpisodeStart(start) => {
                                encoder.episode_start(&start.0, &start.1, start.2.as_deref())
                            }
                            Event::Step(episode, r, sources) => encoder.step(episode, &r, &sources),
                            Event::EpisodeEnd(summary) => encoder.episode_end(&summary),
                            Event::Attach(name, media, data) => {
                                encoder.attach(&name, &media, &data)
                            }
                            Event::Flush => encoder.flush(),
                        };
                        if let Err(e) = done {
                            if let Ok(mut f) = report.lock() {
                                *f = Some(e.to_string());
                            }
                            result = Err(e);
                            break;
                        }
                    }
                }
                result?;
                encoder.finish_in_place()
            })
            .map_err(|source| RecordError::Io {
                path: path.display().to_string(),
                source,
            })?;
        Ok(Recorder {
            events: Some(events),
            handle: Some(handle),
            failed,
            pieces,
            pending: Vec::new(),
            pending_since: Instant::now(),
            path: first,
        })
    }

    /// The (first) file written: the recording, or piece 0 of a split one.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The files written so far, oldest first: the recording, or the pieces still kept.
    pub fn pieces(&self) -> Vec<PathBuf> {
        self.pieces.lock().map(|p| p.clone()).unwrap_or_default()
    }

    fn stopped(&self, why: String) -> RecordError {
        RecordError::Io {
            path: self.path.display().to_string(),
            source: std::io::Error::other(why),
        }
    }

    /// Queues an event; hands the queue over when it is long, 0.1 s old, or `now`.
    fn push(&mut self, event: Event, now: bool) -> Result<(), RecordError> {
        let failed = self.failed.lock().ok().and_then(|f| f.clone());
        if let Some(why) = failed {
            return Err(self.stopped(why));
        }
        self.pending.push(event);
        if now
            || self.pending.len() >= 32
            || self.pending_since.elapsed() >= Duration::from_millis(100)
        {
            self.pending_since = Instant::now();
            let batch = std::mem::take(&mut self.pending);
            let sent = self.events.as_ref().map(|e| e.send(batch));
            if let Some(Err(_)) = sent {
                return Err(self.stopped("the recorder's thread stopped".into()));
            }
        }
        Ok(())
    }

    /// Asks for everything so far to be written to disk (it is at least once a second anyway).
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.push(Event::Flush, true)
    }

    /// Records the start of `runner`'s episode, flown by `controller`.
    pub fn episode_start(
        &mut self,
        runner: &EpisodeRunner,
        controller: &str,
    ) -> Result<(), RecordError> {
        let msg = EpisodeEventMsg::of_runner(runner, controller, None);
        self.episode_started(msg, runner.sim().true_state(), None)
    }

    /// Records an episode's start event, already built (the session publishes the same one),
    /// with the true state it starts from and the planner flying the MPC mode (named in the
    /// header of a piece that starts here).
    pub fn episode_started(
        &mut self,
        event: EpisodeEventMsg,
        state: TeamState,
        planner: Option<&str>,
    ) -> Result<(), RecordError> {
        let planner = planner.map(str::to_string);
        self.push(
            Event::EpisodeStart(Box::new((event, state, planner))),
            false,
        )
    }

    /// Records one control step: its inputs, action, diagnostics, state, reward, metrics, scene.
    /// `sources[i]` says where `r.inputs[i]` came from (keyboard, script, remote).
    pub fn step(
        &mut self,
        episode: u64,
        r: &StepReport,
        sources: &[&str],
    ) -> Result<(), RecordError> {
        let sources = sources.iter().map(|s| s.to_string()).collect();
        self.push(Event::Step(episode, Box::new(r.clone()), sources), false)
    }

    /// Records the end of an episode with its summary (and flushes).
    pub fn episode_end(&mut self, summary: &EpisodeSummary) -> Result<(), RecordError> {
        self.push(Event::EpisodeEnd(Box::new(summary.clone())), true)
    }

    /// Stores a file (a learned model's weights) as an attachment.
    pub fn attach(&mut self, name: &str, media_type: &str, data: &[u8]) -> Result<(), RecordError> {
        let event = Event::Attach(name.into(), media_type.into(), data.to_vec());
        self.push(event, true)
    }

    /// Stores an MPC's model and planner settings (`ModelAttachment::to_bytes`) under `name`
    /// ([`schema::MODEL_ATTACHMENT`] for the model a session starts with, `model-K` for the
    /// K-th learned in it), where `replay --replan` looks for them.
    pub fn attach_model(&mut self, name: &str, attachment: &[u8]) -> Result<(), RecordError> {
        debug_assert!(schema::is_model_attachment(name));
        self.attach(name, "application/json", attachment)
    }

    /// Writes the summary and footer and closes the file; returns the files written (the
    /// recording, or the pieces kept, oldest first).
    pub fn finish(mut self) -> Result<Vec<PathBuf>, RecordError> {
        self.finish_in_place()?;
        Ok(self.pieces())
    }

    fn finish_in_place(&mut self) -> Result<(), RecordError> {
        if let (Some(events), false) = (self.events.as_ref(), self.pending.is_empty()) {
            let _ = events.send(std::mem::take(&mut self.pending));
        }
        drop(self.events.take());
        match self.handle.take().map(|h| h.join()) {
            None => Ok(()),
            Some(Ok(result)) => result,
            Some(Err(_)) => Err(self.stopped("the recorder's thread panicked".into())),
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        // Panics and early returns still leave a finished, readable file.
        let _ = self.finish_in_place();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pieces_are_named_after_the_recording_in_order() {
        let p = Path::new("recordings/run.mcap");
        assert_eq!(piece_path(p, 0), Path::new("recordings/run-000.mcap"));
        assert_eq!(piece_path(p, 12), Path::new("recordings/run-012.mcap"));
        assert_eq!(piece_path(Path::new("x"), 1), Path::new("x-001.mcap"));
    }

    #[test]
    fn split_flags_become_a_policy_and_zero_turns_a_limit_off() {
        let p = SplitPolicy::from_flags(Some(0.0), Some(2.5), Some(3)).unwrap();
        assert_eq!(
            p,
            SplitPolicy {
                every_s: None,
                every_bytes: Some(2_500_000),
                keep: Some(3),
            }
        );
        assert!(!SplitPolicy::from_flags(Some(0.0), None, None)
            .unwrap()
            .splits());
        assert!(SplitPolicy::from_flags(Some(f64::NAN), None, None).is_err());
        assert!(SplitPolicy::from_flags(None, None, Some(2)).is_err());
    }
}
