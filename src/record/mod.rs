//! Recordings as files: every session written to MCAP (JSON messages with JSON Schemas, zstd
//! chunks, Foxglove scene topics) and read back whole or damaged. Pure I/O: replaying a
//! recording is the session's job ([`crate::session::replay`]).

pub mod dataset;
pub mod digest;
pub mod loss;
pub mod messages;
pub mod reader;
mod scene;
pub mod schema;
pub mod split;
pub mod stream;
pub mod writer;

pub use dataset::dataset_from_recording;
pub use loss::RecordingLoss;
pub use reader::{inspect, recover, Recording, RecordingError};
pub use scene::SceneGeometry;
pub use split::{piece_path, recorded_files_label, SplitPolicy};
pub use writer::{default_recording_path, RecordError, Recorded, Recorder, SessionInfo};
