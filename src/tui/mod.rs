//! The terminal UI (ratatui + crossterm): the live dashboard with keyboard teleoperation, and
//! replay of recordings. Works at 80×24 over SSH, survives resize, needs no mouse; ratatui's
//! panic hook restores the terminal, and the simulation thread finishes the recording however the
//! UI ends.

pub mod attached;
pub mod dashboard;
pub mod draw;
pub mod keys;
pub mod live;
pub mod replay;

pub use dashboard::Dashboard;
pub use live::{run_live, LiveOptions};
