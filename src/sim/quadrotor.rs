//! One quadrotor's propulsion: the onboard attitude controller that turns the stick input into
//! rotor commands, the X-frame mixer, and first-order motor lag. The rigid body itself lives in
//! the physics world; this computes the force and torque applied to it each physics step.

use super::state::roll_pitch_from_rotation;
use super::Stick;
use crate::scenario::DroneConfig;
use rapier3d::glamx::{Quat, Vec3};

/// Rotor layout of the X frame: (x sign, y sign, spin) per rotor. Spin +1 turns counter-clockwise
/// seen from above, so its reaction torque on the body is +z.
const ROTORS: [(f32, f32, f32); 4] = [
    (1.0, -1.0, 1.0),
    (-1.0, 1.0, 1.0),
    (1.0, 1.0, -1.0),
    (-1.0, -1.0, -1.0),
];

/// A quadrotor's propulsion and attitude controller state.
#[derive(Debug, Clone)]
pub struct Quadrotor {
    /// Rotor distance from centre along each body axis (arm / √2), m.
    arm_axis_m: f32,
    inertia_kg_m2: Vec3,
    yaw_moment_per_thrust_m: f32,
    rotor_min_thrust_n: f32,
    rotor_max_thrust_n: f32,
    /// 1 − exp(−dt/τ): the fraction of the step from actual to commanded thrust per physics step.
    motor_blend: f32,
    max_tilt_rad: f32,
    max_yaw_rate_rad_s: f32,
    attitude_kp: f32,
    attitude_kd: f32,
    yaw_rate_kp: f32,
    /// The thrust each rotor produces now, N.
    rotor_thrust_n: [f32; 4],
    /// Rotors that failed: they produce nothing from then on.
    failed_rotors: [bool; 4],
}

/// Force and torque on a drone's body, world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wrench {
    /// Force, N.
    pub force_n: Vec3,
    /// Torque about the centre of mass, N·m.
    pub torque_n_m: Vec3,
}

impl Quadrotor {
    /// A quadrotor with every rotor already spinning at `initial_rotor_thrust_n` (hover start).
    pub fn new(cfg: &DroneConfig, physics_dt_s: f32, initial_rotor_thrust_n: f32) -> Quadrotor {
        let thrust = initial_rotor_thrust_n.clamp(cfg.rotor_min_thrust_n, cfg.rotor_max_thrust_n);
        Quadrotor {
            arm_axis_m: cfg.arm_length_m / std::f32::consts::SQRT_2,
            inertia_kg_m2: Vec3::from_array(cfg.inertia_kg_m2),
            yaw_moment_per_thrust_m: cfg.yaw_moment_per_thrust_m,
            rotor_min_thrust_n: cfg.rotor_min_thrust_n,
            rotor_max_thrust_n: cfg.rotor_max_thrust_n,
            motor_blend: 1.0 - libm::expf(-physics_dt_s / cfg.motor_time_constant_s),
            max_tilt_rad: cfg.max_tilt_deg.to_radians(),
            max_yaw_rate_rad_s: cfg.max_yaw_rate_deg_s.to_radians(),
            attitude_kp: cfg.attitude_kp,
            attitude_kd: cfg.attitude_kd,
            yaw_rate_kp: cfg.yaw_rate_kp,
            rotor_thrust_n: [thrust; 4],
            failed_rotors: [false; 4],
        }
    }

    /// The thrust each rotor produces now, N.
    pub fn rotor_thrust_n(&self) -> [f32; 4] {
        self.rotor_thrust_n
    }

    /// Rotor `i` fails: it stops at once and produces no thrust from then on.
    pub fn fail_rotor(&mut self, i: usize) {
        self.failed_rotors[i] = true;
        self.rotor_thrust_n[i] = 0.0;
    }

    /// Whether any rotor has failed.
    pub fn has_failed_rotor(&self) -> bool {
        self.failed_rotors.iter().any(|f| *f)
    }

    /// Largest total thrust of the four rotors, N (what full throttle asks for).
    pub fn max_total_thrust_n(&self) -> f32 {
        4.0 * self.rotor_max_thrust_n
    }

    /// One physics step of the onboard controller and motors: takes the stick input and the body's
    /// pose and angular velocity, returns the wrench the rotors apply during this step.
    pub fn step(&mut self, stick: &Stick, world_from_body: Quat, angvel_world: Vec3) -> Wrench {
        let stick = stick.clamped();
        let (roll, pitch) = roll_pitch_from_rotation(world_from_body);
        let rates = world_from_body.inverse() * angvel_world;

        // Angle mode: roll/pitch sticks are angles, the yaw stick a rate, throttle the collective.
        let roll_des = stick.roll * self.max_tilt_rad;
        let pitch_des = stick.pitch * self.max_tilt_rad;
        let yaw_rate_des = stick.yaw_rate * self.max_yaw_rate_rad_s;
        let collective_n = stick.collective_thrust_n(self.max_total_thrust_n());
        let angular_accel = Vec3::new(
            self.attitude_kp * (roll_des - roll) - self.attitude_kd * rates.x,
            self.attitude_kp * (pitch_des - pitch) - self.attitude_kd * rates.y,
            self.yaw_rate_kp * (yaw_rate_des - rates.z),
        );
        // Gyroscopic compensation, as a real attitude controller would apply.
        let inertia = self.inertia_kg_m2;
        let torque_des = inertia * angular_accel + rates.cross(inertia * rates);

        // Mixer: invert thrust/torque allocation of the X frame (its rows are orthogonal).
        let d = self.arm_axis_m;
        let k = self.yaw_moment_per_thrust_m.max(1e-6);
        let mut command = [0.0f32; 4];
        for (i, &(sx, sy, spin)) in ROTORS.iter().enumerate() {
            let f = collective_n / 4.0 + sy * torque_des.x / (4.0 * d)
                - sx * torque_des.y / (4.0 * d)
                + spin * torque_des.z / (4.0 * k);
            command[i] = f.clamp(self.rotor_min_thrust_n, self.rotor_max_thrust_n);
        }
        // Motor lag (exact discretization of a first-order system).
        for (thrust, cmd) in self.rotor_thrust_n.iter_mut().zip(command) {
            *thrust += (cmd - *thrust) * self.motor_blend;
        }
        for (thrust, failed) in self.rotor_thrust_n.iter_mut().zip(self.failed_rotors) {
            if failed {
                *thrust = 0.0;
            }
        }

        // What the rotors actually produce, body frame, then world frame.
        let mut total = 0.0;
        let mut torque_body = Vec3::ZERO;
        for (&f, &(sx, sy, spin)) in self.rotor_thrust_n.iter().zip(ROTORS.iter()) {
            total += f;
            // r × (0, 0, f) with r = (sx d, sy d, 0), plus the rotor's reaction torque.
            torque_body += Vec3::new(
                sy * d * f,
                -sx * d * f,
                spin * self.yaw_moment_per_thrust_m * f,
            );
        }
        Wrench {
            force_n: world_from_body * Vec3::new(0.0, 0.0, total),
            torque_n_m: world_from_body * torque_body,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quad() -> Quadrotor {
        Quadrotor::new(&DroneConfig::default(), 0.005, 2.45)
    }

    #[test]
    fn level_stick_gives_pure_collective() {
        let mut q = quad();
        let hover = Stick {
            roll: 0.0,
            pitch: 0.0,
            yaw_rate: 0.0,
            throttle: 9.81 / 14.0 - 1.0,
        };
        let mut w = q.step(&hover, Quat::IDENTITY, Vec3::ZERO);
        for _ in 0..400 {
            w = q.step(&hover, Quat::IDENTITY, Vec3::ZERO);
        }
        assert!((w.force_n.z - 9.81).abs() < 1e-3, "{:?}", w.force_n);
        assert!(w.torque_n_m.length() < 1e-4);
    }

    #[test]
    fn pitch_stick_makes_pitch_torque() {
        let mut q = quad();
        let stick = Stick {
            roll: 0.0,
            pitch: 0.5,
            yaw_rate: 0.0,
            throttle: 0.0,
        };
        let mut w = q.step(&stick, Quat::IDENTITY, Vec3::ZERO);
        for _ in 0..5 {
            w = q.step(&stick, Quat::IDENTITY, Vec3::ZERO);
        }
        assert!(w.torque_n_m.y > 0.0, "{:?}", w.torque_n_m);
        assert!(w.torque_n_m.x.abs() < 1e-4);
    }

    #[test]
    fn motors_lag_behind_commands() {
        let mut q = quad();
        let full = Stick {
            roll: 0.0,
            pitch: 0.0,
            yaw_rate: 0.0,
            throttle: 1.0,
        };
        q.step(&full, Quat::IDENTITY, Vec3::ZERO);
        let after_one = q.rotor_thrust_n()[0];
        assert!(after_one > 2.45 && after_one < 3.5, "{after_one}");
    }
}
