//! The team's state, as controllers and learners see it (thesis §3.3.2), all in the world frame.
//!
//! Vector layout (`TeamState::to_vector`), 12 values per drone then 9 for the payload:
//!
//! | index (drone i, base 12·i) | value                                   | unit  |
//! |----------------------------|-----------------------------------------|-------|
//! | 0..3                       | position x, y, z                        | m     |
//! | 3..6                       | velocity x, y, z                        | m/s   |
//! | 6..9                       | roll, pitch, yaw (Z-Y-X Euler angles)   | rad   |
//! | 9..12                      | body rates p, q, r (drone frame)        | rad/s |
//!
//! | index (payload, base 12·N) | value                                   | unit  |
//! |----------------------------|-----------------------------------------|-------|
//! | 0..3                       | position x, y, z                        | m     |
//! | 3..6                       | velocity x, y, z                        | m/s   |
//! | 6..9                       | roll, pitch, yaw                        | rad   |
//!
//! Without a payload the vector has 12·N values. World frame: x forward, y left, z up.

use rapier3d::glamx::{EulerRot, Quat, Vec3};
use serde::{Deserialize, Serialize};

/// Values per drone in the state vector.
pub const DRONE_STATE_DIM: usize = 12;
/// Values for the payload in the state vector.
pub const PAYLOAD_STATE_DIM: usize = 9;
/// Values per drone in the action vector (roll, pitch, yaw rate, throttle).
pub const DRONE_ACTION_DIM: usize = 4;

/// Length of the state vector for `drones` drones, with or without a payload.
pub fn state_dim(drones: usize, payload: bool) -> usize {
    DRONE_STATE_DIM * drones + if payload { PAYLOAD_STATE_DIM } else { 0 }
}

/// One drone's state, world frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DroneState {
    /// Centre of mass, m.
    pub position_m: Vec3,
    /// Velocity, m/s.
    pub velocity_m_s: Vec3,
    /// Roll, pitch, yaw (Z-Y-X Euler), rad.
    pub attitude_rad: Vec3,
    /// Angular velocity in the drone's own frame (p, q, r), rad/s.
    pub body_rates_rad_s: Vec3,
}

/// The payload's state, world frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PayloadState {
    /// Centre of mass, m.
    pub position_m: Vec3,
    /// Velocity, m/s.
    pub velocity_m_s: Vec3,
    /// Roll, pitch, yaw (Z-Y-X Euler), rad.
    pub attitude_rad: Vec3,
}

/// The whole team's state: every drone, then the payload if there is one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TeamState {
    /// One per drone, in team order.
    pub drones: Vec<DroneState>,
    /// The payload, if the scenario has one.
    pub payload: Option<PayloadState>,
}

/// The rotation of a body from its roll, pitch, yaw (world_from_body).
pub fn rotation_from_attitude(attitude_rad: Vec3) -> Quat {
    Quat::from_euler(
        EulerRot::ZYX,
        attitude_rad.z,
        attitude_rad.y,
        attitude_rad.x,
    )
}

/// Roll, pitch, yaw of a rotation (world_from_body).
pub fn attitude_from_rotation(world_from_body: Quat) -> Vec3 {
    let (yaw, pitch, roll) = world_from_body.to_euler(EulerRot::ZYX);
    Vec3::new(roll, pitch, yaw)
}

/// Roll and pitch of a rotation (world_from_body): the same bits as `attitude_from_rotation`'s
/// x and y, without the yaw's atan2 and the six matrix entries they do not read. The onboard
/// attitude loop needs only these, every physics step (glam's ZYX extraction, written out).
pub fn roll_pitch_from_rotation(q: Quat) -> (f32, f32) {
    let (x2, y2, z2) = (q.x + q.x, q.y + q.y, q.z + q.z);
    let (xx, xz, yy, yz) = (q.x * x2, q.x * z2, q.y * y2, q.y * z2);
    let (wx, wy) = (q.w * x2, q.w * y2);
    // The rotation matrix's bottom row: column 0, 1, 2's z.
    let (m20, m21, m22) = (xz - wy, yz + wx, 1.0 - (xx + yy));
    let cy = libm::sqrtf(m22 * m22 + m21 * m21);
    let roll = if cy > 16.0 * f32::EPSILON {
        libm::atan2f(m21, m22)
    } else {
        0.0
    };
    (roll, libm::atan2f(-m20, cy))
}

impl TeamState {
    /// Length of this state's vector.
    pub fn dim(&self) -> usize {
        state_dim(self.drones.len(), self.payload.is_some())
    }

    /// Appends the state vector (layout in the module docs) to `out`.
    pub fn write_vector(&self, out: &mut Vec<f32>) {
        for d in &self.drones {
            out.extend_from_slice(&d.position_m.to_array());
            out.extend_from_slice(&d.velocity_m_s.to_array());
            out.extend_from_slice(&d.attitude_rad.to_array());
            out.extend_from_slice(&d.body_rates_rad_s.to_array());
        }
        if let Some(p) = &self.payload {
            out.extend_from_slice(&p.position_m.to_array());
            out.extend_from_slice(&p.velocity_m_s.to_array());
            out.extend_from_slice(&p.attitude_rad.to_array());
        }
    }

    /// The state vector (layout in the module docs).
    pub fn to_vector(&self) -> Vec<f32> {
        let mut v = Vec::with_capacity(self.dim());
        self.write_vector(&mut v);
        v
    }

    /// Rebuilds a state from its vector; `None` if the length does not fit `drones` and `payload`.
    pub fn from_vector(v: &[f32], drones: usize, payload: bool) -> Option<TeamState> {
        if v.len() != state_dim(drones, payload) {
            return None;
        }
        let v3 = |i: usize| Vec3::new(v[i], v[i + 1], v[i + 2]);
        let drones_state = (0..drones)
            .map(|i| {
                let b = DRONE_STATE_DIM * i;
                DroneState {
                    position_m: v3(b),
                    velocity_m_s: v3(b + 3),
                    attitude_rad: v3(b + 6),
                    body_rates_rad_s: v3(b + 9),
                }
            })
            .collect();
        let payload_state = payload.then(|| {
            let b = DRONE_STATE_DIM * drones;
            PayloadState {
                position_m: v3(b),
                velocity_m_s: v3(b + 3),
                attitude_rad: v3(b + 6),
            }
        });
        Some(TeamState {
            drones: drones_state,
            payload: payload_state,
        })
    }

    /// Overwrites this state from a vector of the same layout (no allocation); false if the
    /// length does not fit.
    pub fn fill_from_vector(&mut self, v: &[f32]) -> bool {
        if v.len() != self.dim() {
            return false;
        }
        let v3 = |i: usize| Vec3::new(v[i], v[i + 1], v[i + 2]);
        for (i, d) in self.drones.iter_mut().enumerate() {
            let b = DRONE_STATE_DIM * i;
            d.position_m = v3(b);
            d.velocity_m_s = v3(b + 3);
            d.attitude_rad = v3(b + 6);
            d.body_rates_rad_s = v3(b + 9);
        }
        let b = DRONE_STATE_DIM * self.drones.len();
        if let Some(p) = &mut self.payload {
            p.position_m = v3(b);
            p.velocity_m_s = v3(b + 3);
            p.attitude_rad = v3(b + 6);
        }
        true
    }

    /// Whether every value is finite.
    pub fn is_finite(&self) -> bool {
        self.to_vector().iter().all(|x| x.is_finite())
    }

    /// The point the team carries to the goal: the payload, or the leader without one.
    pub fn carried_position_m(&self, leader: usize) -> Vec3 {
        match &self.payload {
            Some(p) => p.position_m,
            None => self.drones[leader].position_m,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vector_round_trips() {
        let d = DroneState {
            position_m: Vec3::new(1.0, 2.0, 3.0),
            velocity_m_s: Vec3::new(4.0, 5.0, 6.0),
            attitude_rad: Vec3::new(0.1, 0.2, 0.3),
            body_rates_rad_s: Vec3::new(7.0, 8.0, 9.0),
        };
        let p = PayloadState {
            position_m: Vec3::ONE,
            velocity_m_s: Vec3::X,
            attitude_rad: Vec3::Z,
        };
        let s = TeamState {
            drones: vec![d, d],
            payload: Some(p),
        };
        let v = s.to_vector();
        assert_eq!(v.len(), 33);
        assert_eq!(v[12], 1.0);
        assert_eq!(v[24..27], [1.0, 1.0, 1.0]);
        assert_eq!(TeamState::from_vector(&v, 2, true), Some(s));
        assert_eq!(TeamState::from_vector(&v, 3, true), None);
    }

    #[test]
    fn attitude_round_trips() {
        let a = Vec3::new(0.1, -0.2, 1.0);
        let b = attitude_from_rotation(rotation_from_attitude(a));
        assert!((a - b).length() < 1e-5, "{a} vs {b}");
    }

    fn same_roll_pitch_bits(q: Quat) {
        let full = attitude_from_rotation(q);
        let (roll, pitch) = roll_pitch_from_rotation(q);
        assert_eq!(
            (roll.to_bits(), pitch.to_bits()),
            (full.x.to_bits(), full.y.to_bits()),
            "{q:?}: {roll} {pitch} vs {full}"
        );
    }

    #[test]
    fn roll_pitch_match_the_full_extraction_bit_for_bit_at_the_poles() {
        // Pitch ±90° (the extraction's other branch), the identity and a half turn in yaw.
        for q in [
            Quat::IDENTITY,
            Quat::from_rotation_y(std::f32::consts::FRAC_PI_2),
            Quat::from_rotation_y(-std::f32::consts::FRAC_PI_2),
            Quat::from_rotation_z(std::f32::consts::PI),
            Quat::from_xyzw(0.0, 0.0, 0.0, -1.0),
        ] {
            same_roll_pitch_bits(q);
        }
    }

    proptest::proptest! {
        #[test]
        fn roll_pitch_match_the_full_extraction_bit_for_bit(
            x in -1.0f32..1.0, y in -1.0f32..1.0, z in -1.0f32..1.0, w in -1.0f32..1.0,
        ) {
            let q = Quat::from_xyzw(x, y, z, w);
            proptest::prop_assume!(q.length() > 1e-3);
            same_roll_pitch_bits(q.normalize());
        }
    }
}
