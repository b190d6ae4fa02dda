//! The map from a desired world-frame acceleration to a drone's stick input (the stick itself
//! is the simulation's command type, `sim::Stick`).

use crate::sim::state::DroneState;
pub use crate::sim::Stick;
use rapier3d::glamx::Vec3;

/// Turns a desired acceleration of a drone into its stick input: tilt toward the acceleration,
/// and a collective thrust that holds the vertical part, compensated for the present tilt.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StickMapper {
    /// Mass the drone's thrust must carry (its own plus its share of the payload), kg.
    pub carried_mass_kg: f32,
    /// Gravitational acceleration, m/s².
    pub gravity_m_s2: f32,
    /// Tilt at full roll/pitch stick, rad.
    pub max_tilt_rad: f32,
    /// Total thrust at full throttle, N.
    pub max_thrust_n: f32,
}

impl StickMapper {
    /// The stick for a desired acceleration (world frame, m/s², gravity excluded) and yaw-rate stick.
    pub fn stick(&self, accel_m_s2: Vec3, yaw_rate_stick: f32, drone: &DroneState) -> Stick {
        let yaw = drone.attitude_rad.z;
        let (sin_yaw, cos_yaw) = (libm::sinf(yaw), libm::cosf(yaw));
        // Acceleration in the drone's yaw frame: forward and left.
        let forward = cos_yaw * accel_m_s2.x + sin_yaw * accel_m_s2.y;
        let left = -sin_yaw * accel_m_s2.x + cos_yaw * accel_m_s2.y;
        let lift = (self.gravity_m_s2 + accel_m_s2.z).max(0.2 * self.gravity_m_s2);
        let pitch = libm::atan2f(forward, lift);
        let roll = libm::atan2f(-left * libm::cosf(pitch), lift);
        // Thrust along the body z that gives the wanted vertical force at the present tilt.
        let tilt_cos =
            (libm::cosf(drone.attitude_rad.x) * libm::cosf(drone.attitude_rad.y)).max(0.5);
        let thrust_n = self.carried_mass_kg * lift / tilt_cos;
        Stick {
            roll: roll / self.max_tilt_rad,
            pitch: pitch / self.max_tilt_rad,
            yaw_rate: yaw_rate_stick,
            throttle: 2.0 * thrust_n / self.max_thrust_n - 1.0,
        }
        .clamped()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn level() -> DroneState {
        DroneState {
            position_m: Vec3::ZERO,
            velocity_m_s: Vec3::ZERO,
            attitude_rad: Vec3::ZERO,
            body_rates_rad_s: Vec3::ZERO,
        }
    }

    #[test]
    fn zero_accel_is_hover_throttle() {
        let m = StickMapper {
            carried_mass_kg: 1.0,
            gravity_m_s2: 9.81,
            max_tilt_rad: 0.5,
            max_thrust_n: 19.62,
        };
        let s = m.stick(Vec3::ZERO, 0.0, &level());
        assert_eq!(s.roll, 0.0);
        assert_eq!(s.pitch, 0.0);
        assert!(s.throttle.abs() < 1e-6);
    }

    #[test]
    fn forward_accel_pitches_forward_and_left_accel_rolls_left() {
        let m = StickMapper {
            carried_mass_kg: 1.0,
            gravity_m_s2: 9.81,
            max_tilt_rad: 0.5,
            max_thrust_n: 30.0,
        };
        let s = m.stick(Vec3::new(1.0, 1.0, 0.0), 0.0, &level());
        assert!(s.pitch > 0.0);
        assert!(s.roll < 0.0);
        // Facing +y (yaw 90°), world +x is to the right.
        let mut d = level();
        d.attitude_rad.z = std::f32::consts::FRAC_PI_2;
        let s = m.stick(Vec3::new(1.0, 0.0, 0.0), 0.0, &d);
        assert!(s.roll > 0.0 && s.pitch.abs() < 1e-5, "{s:?}");
    }
}
