//! The command a simulated drone takes: its onboard attitude controller's stick input.

use serde::{Deserialize, Serialize};

/// A drone's command, as from a radio transmitter in angle mode; each value in [-1, 1].
///
/// - `roll`: desired roll angle as a fraction of the maximum tilt (+ banks right, toward −y).
/// - `pitch`: desired pitch angle as a fraction of the maximum tilt (+ tips the nose down, toward +x).
/// - `yaw_rate`: desired yaw rate as a fraction of the maximum (+ turns left, counter-clockwise).
/// - `throttle`: collective thrust, −1 = none, +1 = all four rotors at maximum.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Stick {
    /// Roll, [-1, 1].
    pub roll: f32,
    /// Pitch, [-1, 1].
    pub pitch: f32,
    /// Yaw rate, [-1, 1].
    pub yaw_rate: f32,
    /// Throttle, [-1, 1].
    pub throttle: f32,
}

impl Stick {
    /// The stick with every value clipped to [-1, 1].
    pub fn clamped(&self) -> Stick {
        Stick {
            roll: self.roll.clamp(-1.0, 1.0),
            pitch: self.pitch.clamp(-1.0, 1.0),
            yaw_rate: self.yaw_rate.clamp(-1.0, 1.0),
            throttle: self.throttle.clamp(-1.0, 1.0),
        }
    }

    /// The rotors' total thrust this stick commands (throttle −1 none, +1 `max_total_thrust_n`),
    /// N: the onboard controller's collective, and what the fault monitor predicts from it.
    pub fn collective_thrust_n(&self, max_total_thrust_n: f32) -> f32 {
        0.5 * (self.throttle.clamp(-1.0, 1.0) + 1.0) * max_total_thrust_n
    }

    /// Whether every value is finite.
    pub fn is_finite(&self) -> bool {
        self.to_array().iter().all(|x| x.is_finite())
    }

    /// (roll, pitch, yaw_rate, throttle).
    pub fn to_array(&self) -> [f32; 4] {
        [self.roll, self.pitch, self.yaw_rate, self.throttle]
    }

    /// From (roll, pitch, yaw_rate, throttle).
    pub fn from_array(a: [f32; 4]) -> Stick {
        Stick {
            roll: a[0],
            pitch: a[1],
            yaw_rate: a[2],
            throttle: a[3],
        }
    }
}
