//! PID per axis and yaw in the drone's own frame (thesis §3.4): the position error is turned into
//! the drone's yaw frame, so the gains work whatever its heading.

use super::stick::{Stick, StickMapper};
use crate::scenario::{PidConfig, PidGains};
use crate::sim::state::DroneState;
use rapier3d::glamx::{Vec2, Vec3};

/// One PID loop with a clipped integrator (anti-windup) and the derivative on the measured rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisPid {
    gains: PidGains,
    integral_limit: f32,
    integral: f32,
}

impl AxisPid {
    /// A loop with `gains` whose integral term is clipped to ±`integral_limit`.
    pub fn new(gains: PidGains, integral_limit: f32) -> AxisPid {
        AxisPid {
            gains,
            integral_limit,
            integral: 0.0,
        }
    }

    /// The output for `error` and the measured `rate` of the controlled value, after `dt_s`.
    pub fn update(&mut self, error: f32, rate: f32, dt_s: f32) -> f32 {
        if self.gains.ki > 0.0 {
            let limit = self.integral_limit / self.gains.ki;
            self.integral = (self.integral + error * dt_s).clamp(-limit, limit);
        }
        self.gains.kp * error + self.gains.ki * self.integral - self.gains.kd * rate
    }

    /// Forgets the integral.
    pub fn reset(&mut self) {
        self.integral = 0.0;
    }

    /// The integral term of the output now (`ki` × the integral).
    pub fn integral_term(&self) -> f32 {
        self.gains.ki * self.integral
    }
}

/// Flies one drone to a target position and holds a yaw: forward, lateral and vertical PID loops
/// giving a desired acceleration, and a yaw loop giving the yaw-rate stick.
#[derive(Debug, Clone)]
pub struct PositionPid {
    forward: AxisPid,
    lateral: AxisPid,
    vertical: AxisPid,
    yaw: AxisPid,
    cfg: PidConfig,
    mapper: StickMapper,
}

impl PositionPid {
    /// A PID for a drone whose thrust is mapped by `mapper`.
    pub fn new(cfg: &PidConfig, mapper: StickMapper) -> PositionPid {
        PositionPid {
            forward: AxisPid::new(cfg.horizontal, cfg.integral_limit_m_s2),
            lateral: AxisPid::new(cfg.horizontal, cfg.integral_limit_m_s2),
            vertical: AxisPid::new(cfg.vertical, cfg.integral_limit_m_s2),
            yaw: AxisPid::new(cfg.yaw, 1.0),
            cfg: cfg.clone(),
            mapper,
        }
    }

    /// Forgets the integrators.
    pub fn reset(&mut self) {
        self.forward.reset();
        self.lateral.reset();
        self.vertical.reset();
        self.yaw.reset();
    }

    /// Carries another mass from now on (a re-formed team's share); the integrators stay.
    pub fn set_mapper(&mut self, mapper: StickMapper) {
        self.mapper = mapper;
    }

    /// Gains and limits.
    pub fn config(&self) -> &PidConfig {
        &self.cfg
    }

    /// The map from acceleration to stick.
    pub fn mapper(&self) -> &StickMapper {
        &self.mapper
    }

    /// The integral terms of the forward, lateral and vertical loops now, m/s².
    pub fn integral_terms(&self) -> [f32; 3] {
        [
            self.forward.integral_term(),
            self.lateral.integral_term(),
            self.vertical.integral_term(),
        ]
    }

    /// The stick that moves `drone` toward `target_m`, after `dt_s` since the last call.
    pub fn stick(&mut self, drone: &DroneState, target_m: Vec3, dt_s: f32) -> Stick {
        self.stick_tracking(drone, target_m, Vec3::ZERO, Vec3::ZERO, dt_s)
    }

    /// The stick that makes `drone` track a moving reference (position and velocity); the
    /// derivative acts on the velocity error, and `accel_ff_m_s2` is added before the limits.
    pub fn stick_tracking(
        &mut self,
        drone: &DroneState,
        target_m: Vec3,
        target_velocity_m_s: Vec3,
        accel_ff_m_s2: Vec3,
        dt_s: f32,
    ) -> Stick {
        let mut error = target_m - drone.position_m;
        // Clip the horizontal error: far targets are approached at a bounded speed.
        let horizontal = error
            .truncate()
            .clamp_length_max(self.cfg.max_position_error_m);
        error.x = horizontal.x;
        error.y = horizontal.y;
        error.z = error.z.clamp(
            -self.cfg.max_vertical_error_m,
            self.cfg.max_vertical_error_m,
        );

        let yaw = drone.attitude_rad.z;
        let (s, c) = (libm::sinf(yaw), libm::cosf(yaw));
        let to_body = |v: Vec3| Vec2::new(c * v.x + s * v.y, -s * v.x + c * v.y);
        let e_body = to_body(error);
        let velocity_error = drone.velocity_m_s - target_velocity_m_s;
        let v_body = to_body(velocity_error);
        let ff_body = to_body(accel_ff_m_s2);
        let a_body = (Vec2::new(
            self.forward.update(e_body.x, v_body.x, dt_s),
            self.lateral.update(e_body.y, v_body.y, dt_s),
        ) + ff_body)
            .clamp_length_max(self.cfg.max_horizontal_accel_m_s2);
        let a_z = (self.vertical.update(error.z, velocity_error.z, dt_s) + accel_ff_m_s2.z).clamp(
            -self.cfg.max_vertical_accel_m_s2,
            self.cfg.max_vertical_accel_m_s2,
        );
        let accel = Vec3::new(
            c * a_body.x - s * a_body.y,
            s * a_body.x + c * a_body.y,
            a_z,
        );

        let yaw_error = wrap_angle(self.cfg.yaw_setpoint_deg.to_radians() - yaw);
        let yaw_stick = self
            .yaw
            .update(yaw_error, drone.body_rates_rad_s.z, dt_s)
            .clamp(-1.0, 1.0);
        self.mapper.stick(accel, yaw_stick, drone)
    }
}

/// An angle wrapped to (−π, π].
pub fn wrap_angle(a: f32) -> f32 {
    let tau = std::f32::consts::TAU;
    let mut x = a % tau;
    if x > std::f32::consts::PI {
        x -= tau;
    } else if x <= -std::f32::consts::PI {
        x += tau;
    }
    x
}

/// A reference point that moves to a target along a smooth path: its speed is limited, it speeds
/// up and slows down with a limited acceleration, and it stops at the target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reference {
    /// Where the reference is, m.
    pub position_m: Vec3,
    /// How fast it moves, m/s.
    pub velocity_m_s: Vec3,
}

impl Reference {
    /// A reference at rest at `position_m`.
    pub fn at(position_m: Vec3) -> Reference {
        Reference {
            position_m,
            velocity_m_s: Vec3::ZERO,
        }
    }

    /// Moves the reference one step of `dt_s` toward `target_m`.
    pub fn advance(&mut self, target_m: Vec3, max_speed_m_s: f32, max_accel_m_s2: f32, dt_s: f32) {
        let to_go = target_m - self.position_m;
        let distance = to_go.length();
        // The speed from which it can still stop at the target.
        let speed = max_speed_m_s.min(libm::sqrtf(2.0 * max_accel_m_s2 * distance));
        let wanted = if distance > 1e-6 {
            to_go * (speed / distance)
        } else {
            Vec3::ZERO
        };
        let dv = (wanted - self.velocity_m_s).clamp_length_max(max_accel_m_s2 * dt_s);
        self.velocity_m_s += dv;
        self.position_m += self.velocity_m_s * dt_s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wraps_angles() {
        assert!((wrap_angle(3.5) - (3.5 - std::f32::consts::TAU)).abs() < 1e-6);
        assert!((wrap_angle(-3.5) - (-3.5 + std::f32::consts::TAU)).abs() < 1e-6);
        assert_eq!(wrap_angle(0.5), 0.5);
    }

    #[test]
    fn reference_reaches_target_within_limits() {
        let mut r = Reference::at(Vec3::ZERO);
        let target = Vec3::new(4.0, 0.0, 0.0);
        let mut prev = r.velocity_m_s;
        for _ in 0..400 {
            r.advance(target, 1.0, 0.5, 0.05);
            assert!(r.velocity_m_s.length() <= 1.0 + 1e-5);
            assert!((r.velocity_m_s - prev).length() <= 0.5 * 0.05 + 1e-5);
            prev = r.velocity_m_s;
        }
        assert!(
            (r.position_m - target).length() < 0.05,
            "{:?}",
            r.position_m
        );
    }

    #[test]
    fn integral_is_clipped() {
        let mut pid = AxisPid::new(
            PidGains {
                kp: 0.0,
                ki: 1.0,
                kd: 0.0,
            },
            0.5,
        );
        for _ in 0..100 {
            pid.update(1.0, 0.0, 0.1);
        }
        assert!((pid.update(0.0, 0.0, 0.1) - 0.5).abs() < 1e-6);
    }
}
