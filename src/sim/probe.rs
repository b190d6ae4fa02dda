//! Instruments for checking the physics (`skyhaul validate`): hold a drone still, move it on a
//! set path or drive it with a fixed force; read the bodies' mechanical energy. Flying never uses
//! them; they leave the simulated world as it is until called.

use super::Simulation;
use rapier3d::glamx::{Quat, Vec3};
use rapier3d::prelude::*;

impl Simulation {
    /// Holds drone `i` where it is, level: from now on it is moved only by
    /// [`Simulation::move_pinned_drone`] (a kinematic body: no force, torque or cable moves it,
    /// its rotors are ignored).
    pub fn pin_drone(&mut self, i: usize) {
        let b = &mut self.world.bodies[self.drones[i].body];
        let at = b.translation();
        b.set_body_type(RigidBodyType::KinematicPositionBased, true);
        b.set_position(Pose::from_parts(at, Quat::IDENTITY), true);
        b.set_linvel(Vec3::ZERO, true);
        b.set_angvel(Vec3::ZERO, true);
    }

    /// Where pinned drone `i` is at the end of the next physics step (rapier gives it the
    /// velocity that gets it there).
    pub fn move_pinned_drone(&mut self, i: usize, to_m: Vec3) {
        let b = &mut self.world.bodies[self.drones[i].body];
        b.set_next_kinematic_position(Pose::from_parts(to_m, Quat::IDENTITY));
    }

    /// The payload's angular velocity, world frame, rad/s (zero without a payload).
    pub fn payload_angvel_rad_s(&self) -> Vec3 {
        self.payload
            .map(|p| self.world.bodies[p].angvel())
            .unwrap_or(Vec3::ZERO)
    }

    /// Replaces drone `i`'s rotors with a constant world-frame force, N, and locks its
    /// rotation (the force acts at its centre; the cable's pull cannot turn it): a drone that
    /// holds exactly what a statics solution says it must.
    pub fn hold_drone_with_force(&mut self, i: usize, force_n: Vec3) {
        self.held_forces[i] = Some(force_n);
        let b = &mut self.world.bodies[self.drones[i].body];
        b.lock_rotations(true, true);
        b.set_angvel(Vec3::ZERO, true);
    }

    /// Kinetic plus gravitational potential energy of the dynamic bodies (drones that fly and
    /// the payload; pinned drones and the ground are left out), J, with z = 0 as the zero of
    /// potential energy.
    pub fn mechanical_energy_j(&self) -> f64 {
        let g = self.scenario.world.gravity_m_s2 as f64;
        let bodies = self
            .drones
            .iter()
            .map(|d| d.body)
            .chain(self.payload)
            .map(|h| &self.world.bodies[h])
            .filter(|b| b.is_dynamic());
        bodies
            .map(|b| {
                let m = b.mass() as f64;
                let v = b.linvel();
                // Angular momentum in the body's principal frame: ½ ωᵀ I ω.
                let props = b.mass_properties().local_mprops;
                let w_local =
                    (*b.rotation() * props.principal_inertia_local_frame).inverse() * b.angvel();
                let i = props.principal_inertia();
                let rot = 0.5
                    * (i.x * w_local.x * w_local.x
                        + i.y * w_local.y * w_local.y
                        + i.z * w_local.z * w_local.z) as f64;
                0.5 * m * v.length_squared() as f64 + rot + m * g * b.translation().z as f64
            })
            .sum()
    }
}
