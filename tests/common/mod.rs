//! Helpers shared by the integration tests.
#![allow(dead_code)]

use skyhaul::control::Stick;
use skyhaul::scenario::Scenario;
use std::path::PathBuf;
use std::process::{Command, Output};

/// The skyhaul binary under test.
pub fn skyhaul() -> Command {
    Command::new(env!("CARGO_BIN_EXE_skyhaul"))
}

/// Runs skyhaul with `args` to the end.
pub fn run(args: &[&str]) -> Output {
    skyhaul().args(args).output().expect("skyhaul runs")
}

/// A run's stdout then stderr, for assertion messages and searches.
pub fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// The last line of stdout (`fly --json` ends with the last episode's summary), parsed.
pub fn last_json_line(o: &Output) -> serde_json::Value {
    serde_json::from_str(String::from_utf8_lossy(&o.stdout).lines().last().unwrap()).unwrap()
}

/// The repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A shipped scenario by name (`default`, `single`, ...).
pub fn shipped(name: &str) -> Scenario {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("scenarios")
        .join(format!("{name}.toml"));
    Scenario::from_file(&path).unwrap_or_else(|e| panic!("{e}"))
}

/// The scenario with wind, sensor noise and randomization off.
pub fn calm(mut s: Scenario) -> Scenario {
    s.wind.enabled = false;
    s.sensor_noise.enabled = false;
    s.randomization.enabled = false;
    s
}

/// The stick that holds the whole team's weight with level drones (no feedback).
pub fn hover_stick(s: &Scenario) -> Stick {
    let payload = if s.payload.enabled {
        s.payload.mass_kg
    } else {
        0.0
    };
    let per_drone_n = (s.drone.mass_kg + payload / s.team.drones as f32) * s.world.gravity_m_s2;
    Stick {
        roll: 0.0,
        pitch: 0.0,
        yaw_rate: 0.0,
        throttle: 2.0 * per_drone_n / (4.0 * s.drone.rotor_max_thrust_n) - 1.0,
    }
}
