//! Writing a session to MCAP: zstd chunks, one JSON channel per topic, the session's description
//! in a metadata record, a learned model as an attachment. The file is flushed (the open chunk
//! closed and written) at least once per second of wall time, so a process killed outright leaves
//! everything up to the last flush readable; dropping the recorder (panics included) finishes it.

use super::loss::{close_at, Durable, LossLog, RecordingLoss, LOST_FROM_EPISODE};
use super::messages::EpisodeEventMsg;
use super::schema::{self, Topic, ALL_TOPICS, FORMAT_VERSION, SELECTED_PLANNER, SESSION_METADATA};
use super::split::{piece_path, SplitPolicy};
use super::stream::{Message, MessageStream};
use crate::episode::{EpisodeRunner, EpisodeSummary, StepReport};
use crate::scenario::Scenario;
use crate::sim::state::TeamState;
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

impl RecordError {
    /// What the system said, without the path (a loss names its file itself).
    pub fn cause(&self) -> String {
        match self {
            RecordError::Io { source, .. } => source.to_string(),
            RecordError::Mcap {
                source: mcap::McapError::Io(e),
                ..
            } => e.to_string(),
            RecordError::Mcap { source, .. } => source.to_string(),
        }
    }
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
    /// A write failed: nothing is written until an episode's start opens a new piece.
    lost: bool,
    /// What the disk lost, shared with the [`Recorder`].
    losses: LossLog,
    /// Where the current piece is complete on disk (what a failed write cuts it back to).
    durable: Durable,
    /// Log time of the last message handed to the writer.
    last_log_ns: u64,
    /// The episode being written.
    episode: u64,
    /// Every attachment so far (models), for the pieces after the first.
    attachments: Vec<(String, String, Vec<u8>)>,
    channels: HashMap<&'static str, u16>,
    sequence: u32,
    /// The messages of each event, and the log time.
    stream: MessageStream,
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
            lost: false,
            losses: Default::default(),
            durable: Durable::default(),
            last_log_ns: 0,
            episode: 0,
            attachments: Vec::new(),
            channels: HashMap::new(),
            sequence: 0,
            stream: MessageStream::new(scenario),
        };
        recorder.open_piece(0, None)?;
        Ok(recorder)
    }

    /// Opens `self.path` as piece `index`: header, schemas, channels, the session metadata
    /// (with the piece number and `planner`, the planner flying, when split or resumed after a
    /// loss), and the attachments so far; once all that is on disk, deletes the pieces `keep`
    /// no longer keeps.
    fn open_piece(&mut self, index: usize, planner: Option<&str>) -> Result<(), RecordError> {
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
        if self.lost {
            let from = self
                .losses
                .lock()
                .ok()
                .and_then(|l| l.last().map(|l| l.from_episode));
            if let Some(episode) = from {
                metadata.insert(LOST_FROM_EPISODE.into(), episode.to_string());
            }
        }
        if self.split.splits() || index > 0 {
            metadata.insert("piece".into(), index.to_string());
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
        self.durable = Durable::default();
        // Every later piece carries the models the session has so far, for `replay --replan`.
        for (name, media, data) in self.attachments.clone() {
            self.write_attachment(&name, &media, &data)?;
        }
        // The header, schemas, channels and metadata are on disk before the first step.
        self.flush()?;
        self.steps_before_piece = self.stream.clock().steps_before_episode();
        if let Ok(mut pieces) = self.pieces.lock() {
            pieces.push(path);
            if let Some(keep) = self.split.keep {
                while pieces.len() > keep {
                    let old = pieces.remove(0);
                    // A piece already moved away (copied off and deleted) is no error; one
                    // that cannot be deleted stays listed (and on disk), and recording goes on.
                    if std::fs::remove_file(&old)
                        .is_err_and(|e| e.kind() != std::io::ErrorKind::NotFound)
                    {
                        pieces.insert(0, old);
                        break;
                    }
                }
            }
        }
        Ok(())
    }

    /// A write failed (a full disk, an I/O error): the piece is cut back to its last complete
    /// chunk and closed there, the loss is noted, and nothing more is written until an
    /// episode's start can open a new piece. The flight goes on.
    fn stop_piece(&mut self, error: RecordError) {
        let reason = error.cause();
        // The failed writer may still try to finish; what it writes is cut below.
        drop(self.writer.take());
        let from_s = self.durable.log_ns as f64 * 1e-9;
        let note = [
            ("reason", reason.clone()),
            ("kept_until_s", format!("{from_s:.3}")),
            ("episode", self.episode.to_string()),
        ];
        close_at(&self.path, self.durable, &note);
        self.lose(self.path.clone(), reason, from_s);
    }

    /// Notes a loss that begins at `from_s` in `file`: nothing more is written until an
    /// episode's start can open a new piece.
    fn lose(&mut self, file: PathBuf, reason: String, from_s: f64) {
        self.lost = true;
        self.split_due = false;
        if let Ok(mut losses) = self.losses.lock() {
            losses.push(RecordingLoss {
                file,
                reason,
                from_s,
                from_episode: self.episode,
                resumed_in: None,
                to_s: None,
                to_episode: None,
            });
        }
    }

    /// At an episode's start: opens the next piece where one is due (a split, or a loss to
    /// resume after). A piece that cannot be opened is removed and tried again at the next
    /// episode.
    fn open_next_piece(&mut self, planner: Option<&str>) {
        if !self.split_due && !self.lost {
            return;
        }
        let tried = piece_path(&self.base_path, self.piece + 1);
        let previous = std::mem::replace(&mut self.path, tried.clone());
        match self.open_piece(self.piece + 1, planner) {
            Ok(()) => {
                self.piece += 1;
                self.split_due = false;
                if std::mem::take(&mut self.lost) {
                    let to_s = self.stream.clock().at(0) as f64 * 1e-9;
                    if let Some(loss) = self.losses.lock().ok().as_mut().and_then(|l| l.last_mut())
                    {
                        loss.resumed_in = Some(tried);
                        loss.to_s = Some(to_s);
                        loss.to_episode = Some(self.episode);
                    }
                }
            }
            Err(e) => {
                drop(self.writer.take());
                let _ = std::fs::remove_file(&tried);
                self.path = previous;
                if !self.lost {
                    // The split's new piece is the first write that failed.
                    let now_s = self.stream.clock().at(0) as f64 * 1e-9;
                    self.lose(tried, e.cause(), now_s);
                }
            }
        }
    }

    /// At an episode's end: closes the piece if it has reached a limit of the split policy
    /// (the next episode's start opens the next one); an unsplit recording has no limits.
    fn split_if_due(&mut self) -> Result<(), RecordError> {
        if self.writer.is_none() {
            return Ok(());
        }
        let span_s = (self.stream.clock().steps_before_episode() - self.steps_before_piece) as f64
            * self.stream.clock().control_dt_ns() as f64
            * 1e-9;
        let by_time = self.split.every_s.is_some_and(|s| span_s >= s);
        let by_size = self
            .split
            .every_bytes
            .is_some_and(|b| std::fs::metadata(&self.path).is_ok_and(|m| m.len() >= b));
        if by_time || by_size {
            self.finish_in_place()?;
            self.split_due = true;
            release_freed_memory();
        }
        Ok(())
    }

    fn write_all(&mut self, messages: Vec<Message>) -> Result<(), RecordError> {
        for m in messages {
            self.write_raw(m.topic, m.log_time_ns, m.data)?;
        }
        Ok(())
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
        self.last_log_ns = log_time_ns;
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
        result.map_err(|e| self.mcap_err(e))?;
        // Everything handed over so far is in the file: a later failure cuts back to here.
        let len = std::fs::metadata(&self.path).map_err(|source| RecordError::Io {
            path: self.path.display().to_string(),
            source,
        })?;
        self.durable = Durable {
            len: len.len(),
            log_ns: self.last_log_ns,
        };
        Ok(())
    }

    /// Records the start of an episode.
    fn episode_start(
        &mut self,
        msg: &EpisodeEventMsg,
        state: &TeamState,
        planner: Option<&str>,
    ) -> Result<(), RecordError> {
        self.episode = msg.episode;
        self.open_next_piece(planner);
        let messages = self.stream.episode_start(msg, state);
        self.write_all(messages)
    }

    /// Records one control step: its inputs, action, diagnostics, state, reward, metrics, scene.
    /// `sources[i]` says where `r.inputs[i]` came from (keyboard, script, remote).
    fn step(
        &mut self,
        episode: u64,
        r: &StepReport,
        sources: &[String],
    ) -> Result<(), RecordError> {
        let messages = self.stream.step(episode, r, sources);
        self.write_all(messages)
    }

    /// Records the end of an episode with its summary.
    fn episode_end(&mut self, summary: &EpisodeSummary) -> Result<(), RecordError> {
        let messages = self.stream.episode_end(summary);
        self.write_all(messages)?;
        self.flush()?;
        self.split_if_due()
    }

    /// Stores a file (a learned model's weights) as an attachment.
    fn attach(&mut self, name: &str, media_type: &str, data: &[u8]) -> Result<(), RecordError> {
        // Kept for the pieces to come (a split, a resumption): a later attachment of the same
        // name replaces the earlier one (as replay reads it).
        self.attachments.retain(|(n, _, _)| n != name);
        self.attachments
            .push((name.to_string(), media_type.to_string(), data.to_vec()));
        self.write_attachment(name, media_type, data)
    }

    fn write_attachment(
        &mut self,
        name: &str,
        media_type: &str,
        data: &[u8],
    ) -> Result<(), RecordError> {
        let t = self.stream.clock().now_ns();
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
}

/// Hands the memory a closed piece's writer freed (its chunk buffers, compressor, indexes)
/// back to the system, so a session that runs for days holds what it uses, not its high-water
/// mark (glibc keeps freed memory in its arenas otherwise).
fn release_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only returns free heap pages to the kernel; it touches no live memory.
    unsafe {
        libc::malloc_trim(0);
    }
}

impl Drop for Encoder {
    fn drop(&mut self) {
        let _ = self.finish_in_place();
    }
}

/// What a finished recording wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Recorded {
    /// The files, oldest first: the recording, or the pieces kept.
    pub files: Vec<PathBuf>,
    /// The spans a failing disk lost (empty: none).
    pub losses: Vec<RecordingLoss>,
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
/// own thread encodes, compresses and writes the messages, so recording costs the flight little.
/// A write that fails (a full disk) closes the piece at its last complete chunk and the
/// recording resumes in a new piece when it can ([`Recorder::losses`]); dropping the recorder
/// (a panic, an early return) still finishes the file.
pub struct Recorder {
    events: Option<std::sync::mpsc::SyncSender<Vec<Event>>>,
    handle: Option<std::thread::JoinHandle<Result<(), RecordError>>>,
    /// The files written so far (one, or the pieces of a split recording still kept).
    pieces: std::sync::Arc<std::sync::Mutex<Vec<PathBuf>>>,
    /// The spans a failing disk lost (the flight goes on; see [`RecordingLoss`]).
    losses: LossLog,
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
        let losses = encoder.losses.clone();
        let first = encoder.path.clone();
        // Bounded: where the disk cannot keep up with a flight flat out, the flight waits for
        // it (up to 64 batches of 32 steps ahead) instead of the queue growing without end.
        let (events, queue) = std::sync::mpsc::sync_channel::<Vec<Event>>(64);
        let handle = std::thread::Builder::new()
            .name("skyhaul-recorder".into())
            .spawn(move || {
                loop {
                    // Idle (a paused session): flush once a second all the same.
                    let batch = match queue.recv_timeout(Duration::from_secs(1)) {
                        Ok(batch) => batch,
                        Err(std::sync::mpsc::RecvTimeoutError::Timeout) => vec![Event::Flush],
                        Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
                    };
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
                        // A full disk or an I/O error loses a span, not the session.
                        if let Err(e) = done {
                            encoder.stop_piece(e);
                        }
                    }
                }
                if let Err(e) = encoder.finish_in_place() {
                    encoder.stop_piece(e);
                }
                Ok(())
            })
            .map_err(|source| RecordError::Io {
                path: path.display().to_string(),
                source,
            })?;
        Ok(Recorder {
            events: Some(events),
            handle: Some(handle),
            pieces,
            losses,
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

    /// What a failing disk has lost so far, oldest first (empty: nothing).
    pub fn losses(&self) -> Vec<RecordingLoss> {
        self.losses.lock().map(|l| l.clone()).unwrap_or_default()
    }

    fn stopped(&self, why: String) -> RecordError {
        RecordError::Io {
            path: self.path.display().to_string(),
            source: std::io::Error::other(why),
        }
    }

    /// Queues an event; hands the queue over when it is long, 0.1 s old, or `now`.
    fn push(&mut self, event: Event, now: bool) -> Result<(), RecordError> {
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
    /// recording, or the pieces kept, oldest first) and what a failing disk lost.
    pub fn finish(mut self) -> Result<Recorded, RecordError> {
        self.finish_in_place()?;
        Ok(Recorded {
            files: self.pieces(),
            losses: self.losses(),
        })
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
