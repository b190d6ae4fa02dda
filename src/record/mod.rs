//! Recording and replay: every session written to MCAP (JSON messages with JSON Schemas, zstd
//! chunks, Foxglove scene topics), read back whole or damaged, replayed bit for bit.

pub mod dataset;
pub mod messages;
pub mod reader;
pub mod replay;
pub mod schema;
pub mod writer;

pub use dataset::dataset_from_recording;
pub use reader::{inspect, recover, Recording};
pub use replay::{replay, ReplayOutcome};
pub use writer::{default_recording_path, RecordError, Recorder, SessionInfo};
