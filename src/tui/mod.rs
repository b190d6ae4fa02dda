//! The terminal UI (ratatui + crossterm): the live dashboard with keyboard teleoperation, and
//! replay of recordings. Works at 80×24 over SSH, survives resize, needs no mouse; ratatui's
//! panic hook restores the terminal, and the simulation thread finishes the recording however the
//! UI ends.

pub mod attached;
pub mod dashboard;
pub mod draw;
pub mod hangup;
pub mod keys;
pub mod learning;
pub mod live;
pub mod replay;
pub mod soak_bench;
pub mod training_bench;

pub use dashboard::Dashboard;
pub use live::{run_live, LiveOptions};

/// What can stop the dashboard or the replay viewer.
#[derive(Debug, thiserror::Error)]
pub enum TuiError {
    /// The terminal could not be set up, read or drawn.
    #[error("terminal: {0}")]
    Terminal(#[from] std::io::Error),
    /// The live session failed (the simulation or the recording).
    #[error(transparent)]
    Session(#[from] crate::session::SessionError),
    /// The recording could not be started.
    #[error(transparent)]
    Record(#[from] crate::record::RecordError),
    /// A recording could not be read.
    #[error(transparent)]
    Read(#[from] crate::record::reader::ReadError),
    /// A scenario is invalid.
    #[error(transparent)]
    Scenario(#[from] crate::scenario::ScenarioError),
    /// An episode could not start.
    #[error(transparent)]
    Sim(#[from] crate::sim::SimError),
    /// The MPC could not be built.
    #[error(transparent)]
    Pets(#[from] crate::pets::PetsError),
    /// Anything else, said in words (a remote session that does not answer, a thread that
    /// stopped).
    #[error("{0}")]
    Other(String),
}
