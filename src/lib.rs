//! skyhaul: a team of simulated quadrotors carrying one cable-suspended payload.
//!
//! Data flows one way: [`scenario`] → [`sim`] → [`control`] → [`episode`] → [`pets`] (learned
//! models and the MPC) and [`record`] / [`bus`] (which only observe) → [`session`] (the one
//! flight loop) → [`tui`] (observes a session, sends operator inputs) and [`sweep`] (runs many
//! skyhaul jobs as processes) → [`cli`]. No module imports
//! one that imports it back (`cargo test --test architecture` checks it).

/// Returns `Err(make(message))` from the function unless the condition holds: the typed-error
/// `ensure!` of the modules (`make` is the variant that carries a message).
macro_rules! ensure_or {
    ($cond:expr, $make:expr, $($arg:tt)+) => {
        if !$cond {
            return Err($make(format!($($arg)+)));
        }
    };
}
pub(crate) use ensure_or;

pub mod bench;
pub mod bus;
pub mod cli;
pub mod control;
pub mod episode;
pub mod metrics;
pub mod nn;
pub mod pets;
pub mod record;
pub mod reward;
pub mod ros2;
pub mod scenario;
pub mod session;
pub mod sim;
pub mod sweep;
pub mod tui;
pub mod validate;

/// The skyhaul version, stored in recordings.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
