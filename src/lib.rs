//! skyhaul: a team of simulated quadrotors carrying one cable-suspended payload.
//!
//! Data flows one way: [`scenario`] → [`sim`] → [`control`] → [`episode`] (and from there to
//! recordings, the bus and the UI, which only observe).

pub mod bench;
pub mod bus;
pub mod cli;
pub mod control;
pub mod episode;
pub mod metrics;
pub mod pets;
pub mod record;
pub mod reward;
pub mod scenario;
pub mod session;
pub mod sim;
pub mod tui;

/// The skyhaul version, stored in recordings.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
