//! Failures: a rotor, a drone's power, a cable, a drone's sensors. A scenario's `[[faults]]` are
//! drawn for each episode from the episode's own random stream (which drone, when, what), so a
//! seed gives the same failures every time and a recording replays them; the dashboard can
//! also inject one (an operator input).

use super::rng;
use crate::scenario::{FaultKindConfig, Scenario};
use serde::{Deserialize, Serialize};

/// What failed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum FaultKind {
    /// One rotor to zero thrust.
    Rotor {
        /// Which (0..3).
        rotor: usize,
    },
    /// Every rotor stops.
    Power,
    /// The cable snaps.
    Cable,
    /// The observation of the drone freezes.
    Sensor {
        /// For how long, s.
        duration_s: f32,
    },
}

impl FaultKind {
    /// A short name: `rotor`, `power`, `cable`, `sensor`.
    pub fn name(&self) -> &'static str {
        match self {
            FaultKind::Rotor { .. } => "rotor",
            FaultKind::Power => "power",
            FaultKind::Cable => "cable",
            FaultKind::Sensor { .. } => "sensor",
        }
    }

    /// Whether a drone with this failure can no longer fly.
    pub fn grounds_the_drone(&self) -> bool {
        matches!(self, FaultKind::Rotor { .. } | FaultKind::Power)
    }

    /// The kind named `name` (`rotor` fails rotor 0).
    pub fn from_name(name: &str) -> Option<FaultKind> {
        Some(match name {
            "rotor" => FaultKind::Rotor { rotor: 0 },
            "power" => FaultKind::Power,
            "cable" => FaultKind::Cable,
            "sensor" => FaultKind::Sensor { duration_s: 1.0 },
            _ => return None,
        })
    }
}

/// A failure of one episode: which drone, when, what.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Fault {
    /// The drone.
    pub drone: usize,
    /// When, s after the episode start.
    pub at_s: f64,
    /// What.
    #[serde(flatten)]
    pub kind: FaultKind,
}

/// The failures of the episode seeded with `seed`, in time order.
pub fn draw_faults(s: &Scenario, seed: u64) -> Vec<Fault> {
    if s.faults.is_empty() {
        return Vec::new();
    }
    let mut rng = rng::stream(seed, rng::Stream::Faults);
    let n = s.team.drones;
    let mut faults: Vec<Fault> = s
        .faults
        .iter()
        .map(|f| {
            // Every draw is taken in the same order whether or not it is used, so that one
            // fault's settings do not shift another's.
            let drone_draw = rng::uniform(&mut rng, 0.0, n as f32);
            let time_draw = rng::uniform(&mut rng, 0.0, 1.0);
            let kind_draw = rng::uniform(&mut rng, 0.0, 3.0);
            let rotor_draw = rng::uniform(&mut rng, 0.0, 4.0);
            let drone = f.drone.unwrap_or((drone_draw as usize).min(n - 1));
            let at_s = match (f.at_s, f.window_s) {
                (Some(at), _) => at as f64,
                (None, Some([a, b])) => a as f64 + (b - a) as f64 * time_draw as f64,
                (None, None) => 0.0,
            };
            let rotor = f.rotor.unwrap_or((rotor_draw as usize).min(3));
            let kind = match f.kind {
                FaultKindConfig::Rotor => FaultKind::Rotor { rotor },
                FaultKindConfig::Power => FaultKind::Power,
                FaultKindConfig::Cable => FaultKind::Cable,
                FaultKindConfig::Sensor => FaultKind::Sensor {
                    duration_s: f.duration_s.unwrap_or(1.0),
                },
                FaultKindConfig::Any => match (kind_draw as usize).min(2) {
                    0 => FaultKind::Rotor { rotor },
                    1 => FaultKind::Power,
                    _ => FaultKind::Cable,
                },
            };
            Fault { drone, at_s, kind }
        })
        .collect();
    faults.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    faults
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn faults_are_drawn_per_seed_and_repeat() {
        let s = Scenario {
            faults: vec![crate::scenario::FaultConfig {
                kind: FaultKindConfig::Any,
                drone: None,
                at_s: None,
                window_s: Some([5.0, 15.0]),
                rotor: None,
                duration_s: None,
            }],
            ..Scenario::default()
        };
        let draws: Vec<Fault> = (0..60).map(|seed| draw_faults(&s, seed)[0]).collect();
        assert_eq!(draws[7], draw_faults(&s, 7)[0]);
        assert!(draws
            .iter()
            .all(|f| (5.0..=15.0).contains(&f.at_s) && f.drone < 3));
        for kind in ["rotor", "power", "cable"] {
            assert!(
                draws.iter().any(|f| f.kind.name() == kind),
                "{kind} never drawn"
            );
        }
        for drone in 0..3 {
            assert!(
                draws.iter().any(|f| f.drone == drone),
                "drone {drone} never drawn"
            );
        }
        assert!(draw_faults(&Scenario::default(), 1).is_empty());
    }
}
