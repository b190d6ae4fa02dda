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
use serde_json::{json, Value};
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

/// Writes one session to an MCAP file.
pub struct Recorder {
    writer: Option<mcap::Writer<BufWriter<File>>>,
    path: PathBuf,
    channels: HashMap<&'static str, u16>,
    sequence: u32,
    control_dt_ns: u64,
    /// Control steps flown in earlier episodes: log time runs on across episodes.
    steps_before_episode: u64,
    steps_in_episode: u64,
    geometry: SceneGeometry,
    flush_every: Duration,
    last_flush: Instant,
}

impl Recorder {
    /// Creates the file (and its folder), writes the header, channels and session metadata.
    pub fn create(
        path: &Path,
        scenario: &Scenario,
        info: &SessionInfo,
    ) -> Result<Recorder, RecordError> {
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
            .compression_threads(0)
            .chunk_size(Some(256 * 1024))
            .profile("")
            .library(format!("skyhaul {}", crate::VERSION))
            .create(BufWriter::new(file))
            .map_err(mc)?;
        let mut channels = HashMap::new();
        for topic in ALL_TOPICS {
            let schema_text = serde_json::to_vec(&(topic.schema)()).expect("schemas serialize");
            let schema_id = writer
                .add_schema(topic.schema_name, "jsonschema", &schema_text)
                .map_err(mc)?;
            let id = writer
                .add_channel(schema_id, topic.name, "json", &BTreeMap::new())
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
        let mut recorder = Recorder {
            writer: Some(writer),
            path: path.to_path_buf(),
            channels,
            sequence: 0,
            control_dt_ns: (scenario.world.control_dt_s as f64 * 1e9).round() as u64,
            steps_before_episode: 0,
            steps_in_episode: 0,
            geometry,
            flush_every: Duration::from_secs(1),
            last_flush: Instant::now(),
        };
        // The header, schemas, channels and metadata are on disk before the first step.
        recorder.flush()?;
        Ok(recorder)
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn mcap_err(&self, source: mcap::McapError) -> RecordError {
        RecordError::Mcap {
            path: self.path.display().to_string(),
            source,
        }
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
        self.write_raw(topic, log_time_ns, &data)
    }

    fn write_raw(
        &mut self,
        topic: Topic,
        log_time_ns: u64,
        data: &[u8],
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
            Some(w) => w.write_to_known_channel(&header, data),
            None => return Ok(()),
        };
        result.map_err(|e| self.mcap_err(e))?;
        if self.last_flush.elapsed() >= self.flush_every {
            self.flush()?;
        }
        Ok(())
    }

    /// Closes the open chunk and writes it to disk.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.last_flush = Instant::now();
        let result = match self.writer.as_mut() {
            Some(w) => w.flush(),
            None => return Ok(()),
        };
        result.map_err(|e| self.mcap_err(e))
    }

    /// Records the start of an episode.
    pub fn episode_start(
        &mut self,
        runner: &EpisodeRunner,
        controller: &str,
    ) -> Result<(), RecordError> {
        self.steps_in_episode = 0;
        let msg = EpisodeEventMsg {
            event: "start".into(),
            episode: runner.episode(),
            seed: runner.seed(),
            time_s: 0.0,
            goal_m: runner.goal_m().to_array().map(F32),
            controller: controller.to_string(),
            params: Some(runner.sim().params().clone()),
            summary: None,
        };
        let t = self.log_time_ns(0);
        self.write_json(schema::EPISODE, t, &msg)?;
        let state = runner.sim().true_state();
        self.write_scene(t, &state, runner.goal_m())
    }

    /// Records one control step: its inputs, action, diagnostics, state, reward, metrics, scene.
    /// `sources[i]` says where `r.inputs[i]` came from (keyboard, script, remote).
    pub fn step(
        &mut self,
        episode: u64,
        r: &StepReport,
        sources: &[&str],
    ) -> Result<(), RecordError> {
        let start_ns = self.log_time_ns(r.step);
        let end_ns = self.log_time_ns(r.step + 1);
        let start_s = r.start_time_s;
        for (i, input) in r.inputs.iter().enumerate() {
            let source = sources.get(i).copied().unwrap_or("operator").to_string();
            let msg = InputMsg {
                episode,
                step: r.step,
                time_s: start_s,
                input: input.clone(),
                source,
            };
            self.write_json(schema::INPUT, start_ns, &msg)?;
        }
        self.write_json(
            schema::ACTION,
            start_ns,
            &ActionMsg::new(episode, r.step, start_s, &r.controller, &r.actions),
        )?;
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
        self.steps_in_episode = r.step + 1;
        Ok(())
    }

    /// Records the end of an episode with its summary.
    pub fn episode_end(&mut self, summary: &EpisodeSummary) -> Result<(), RecordError> {
        let msg = EpisodeEventMsg {
            event: "end".into(),
            episode: summary.episode,
            seed: summary.seed,
            time_s: summary.sim_time_s,
            goal_m: summary.goal_m.map(F32),
            controller: summary.controller.clone(),
            params: None,
            summary: Some(summary.clone()),
        };
        let t = self.log_time_ns(self.steps_in_episode);
        self.write_json(schema::EPISODE, t, &msg)?;
        self.steps_before_episode += self.steps_in_episode;
        self.steps_in_episode = 0;
        self.flush()
    }

    /// Stores a file (a learned model's weights) as an attachment.
    pub fn attach(&mut self, name: &str, media_type: &str, data: &[u8]) -> Result<(), RecordError> {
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

    /// Writes the summary and footer and closes the file.
    pub fn finish(mut self) -> Result<PathBuf, RecordError> {
        self.finish_in_place()?;
        Ok(self.path.clone())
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

    /// Foxglove transforms (`/tf`) and scene (`/scene`) of a state.
    fn write_scene(
        &mut self,
        log_time_ns: u64,
        state: &TeamState,
        goal_m: Vec3,
    ) -> Result<(), RecordError> {
        let stamp =
            json!({ "sec": log_time_ns / 1_000_000_000, "nsec": log_time_ns % 1_000_000_000 });
        // Display only: f32 precision (short numbers) is plenty.
        let v3 = |v: Vec3| json!({ "x": v.x, "y": v.y, "z": v.z });
        let quat = |a: Vec3| {
            let q = rotation_from_attitude(a);
            json!({ "x": q.x, "y": q.y, "z": q.z, "w": q.w })
        };
        let mut transforms = Vec::new();
        for (i, d) in state.drones.iter().enumerate() {
            transforms.push(json!({ "timestamp": stamp, "parent_frame_id": "world", "child_frame_id": format!("drone{i}"),
                "translation": v3(d.position_m), "rotation": quat(d.attitude_rad) }));
        }
        if let Some(p) = &state.payload {
            transforms.push(
                json!({ "timestamp": stamp, "parent_frame_id": "world", "child_frame_id": "payload",
                "translation": v3(p.position_m), "rotation": quat(p.attitude_rad) }),
            );
        }
        self.write_json(
            schema::TF,
            log_time_ns,
            &json!({ "transforms": transforms }),
        )?;
        // Bodies follow their /tf frames, so their shapes are re-sent only once a second (and at
        // an episode's start); cables and goal change every step.
        let full = self.steps_in_episode.is_multiple_of(20);

        let g = &self.geometry;
        let color = |r: f32, gr: f32, b: f32| json!({ "r": r, "g": gr, "b": b, "a": 1.0 });
        let identity = json!({ "x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0 });
        let mut entities: Vec<Value> = Vec::new();
        let entity = |id: String,
                      frame: String,
                      cubes: Vec<Value>,
                      spheres: Vec<Value>,
                      lines: Vec<Value>| {
            json!({ "timestamp": stamp, "frame_id": frame, "id": id, "lifetime": { "sec": 0, "nsec": 0 },
                "frame_locked": true, "metadata": [], "arrows": [], "cubes": cubes, "spheres": spheres,
                "cylinders": [], "lines": lines, "triangles": [], "texts": [], "models": [] })
        };
        for i in (0..state.drones.len()).filter(|_| full) {
            // The body as a flat box across the rotors, and a sphere for the hub.
            let arms = json!({ "pose": { "position": v3(Vec3::ZERO), "orientation": identity },
                "size": { "x": g.arm_m * 2.0, "y": g.arm_m * 2.0, "z": 0.04 },
                "color": if i == 0 { color(0.95, 0.55, 0.1) } else { color(0.2, 0.6, 0.95) } });
            let hub = json!({ "pose": { "position": v3(Vec3::ZERO), "orientation": identity },
                "size": { "x": g.drone_radius_m * 0.5, "y": g.drone_radius_m * 0.5, "z": g.drone_radius_m * 0.5 },
                "color": color(0.9, 0.9, 0.9) });
            entities.push(entity(
                format!("drone{i}"),
                format!("drone{i}"),
                vec![arms],
                vec![hub],
                vec![],
            ));
        }
        if state.payload.is_some() {
            if full {
                let [sx, sy, sz] = g.payload_size_m;
                let cube = json!({ "pose": { "position": v3(Vec3::ZERO), "orientation": identity },
                    "size": { "x": sx, "y": sy, "z": sz }, "color": color(0.6, 0.45, 0.3) });
                entities.push(entity(
                    "payload".into(),
                    "payload".into(),
                    vec![cube],
                    vec![],
                    vec![],
                ));
            }
            let mut points = Vec::new();
            for (a, b) in crate::metrics::cable_anchors_world(state, &g.cables) {
                points.push(v3(a));
                points.push(v3(b));
            }
            let cables = json!({ "type": 2, "pose": { "position": v3(Vec3::ZERO), "orientation": identity },
                "thickness": 0.02, "scale_invariant": false, "points": points, "color": color(0.85, 0.85, 0.85),
                "colors": [], "indices": [] });
            entities.push(entity(
                "cables".into(),
                "world".into(),
                vec![],
                vec![],
                vec![cables],
            ));
        }
        let goal = json!({ "pose": { "position": v3(goal_m), "orientation": identity },
            "size": { "x": 0.3, "y": 0.3, "z": 0.3 }, "color": { "r": 0.2, "g": 0.9, "b": 0.3, "a": 0.6 } });
        entities.push(entity(
            "goal".into(),
            "world".into(),
            vec![],
            vec![goal],
            vec![],
        ));
        self.write_json(
            schema::SCENE,
            log_time_ns,
            &json!({ "deletions": [], "entities": entities }),
        )
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        // Panics and early returns still leave a finished, readable file.
        let _ = self.finish_in_place();
    }
}
