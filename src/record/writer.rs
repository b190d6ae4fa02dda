//! Writing a session to MCAP: zstd chunks, one JSON channel per topic, the session's description
//! in a metadata record, a learned model as an attachment. The file is flushed (the open chunk
//! closed and written) at least once per second of wall time, so a process killed outright leaves
//! everything up to the last flush readable; dropping the recorder (panics included) finishes it.

use super::messages::{
    ActionMsg, ControllerMsg, EpisodeEventMsg, InputMsg, MetricsMsg, RewardMsg, StateMsg, F32,
};
use super::schema::{self, Topic, ALL_TOPICS, FORMAT_VERSION, SESSION_METADATA};
use crate::episode::{EpisodeRunner, EpisodeSummary, StepReport};
use crate::scenario::Scenario;
use crate::sim::state::{rotation_from_attitude, TeamState};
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

/// Drawing geometry for the Foxglove scene.
#[derive(Debug, Clone)]
struct SceneGeometry {
    drone_radius_m: f32,
    arm_m: f32,
    payload_size_m: [f32; 3],
    cables: crate::sim::CableGeometry,
}

/// Encodes a session's messages and writes them to the MCAP file. Runs in the recorder's own
/// thread (see [`Recorder`]); flushes at least once a second.
struct Encoder {
    writer: Option<mcap::Writer<BufWriter<File>>>,
    last_flush: Instant,
    path: PathBuf,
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
    fn create(
        path: &Path,
        scenario: &Scenario,
        info: &SessionInfo,
    ) -> Result<Encoder, RecordError> {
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
        let file = File::create(path).map_err(io)?;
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
        let mut channels = HashMap::new();
        for topic in ALL_TOPICS {
            let (schema_encoding, schema_data, message_encoding) = topic.channel_schema();
            let schema_id = writer
                .add_schema(topic.schema_name, schema_encoding, &schema_data)
                .map_err(mc)?;
            let id = writer
                .add_channel(schema_id, topic.name, message_encoding, &BTreeMap::new())
                .map_err(mc)?;
            channels.insert(topic.name, id);
        }
        writer
            .write_metadata(&mcap::records::Metadata {
                name: SESSION_METADATA.into(),
                metadata: info.to_metadata(),
            })
            .map_err(mc)?;
        let geometry = SceneGeometry {
            drone_radius_m: scenario.drone.collision_radius_m,
            arm_m: scenario.drone.arm_length_m,
            payload_size_m: scenario.payload.size_m,
            // A validated scenario always has one; without it, cables are not drawn.
            cables: crate::sim::CableGeometry::nominal(scenario).unwrap_or(
                crate::sim::CableGeometry {
                    drone_anchor_m: Vec3::ZERO,
                    payload_anchors_m: Vec::new(),
                    length_m: 0.0,
                },
            ),
        };
        let mut recorder = Encoder {
            writer: Some(writer),
            last_flush: Instant::now(),
            path: path.to_path_buf(),
            channels,
            sequence: 0,
            control_dt_ns: (scenario.world.control_dt_s as f64 * 1e9).round() as u64,
            steps_before_episode: 0,
            episode_seed: 0,
            steps_in_episode: 0,
            geometry,
        };
        // The header, schemas, channels and metadata are on disk before the first step.
        recorder.flush()?;
        Ok(recorder)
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
    ) -> Result<(), RecordError> {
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
        self.flush()
    }

    /// Stores a file (a learned model's weights) as an attachment.
    fn attach(&mut self, name: &str, media_type: &str, data: &[u8]) -> Result<(), RecordError> {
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

    /// Foxglove transforms (`/tf`) and scene (`/scene`) of a state, in protobuf.
    fn write_scene(
        &mut self,
        log_time_ns: u64,
        state: &TeamState,
        goal_m: Vec3,
    ) -> Result<(), RecordError> {
        use foxglove::messages::{
            line_primitive, Color, CubePrimitive, Duration as FgDuration, FrameTransform,
            FrameTransforms, LinePrimitive, Point3, Pose, Quaternion, SceneEntity, SceneUpdate,
            SpherePrimitive, Timestamp, Vector3,
        };
        let stamp = Some(Timestamp::new(
            (log_time_ns / 1_000_000_000) as u32,
            (log_time_ns % 1_000_000_000) as u32,
        ));
        // Display only: f32 precision is plenty.
        let v3 = |v: Vec3| Vector3 {
            x: v.x as f64,
            y: v.y as f64,
            z: v.z as f64,
        };
        let quat = |a: Vec3| {
            let q = rotation_from_attitude(a);
            Quaternion {
                x: q.x as f64,
                y: q.y as f64,
                z: q.z as f64,
                w: q.w as f64,
            }
        };
        let transform = |child: String, position: Vec3, attitude: Vec3| FrameTransform {
            timestamp: stamp,
            parent_frame_id: "world".into(),
            child_frame_id: child,
            translation: Some(v3(position)),
            rotation: Some(quat(attitude)),
        };
        let mut transforms: Vec<FrameTransform> = state
            .drones
            .iter()
            .enumerate()
            .map(|(i, d)| transform(format!("drone{i}"), d.position_m, d.attitude_rad))
            .collect();
        if let Some(p) = &state.payload {
            transforms.push(transform("payload".into(), p.position_m, p.attitude_rad));
        }
        self.write_protobuf(schema::TF, log_time_ns, &FrameTransforms { transforms })?;
        // Bodies follow their /tf frames, so their shapes are re-sent only once a second (and at
        // an episode's start); cables and goal change every step.
        let full = self.steps_in_episode.is_multiple_of(20);

        let g = &self.geometry;
        let color = |r: f64, g: f64, b: f64, a: f64| Some(Color { r, g, b, a });
        let at = |position: Vec3| {
            Some(Pose {
                position: Some(v3(position)),
                orientation: Some(Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    w: 1.0,
                }),
            })
        };
        let size = |x: f32, y: f32, z: f32| Some(v3(Vec3::new(x, y, z)));
        let entity = |id: String, frame: String| SceneEntity {
            timestamp: stamp,
            frame_id: frame,
            id,
            lifetime: Some(FgDuration::new(0, 0)),
            frame_locked: true,
            ..Default::default()
        };
        let mut entities = Vec::new();
        for i in (0..state.drones.len()).filter(|_| full) {
            // The body as a flat box across the rotors, and a sphere for the hub.
            let hub = g.drone_radius_m * 0.5;
            entities.push(SceneEntity {
                cubes: vec![CubePrimitive {
                    pose: at(Vec3::ZERO),
                    size: size(g.arm_m * 2.0, g.arm_m * 2.0, 0.04),
                    color: if i == 0 {
                        color(0.95, 0.55, 0.1, 1.0)
                    } else {
                        color(0.2, 0.6, 0.95, 1.0)
                    },
                }],
                spheres: vec![SpherePrimitive {
                    pose: at(Vec3::ZERO),
                    size: size(hub, hub, hub),
                    color: color(0.9, 0.9, 0.9, 1.0),
                }],
                ..entity(format!("drone{i}"), format!("drone{i}"))
            });
        }
        if state.payload.is_some() {
            if full {
                let [sx, sy, sz] = g.payload_size_m;
                entities.push(SceneEntity {
                    cubes: vec![CubePrimitive {
                        pose: at(Vec3::ZERO),
                        size: size(sx, sy, sz),
                        color: color(0.6, 0.45, 0.3, 1.0),
                    }],
                    ..entity("payload".into(), "payload".into())
                });
            }
            let points = crate::metrics::cable_anchors_world(state, &g.cables)
                .into_iter()
                .flat_map(|(a, b)| [a, b])
                .map(|p| Point3 {
                    x: p.x as f64,
                    y: p.y as f64,
                    z: p.z as f64,
                })
                .collect();
            entities.push(SceneEntity {
                lines: vec![LinePrimitive {
                    r#type: line_primitive::Type::LineList as i32,
                    pose: at(Vec3::ZERO),
                    thickness: 0.02,
                    scale_invariant: false,
                    points,
                    color: color(0.85, 0.85, 0.85, 1.0),
                    colors: vec![],
                    indices: vec![],
                }],
                ..entity("cables".into(), "world".into())
            });
        }
        entities.push(SceneEntity {
            spheres: vec![SpherePrimitive {
                pose: at(goal_m),
                size: size(0.3, 0.3, 0.3),
                color: color(0.2, 0.9, 0.3, 0.6),
            }],
            ..entity("goal".into(), "world".into())
        });
        self.write_protobuf(
            schema::SCENE,
            log_time_ns,
            &SceneUpdate {
                deletions: vec![],
                entities,
            },
        )?;
        self.write_points(log_time_ns, state, goal_m)
    }

    /// The `/points` cloud: x, y, z (f32) and r, g, b, a (u8) per point, in `world`.
    fn write_points(
        &mut self,
        log_time_ns: u64,
        state: &TeamState,
        goal_m: Vec3,
    ) -> Result<(), RecordError> {
        use foxglove::messages::packed_element_field::NumericType;
        use foxglove::messages::{PackedElementField, PointCloud, Timestamp};
        const STRIDE: usize = 16;
        const CABLE_POINTS: usize = 8;
        let mut data = Vec::with_capacity(STRIDE * 64);
        let mut point = |p: Vec3, rgba: [u8; 4]| {
            for v in [p.x, p.y, p.z] {
                data.extend_from_slice(&v.to_le_bytes());
            }
            data.extend_from_slice(&rgba);
        };
        for (i, d) in state.drones.iter().enumerate() {
            let leader = i == 0;
            point(
                d.position_m,
                if leader {
                    [242, 140, 26, 255]
                } else {
                    [51, 153, 242, 255]
                },
            );
        }
        if let Some(p) = &state.payload {
            point(p.position_m, [153, 115, 77, 255]);
            for (a, b) in crate::metrics::cable_anchors_world(state, &self.geometry.cables) {
                for k in 1..CABLE_POINTS {
                    let t = k as f32 / CABLE_POINTS as f32;
                    point(a + (b - a) * t, [217, 217, 217, 255]);
                }
            }
        }
        point(goal_m, [51, 230, 77, 255]);
        let field = |name: &str, offset: u32, kind: NumericType| PackedElementField {
            name: name.into(),
            offset,
            r#type: kind as i32,
        };
        let cloud = PointCloud {
            timestamp: Some(Timestamp::new(
                (log_time_ns / 1_000_000_000) as u32,
                (log_time_ns % 1_000_000_000) as u32,
            )),
            frame_id: "world".into(),
            pose: None,
            point_stride: STRIDE as u32,
            fields: vec![
                field("x", 0, NumericType::Float32),
                field("y", 4, NumericType::Float32),
                field("z", 8, NumericType::Float32),
                field("red", 12, NumericType::Uint8),
                field("green", 13, NumericType::Uint8),
                field("blue", 14, NumericType::Uint8),
                field("alpha", 15, NumericType::Uint8),
            ],
            data: foxglove::bytes::Bytes::from(data),
        };
        self.write_protobuf(schema::POINTS, log_time_ns, &cloud)
    }

    fn write_protobuf<T: foxglove::Encode>(
        &mut self,
        topic: Topic,
        log_time_ns: u64,
        message: &T,
    ) -> Result<(), RecordError> {
        let mut data = Vec::with_capacity(message.encoded_len().unwrap_or(512));
        message
            .encode(&mut data)
            .expect("a Vec grows to fit a message");
        self.write_raw(topic, log_time_ns, data)
    }
}

impl Drop for Encoder {
    fn drop(&mut self) {
        let _ = self.finish_in_place();
    }
}

/// What the recorder's thread is asked to do.
enum Event {
    EpisodeStart(Box<(EpisodeEventMsg, TeamState)>),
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
        let mut encoder = Encoder::create(path, scenario, info)?;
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
                            Event::EpisodeStart(start) => encoder.episode_start(&start.0, &start.1),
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
            pending: Vec::new(),
            pending_since: Instant::now(),
            path: path.to_path_buf(),
        })
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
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
        self.episode_started(msg, runner.sim().true_state())
    }

    /// Records an episode's start event, already built (the session publishes the same one),
    /// with the true state it starts from.
    pub fn episode_started(
        &mut self,
        event: EpisodeEventMsg,
        state: TeamState,
    ) -> Result<(), RecordError> {
        self.push(Event::EpisodeStart(Box::new((event, state))), false)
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

    /// Writes the summary and footer and closes the file.
    pub fn finish(mut self) -> Result<PathBuf, RecordError> {
        self.finish_in_place()?;
        Ok(self.path.clone())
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
