//! Reading recordings, whole or damaged: everything up to the first problem is kept, and the
//! problem is named. `recover` writes what was read to a new, valid file.

use super::messages::EpisodeEventMsg;
use super::schema::{self, FORMAT_VERSION, SESSION_METADATA};
use super::writer::SessionInfo;
use crate::episode::EpisodeSummary;
use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// A recording that cannot be used at all.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The file could not be read.
    #[error("{path}: cannot read: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Not an MCAP file.
    #[error("{path}: not an MCAP file ({why})")]
    NotMcap {
        /// The file.
        path: String,
        /// What the reader saw.
        why: String,
    },
    /// An MCAP file, but not a skyhaul recording, or one of another format version.
    #[error("{path}: {why}")]
    Incompatible {
        /// The file.
        path: String,
        /// What does not fit.
        why: String,
    },
}

/// A recording whose contents cannot be used (replayed, or turned into a dataset).
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// The file is not a usable recording.
    #[error(transparent)]
    Read(#[from] ReadError),
    /// The recording's contents do not make sense.
    #[error("{0}")]
    Invalid(String),
}

/// A channel of a recording.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChannelInfo {
    /// Topic name.
    pub topic: String,
    /// Schema name ("" without one).
    pub schema_name: String,
    /// Message encoding.
    pub message_encoding: String,
}

/// One message as stored.
#[derive(Debug, Clone, PartialEq)]
pub struct RawMessage {
    /// Its channel.
    pub channel_id: u16,
    /// Sequence number.
    pub sequence: u32,
    /// Log time, ns of simulated time since the session start.
    pub log_time_ns: u64,
    /// Publish time, ns.
    pub publish_time_ns: u64,
    /// The payload (JSON).
    pub data: Vec<u8>,
}

/// An attachment as stored.
#[derive(Debug, Clone, PartialEq)]
pub struct AttachmentData {
    /// Name.
    pub name: String,
    /// Media type.
    pub media_type: String,
    /// Log time, ns.
    pub log_time_ns: u64,
    /// Create time, ns.
    pub create_time_ns: u64,
    /// Content.
    pub data: Vec<u8>,
}

/// Everything readable in a recording.
#[derive(Debug, Clone, Default)]
pub struct Recording {
    /// Metadata records by name.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Schemas by id: (name, encoding, data).
    pub schemas: BTreeMap<u16, (String, String, Vec<u8>)>,
    /// Channels by id, with their schema id.
    pub channels: BTreeMap<u16, (ChannelInfo, u16)>,
    /// Messages in file order.
    pub messages: Vec<RawMessage>,
    /// Attachments.
    pub attachments: Vec<AttachmentData>,
    /// What is wrong with the file, if anything (then everything before it was kept).
    pub damage: Option<String>,
    /// File size, bytes.
    pub size_bytes: u64,
}

/// Largest record accepted inside a chunk (the file's own size bounds the rest), bytes.
const MAX_RECORD_BYTES: usize = 64 << 20;

fn describe(e: &mcap::McapError) -> String {
    match e {
        mcap::McapError::BadMagic => "bad magic bytes".into(),
        mcap::McapError::UnexpectedEof => {
            "the file ends in the middle of a record: it was cut short".into()
        }
        mcap::McapError::UnexpectedEoc => "a chunk ends in the middle of a record".into(),
        mcap::McapError::BadChunkCrc { .. } => {
            "a chunk's checksum does not match: the data is corrupt".into()
        }
        other => other.to_string(),
    }
}

impl Recording {
    /// Reads a recording file, keeping everything up to the first problem.
    pub fn read(path: &Path) -> Result<Recording, ReadError> {
        let p = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| ReadError::Io {
            path: p.clone(),
            source,
        })?;
        Recording::from_bytes(&bytes).map_err(|why| ReadError::NotMcap { path: p, why })
    }

    /// Reads a recording from memory. Fails only when the bytes are not MCAP at all.
    pub fn from_bytes(bytes: &[u8]) -> Result<Recording, String> {
        if bytes.len() < 8 || &bytes[..8] != mcap::MAGIC {
            return Err(if bytes.is_empty() {
                "the file is empty".into()
            } else {
                "bad magic bytes".into()
            });
        }
        let mut rec = Recording {
            size_bytes: bytes.len() as u64,
            ..Recording::default()
        };
        // Driven by hand (not `ChunkFlattener`) to bound record lengths: a corrupt length would
        // otherwise make the reader try to allocate it, and abort. Chunk checksums are checked
        // before a chunk's records are parsed.
        let options = LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_validate_chunk_crcs(true)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(bytes.len().max(MAX_RECORD_BYTES));
        let mut reader = LinearReader::new_with_options(options);
        let mut remaining = bytes;
        let next_record = move || -> Option<mcap::McapResult<Record<'static>>> {
            while let Some(event) = reader.next_event() {
                match event {
                    Ok(LinearReadEvent::ReadRequest(need)) => {
                        let n = need.min(remaining.len());
                        reader.insert(n).copy_from_slice(&remaining[..n]);
                        reader.notify_read(n);
                        remaining = &remaining[n..];
                    }
                    Ok(LinearReadEvent::Record { data, opcode }) => {
                        return Some(mcap::parse_record(opcode, data).map(|r| r.into_owned()))
                    }
                    Err(e) => return Some(Err(e)),
                }
            }
            None
        };
        let reader = std::iter::from_fn(next_record);
        let mut saw_footer = false;
        for record in reader {
            let record = match record {
                Ok(r) => r,
                Err(e) => {
                    rec.damage = Some(describe(&e));
                    break;
                }
            };
            match record {
                Record::Schema { header, data } => {
                    rec.schemas
                        .insert(header.id, (header.name, header.encoding, data.into_owned()));
                }
                Record::Channel(c) => {
                    let schema_name = rec
                        .schemas
                        .get(&c.schema_id)
                        .map(|s| s.0.clone())
                        .unwrap_or_default();
                    let info = ChannelInfo {
                        topic: c.topic,
                        schema_name,
                        message_encoding: c.message_encoding,
                    };
                    rec.channels.insert(c.id, (info, c.schema_id));
                }
                Record::Message { header, data } => {
                    if !rec.channels.contains_key(&header.channel_id) {
                        rec.damage = Some(format!(
                            "a message names channel {} which was never defined",
                            header.channel_id
                        ));
                        break;
                    }
                    rec.messages.push(RawMessage {
                        channel_id: header.channel_id,
                        sequence: header.sequence,
                        log_time_ns: header.log_time,
                        publish_time_ns: header.publish_time,
                        data: data.into_owned(),
                    });
                }
                Record::Metadata(m) => {
                    rec.metadata.insert(m.name, m.metadata);
                }
                Record::Attachment { header, data, .. } => rec.attachments.push(AttachmentData {
                    name: header.name,
                    media_type: header.media_type,
                    log_time_ns: header.log_time,
                    create_time_ns: header.create_time,
                    data: data.into_owned(),
                }),
                Record::Footer(_) => saw_footer = true,
                _ => {}
            }
        }
        if rec.damage.is_none() && !saw_footer {
            rec.damage = Some("the file ends without a footer: it was cut short".into());
        }
        Ok(rec)
    }

    /// The messages of one topic, in file order.
    pub fn messages_on<'a>(&'a self, topic: &'a str) -> impl Iterator<Item = &'a RawMessage> + 'a {
        let ids: Vec<u16> = self
            .channels
            .iter()
            .filter(|(_, (c, _))| c.topic == topic)
            .map(|(id, _)| *id)
            .collect();
        self.messages
            .iter()
            .filter(move |m| ids.contains(&m.channel_id))
    }

    /// The messages of a topic decoded as `T`; a message that does not decode is an error
    /// naming the topic and its sequence number.
    pub fn decode<T: serde::de::DeserializeOwned>(&self, topic: &str) -> Result<Vec<T>, String> {
        self.messages_on(topic)
            .map(|m| {
                serde_json::from_slice(&m.data)
                    .map_err(|e| format!("{topic}: message {} does not decode: {e}", m.sequence))
            })
            .collect()
    }

    /// The simulation version that made the recording (1 where it was not yet stored).
    pub fn simulation_version(&self) -> Result<u32, RecordingError> {
        match self
            .metadata
            .get(SESSION_METADATA)
            .and_then(|m| m.get("simulation_version"))
        {
            None => Ok(1),
            Some(v) => v.parse().map_err(|_| {
                RecordingError::Invalid(format!(
                    "session metadata `simulation_version` is not a number: {v:?}"
                ))
            }),
        }
    }

    /// The session description, checked for a format this skyhaul reads.
    pub fn session(&self, path: &str) -> Result<SessionInfo, ReadError> {
        let incompatible = |why: String| ReadError::Incompatible {
            path: path.to_string(),
            why,
        };
        let m = self.metadata.get(SESSION_METADATA).ok_or_else(|| {
            incompatible(format!(
                "no `{SESSION_METADATA}` metadata: not a skyhaul recording (or cut before it)"
            ))
        })?;
        let version = m.get("format_version").map(String::as_str).unwrap_or("?");
        if version != FORMAT_VERSION.to_string() {
            return Err(incompatible(format!(
                "recorded in format {version} by skyhaul {}; this skyhaul {} reads format {FORMAT_VERSION}",
                m.get("skyhaul_version").map(String::as_str).unwrap_or("?"),
                crate::VERSION
            )));
        }
        let field = |k: &str| {
            m.get(k)
                .cloned()
                .ok_or_else(|| incompatible(format!("session metadata lacks `{k}`")))
        };
        let number = |k: &str| -> Result<u64, ReadError> {
            field(k)?
                .parse()
                .map_err(|_| incompatible(format!("session metadata `{k}` is not a number")))
        };
        Ok(SessionInfo {
            scenario_toml: field("scenario_toml")?,
            scenario_name: field("scenario_name")?,
            base_seed: number("base_seed")?,
            episodes: number("episodes")?,
            controller: field("controller")?,
            command_line: field("command_line").unwrap_or_default(),
        })
    }
}

/// One channel's line in an inspection.
#[derive(Debug, Clone, Serialize)]
pub struct ChannelReport {
    /// Topic.
    pub topic: String,
    /// Schema name.
    pub schema: String,
    /// Messages read.
    pub messages: u64,
}

/// One episode's line in an inspection.
#[derive(Debug, Clone, Serialize)]
pub struct EpisodeReport {
    /// Episode index.
    pub episode: u64,
    /// Seed.
    pub seed: u64,
    /// Whether its end was recorded.
    pub complete: bool,
    /// The summary, when its end was recorded.
    pub summary: Option<EpisodeSummary>,
}

/// What `skyhaul inspect` reports.
#[derive(Debug, Clone, Serialize)]
pub struct Inspection {
    /// File size, bytes.
    pub size_bytes: u64,
    /// Messages read.
    pub messages: u64,
    /// Simulated time covered, s.
    pub duration_s: f64,
    /// Channels with counts.
    pub channels: Vec<ChannelReport>,
    /// The session metadata (scenario text omitted; see `scenario_toml`).
    pub session: BTreeMap<String, String>,
    /// The scenario as recorded.
    pub scenario_toml: Option<String>,
    /// Episodes with their metrics.
    pub episodes: Vec<EpisodeReport>,
    /// Attachments: (name, media type, bytes).
    pub attachments: Vec<(String, String, usize)>,
    /// What is wrong with the file, if anything.
    pub damage: Option<String>,
    /// Why the file was closed early, where a failing disk stopped it (`skyhaul.stopped`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stopped: Option<BTreeMap<String, String>>,
    /// Problems decoding skyhaul's own messages.
    pub problems: Vec<String>,
}

/// Inspects a recording: channels, counts, duration, scenario, episodes.
pub fn inspect(rec: &Recording) -> Inspection {
    let mut counts: BTreeMap<u16, u64> = BTreeMap::new();
    for m in &rec.messages {
        *counts.entry(m.channel_id).or_default() += 1;
    }
    let channels = rec
        .channels
        .iter()
        .map(|(id, (c, _))| ChannelReport {
            topic: c.topic.clone(),
            schema: c.schema_name.clone(),
            messages: counts.get(id).copied().unwrap_or(0),
        })
        .collect();
    let (lo, hi) = rec.messages.iter().fold((u64::MAX, 0), |(lo, hi), m| {
        (lo.min(m.log_time_ns), hi.max(m.log_time_ns))
    });
    let duration_s = if rec.messages.is_empty() {
        0.0
    } else {
        (hi - lo) as f64 * 1e-9
    };
    let mut session = rec
        .metadata
        .get(SESSION_METADATA)
        .cloned()
        .unwrap_or_default();
    let scenario_toml = session.remove("scenario_toml");
    let mut problems = Vec::new();
    let mut episodes: Vec<EpisodeReport> = Vec::new();
    for m in rec.messages_on(schema::EPISODE.name) {
        match serde_json::from_slice::<EpisodeEventMsg>(&m.data) {
            Ok(e) if e.event == "start" => episodes.push(EpisodeReport {
                episode: e.episode,
                seed: e.seed,
                complete: false,
                summary: None,
            }),
            Ok(e) => match episodes.iter_mut().rev().find(|r| r.episode == e.episode) {
                Some(r) => {
                    r.complete = true;
                    r.summary = e.summary;
                }
                None => problems.push(format!("episode {} ends without a start", e.episode)),
            },
            Err(err) => problems.push(format!(
                "{}: message {}: {err}",
                schema::EPISODE.name,
                m.sequence
            )),
        }
    }
    Inspection {
        size_bytes: rec.size_bytes,
        messages: rec.messages.len() as u64,
        duration_s,
        channels,
        session,
        scenario_toml,
        episodes,
        attachments: rec
            .attachments
            .iter()
            .map(|a| (a.name.clone(), a.media_type.clone(), a.data.len()))
            .collect(),
        damage: rec.damage.clone(),
        stopped: rec.metadata.get(super::loss::STOPPED_METADATA).cloned(),
        problems,
    }
}

/// Writes everything readable in `rec` to a new, valid MCAP file at `out`; returns the number of
/// messages written.
pub fn recover(rec: &Recording, out: &Path) -> Result<usize, String> {
    let file = std::fs::File::create(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let mc = |e: mcap::McapError| format!("{}: {e}", out.display());
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_threads(0)
        .create(std::io::BufWriter::new(file))
        .map_err(mc)?;
    for (id, (name, encoding, data)) in &rec.schemas {
        w.add_schema_with_id(*id, name, encoding, data)
            .map_err(mc)?;
    }
    for (id, (c, schema_id)) in &rec.channels {
        w.add_channel_with_id(
            *id,
            *schema_id,
            &c.topic,
            &c.message_encoding,
            &BTreeMap::new(),
        )
        .map_err(mc)?;
    }
    for (name, m) in &rec.metadata {
        w.write_metadata(&mcap::records::Metadata {
            name: name.clone(),
            metadata: m.clone(),
        })
        .map_err(mc)?;
    }
    let mut note = BTreeMap::new();
    note.insert(
        "damage".to_string(),
        rec.damage.clone().unwrap_or_else(|| "none".into()),
    );
    note.insert(
        "messages_recovered".to_string(),
        rec.messages.len().to_string(),
    );
    w.write_metadata(&mcap::records::Metadata {
        name: "skyhaul.recovered".into(),
        metadata: note,
    })
    .map_err(mc)?;
    for a in &rec.attachments {
        w.attach(&mcap::Attachment {
            log_time: a.log_time_ns,
            create_time: a.create_time_ns,
            name: a.name.clone(),
            media_type: a.media_type.clone(),
            data: std::borrow::Cow::Borrowed(&a.data),
        })
        .map_err(mc)?;
    }
    for m in &rec.messages {
        let header = mcap::records::MessageHeader {
            channel_id: m.channel_id,
            sequence: m.sequence,
            log_time: m.log_time_ns,
            publish_time: m.publish_time_ns,
        };
        w.write_to_known_channel(&header, &m.data).map_err(mc)?;
    }
    w.finish().map_err(mc)?;
    Ok(rec.messages.len())
}
