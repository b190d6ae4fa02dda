//! Leader–follower formation (thesis table 2.3): follower i tracks its slot
//! `p*_i = p_leader + offset_i` with the position-based law `u_i = kp (p*_i − p_i)`.
//!
//! The law is read, as in the formation-control literature it comes from, as the desired velocity
//! of a single-integrator agent; a velocity loop turns it into the follower's stick input. The law
//! is stateless, so a planner can apply it to imagined states.

use super::pid::wrap_angle;
use super::stick::{Stick, StickMapper};
use crate::scenario::{FormationConfig, PidConfig};
use crate::sim::state::DroneState;
use rapier3d::glamx::Vec3;

/// The formation law of one follower.
#[derive(Debug, Clone, PartialEq)]
pub struct FormationLaw {
    /// The follower's slot relative to the leader, world frame, m.
    pub offset_m: Vec3,
    // Read by the planner's lane copy of the law (`pets::imagined`).
    pub(crate) cfg: FormationConfig,
    pub(crate) yaw_setpoint_rad: f32,
    pub(crate) yaw_kp: f32,
    pub(crate) mapper: StickMapper,
}

impl FormationLaw {
    /// The law for a follower at `offset_m`; the yaw hold comes from the PID config.
    pub fn new(
        cfg: &FormationConfig,
        pid: &PidConfig,
        offset_m: Vec3,
        mapper: StickMapper,
    ) -> FormationLaw {
        FormationLaw {
            offset_m,
            cfg: cfg.clone(),
            yaw_setpoint_rad: pid.yaw_setpoint_deg.to_radians(),
            yaw_kp: pid.yaw.kp,
            mapper,
        }
    }

    /// `u_i = kp (p*_i − p_i)` (plus the leader's velocity when feed-forward is on), m/s.
    pub fn desired_velocity_m_s(&self, follower: &DroneState, leader: &DroneState) -> Vec3 {
        let slot = leader.position_m + self.offset_m;
        let mut u = (slot - follower.position_m) * self.cfg.kp;
        if self.cfg.leader_velocity_feedforward {
            u += leader.velocity_m_s;
        }
        u.clamp_length_max(self.cfg.max_speed_m_s)
    }

    /// The follower's stick input for the present states of follower and leader.
    pub fn stick(&self, follower: &DroneState, leader: &DroneState) -> Stick {
        let v_des = self.desired_velocity_m_s(follower, leader);
        let accel = ((v_des - follower.velocity_m_s) * self.cfg.velocity_gain)
            .clamp_length_max(self.cfg.max_accel_m_s2);
        let yaw_stick = (self.yaw_kp * wrap_angle(self.yaw_setpoint_rad - follower.attitude_rad.z))
            .clamp(-1.0, 1.0);
        self.mapper.stick(accel, yaw_stick, follower)
    }

    /// Distance of the follower from its slot, m.
    pub fn error_m(&self, follower: &DroneState, leader: &DroneState) -> f32 {
        (leader.position_m + self.offset_m - follower.position_m).length()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(p: Vec3) -> DroneState {
        DroneState {
            position_m: p,
            velocity_m_s: Vec3::ZERO,
            attitude_rad: Vec3::ZERO,
            body_rates_rad_s: Vec3::ZERO,
        }
    }

    #[test]
    fn law_points_to_the_slot() {
        let mapper = StickMapper {
            carried_mass_kg: 1.0,
            gravity_m_s2: 9.81,
            max_tilt_rad: 0.5,
            max_thrust_n: 30.0,
        };
        let cfg = FormationConfig {
            kp: 2.0,
            ..FormationConfig::default()
        };
        let law = FormationLaw::new(
            &cfg,
            &PidConfig::default(),
            Vec3::new(-1.0, 0.0, 0.0),
            mapper,
        );
        let u = law.desired_velocity_m_s(
            &at(Vec3::new(-1.5, 0.0, 2.0)),
            &at(Vec3::new(0.0, 0.0, 2.0)),
        );
        assert!((u - Vec3::new(1.0, 0.0, 0.0)).length() < 1e-6);
        assert!(
            law.stick(
                &at(Vec3::new(-1.5, 0.0, 2.0)),
                &at(Vec3::new(0.0, 0.0, 2.0))
            )
            .pitch
                > 0.0
        );
    }
}
