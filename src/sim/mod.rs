//! The physics: N quadrotors and one payload as rapier3d rigid bodies, each cable a rope joint
//! (taut at its length, slack below it), seeded wind and sensor noise, a fixed time step and no
//! wall clock. `Simulation` is one episode's world.

pub mod fault;
mod probe;
pub mod quadrotor;
pub mod rng;
pub mod state;
pub mod stick;
pub mod wind;

use crate::scenario::layout::{self, hover_layout_with, HoverLayout};
use crate::scenario::Scenario;
use quadrotor::Quadrotor;
use rand_chacha::ChaCha8Rng;
use rapier3d::glamx::{Quat, Vec3};
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};
use state::{attitude_from_rotation, DroneState, PayloadState, TeamState};
pub use stick::Stick;
use wind::Wind;

/// The version of the simulation's arithmetic: what a physics step computes, bit for bit, from
/// a scenario and a seed. A change that alters any step's bits bumps it; a recording stores the
/// version that made it, and a replay by another version is refused by name instead of reported
/// as a divergence. Recordings made before the version was stored are version 1.
///
/// Version 2: two drones also collide when the contact solver pushed them apart without their
/// spheres overlapping (version 1 missed those crashes; see `check_termination`).
pub const SIMULATION_VERSION: u32 = 2;

/// Why an episode ended. Every end has a reason; none is a panic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(tag = "reason", rename_all = "snake_case")]
pub enum Termination {
    /// The episode's time ran out.
    Timeout,
    /// The carried point held at the goal and the scenario stops on success.
    Success,
    /// A body left the flight volume.
    OutOfBounds {
        /// "drone 2" or "payload".
        body: String,
    },
    /// A drone hit the ground faster than the crash speed.
    CrashGround {
        /// The drone's index.
        drone: usize,
        /// Its speed at impact, m/s.
        speed_m_s: f32,
    },
    /// Two drones touched.
    CrashCollision {
        /// One drone.
        a: usize,
        /// The other.
        b: usize,
    },
    /// A drone tilted past 80°: control is lost.
    Flipped {
        /// The drone's index.
        drone: usize,
    },
    /// A state or action value became NaN or infinite.
    NonFinite {
        /// What was not finite.
        what: String,
    },
    /// The session was stopped from outside (Ctrl-C, SIGTERM, a reset, a panic).
    Interrupted {
        /// Why.
        why: String,
    },
}

impl Termination {
    /// A short name for tables and JSON (`timeout`, `crash_ground`, ...).
    pub fn name(&self) -> &'static str {
        match self {
            Termination::Timeout => "timeout",
            Termination::Success => "success",
            Termination::OutOfBounds { .. } => "out_of_bounds",
            Termination::CrashGround { .. } => "crash_ground",
            Termination::CrashCollision { .. } => "crash_collision",
            Termination::Flipped { .. } => "flipped",
            Termination::NonFinite { .. } => "non_finite",
            Termination::Interrupted { .. } => "interrupted",
        }
    }

    /// Whether this end is a failure of the flight (crash, loss, numerical blow-up).
    pub fn is_failure(&self) -> bool {
        !matches!(
            self,
            Termination::Timeout | Termination::Success | Termination::Interrupted { .. }
        )
    }
}

/// The physical parameters one episode flies with (nominal, or randomized from the scenario).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct EpisodeParams {
    /// Each drone's mass, kg.
    pub drone_masses_kg: Vec<f32>,
    /// The payload's mass, kg (0 without one).
    pub payload_mass_kg: f32,
    /// The cables' length, m.
    pub cable_length_m: f32,
}

impl EpisodeParams {
    /// The parameters for an episode seeded with `seed`: nominal, or drawn when randomization is on.
    pub fn draw(s: &Scenario, seed: u64) -> EpisodeParams {
        let n = s.team.drones;
        let mut p = EpisodeParams {
            drone_masses_kg: vec![s.drone.mass_kg; n],
            payload_mass_kg: if s.payload.enabled {
                s.payload.mass_kg
            } else {
                0.0
            },
            cable_length_m: s.cable.length_m,
        };
        if s.randomization.enabled {
            let r = &s.randomization;
            let mut rng = rng::stream(seed, rng::Stream::Randomization);
            let mut spread = |x: f32, f: f32| x * (1.0 + rng::uniform(&mut rng, -f, f));
            for m in &mut p.drone_masses_kg {
                *m = spread(*m, r.drone_mass_fraction);
            }
            p.payload_mass_kg = spread(p.payload_mass_kg, r.payload_mass_fraction);
            p.cable_length_m = spread(p.cable_length_m, r.cable_length_fraction);
        }
        p
    }
}

/// Where the cables attach, for computing swing angles from a state.
#[derive(Debug, Clone, PartialEq)]
pub struct CableGeometry {
    /// Anchor on each drone, drone frame, m.
    pub drone_anchor_m: Vec3,
    /// Anchor of each cable on the payload, payload frame, m.
    pub payload_anchors_m: Vec<Vec3>,
    /// Cable length, m.
    pub length_m: f32,
}

impl CableGeometry {
    /// The nominal cable geometry of a scenario (randomized episodes may differ in length).
    pub fn nominal(s: &Scenario) -> Result<CableGeometry, String> {
        Ok(CableGeometry {
            drone_anchor_m: Vec3::from_array(s.cable.drone_attachment_m),
            payload_anchors_m: layout::hover_layout(s)?.payload_anchors_m,
            length_m: s.cable.length_m,
        })
    }
}

/// An error that prevents a simulation from being built.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The scenario's geometry does not close (a cable cannot reach).
    #[error("scenario geometry: {0}")]
    Geometry(String),
    /// The action slice does not have one stick input per drone.
    #[error("expected {expected} stick inputs, got {got}")]
    ActionCount {
        /// Drones in the team.
        expected: usize,
        /// Sticks given.
        got: usize,
    },
}

struct DroneBody {
    body: RigidBodyHandle,
    /// Its collision sphere, for asking the narrow phase whether two drones touched.
    collider: ColliderHandle,
    quad: Quadrotor,
}

/// One episode's world: bodies, cables, wind, noise and the clock (a step counter).
pub struct Simulation {
    world: PhysicsWorld,
    drones: Vec<DroneBody>,
    payload: Option<RigidBodyHandle>,
    cables: Vec<ImpulseJointHandle>,
    geometry: CableGeometry,
    layout: HoverLayout,
    params: EpisodeParams,
    wind: Wind,
    noise_rng: ChaCha8Rng,
    scenario: Scenario,
    physics_steps_per_control: u32,
    physics_step: u64,
    termination: Option<Termination>,
    /// Failures still to come, in time order.
    pending_faults: Vec<fault::Fault>,
    /// Drones that can no longer fly (rotor or power lost): left out of the crash checks.
    lost: Vec<bool>,
    /// Whether each drone's cable still holds the payload.
    attached: Vec<bool>,
    /// Drones whose observation is frozen: until when, and what it shows.
    frozen: Vec<Option<(f64, DroneState)>>,
    /// What happened since the last [`Simulation::take_events`].
    events: Vec<SimEvent>,
    /// Whether the payload has touched the ground.
    payload_touched_ground: bool,
    /// Drones whose rotors a fixed force replaces (`skyhaul validate`'s statics).
    held_forces: Vec<Option<Vec3>>,
    /// The flying drones' positions, refilled by every physics step's collision check (kept to
    /// spare an allocation per step).
    flying_positions: Vec<(usize, Vec3)>,
}

/// Something that happened to the team: a failure or a cable released.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct SimEvent {
    /// Simulated time, s.
    pub time_s: f64,
    /// The drone.
    pub drone: usize,
    /// `fault` (with the fault) or `released` (the drone let go of its cable).
    pub event: String,
    /// The fault, for `fault` events.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fault: Option<fault::FaultKind>,
}

impl Simulation {
    /// Builds the world of an episode seeded with `seed`: the team hovering in formation, the
    /// payload hanging still, the wind at its first sample.
    pub fn new(s: &Scenario, seed: u64) -> Result<Simulation, SimError> {
        let params = EpisodeParams::draw(s, seed);
        let layout = hover_layout_with(s, params.cable_length_m).map_err(SimError::Geometry)?;
        let mut world = PhysicsWorld::new();
        world.gravity = Vec3::new(0.0, 0.0, -s.world.gravity_m_s2);
        world.integration_parameters.dt = s.world.physics_dt_s;
        world.integration_parameters.num_solver_iterations = s.world.solver_iterations;

        // The ground: a fixed slab whose top is z = 0.
        world.insert(
            RigidBodyBuilder::fixed().translation(Vec3::new(0.0, 0.0, -0.5)),
            ColliderBuilder::cuboid(200.0, 200.0, 0.5),
        );

        let n = s.team.drones;
        let g = s.world.gravity_m_s2;
        // In hover each drone carries its own weight and a share of the payload.
        let payload_share_kg = params.payload_mass_kg / n as f32;
        let mut drones = Vec::with_capacity(n);
        for i in 0..n {
            let mass = params.drone_masses_kg[i];
            let inertia = Vec3::from_array(s.drone.inertia_kg_m2);
            let (body, collider) = world.insert(
                RigidBodyBuilder::dynamic()
                    .translation(layout.drone_positions_m[i])
                    .additional_mass_properties(MassProperties::new(Vec3::ZERO, mass, inertia))
                    .gyroscopic_forces_enabled(true)
                    .can_sleep(false),
                ColliderBuilder::ball(s.drone.collision_radius_m).density(0.0),
            );
            let hover_rotor_n = (mass + payload_share_kg) * g / 4.0;
            drones.push(DroneBody {
                body,
                collider,
                quad: Quadrotor::new(&s.drone, s.world.physics_dt_s, hover_rotor_n),
            });
        }

        let mut cables = Vec::new();
        let mut payload = None;
        let drone_anchor_m = Vec3::from_array(s.cable.drone_attachment_m);
        if let Some(start) = layout.payload_position_m {
            let m = params.payload_mass_kg;
            let [sx, sy, sz] = s.payload.size_m;
            // Solid box inertia.
            let inertia =
                Vec3::new(sy * sy + sz * sz, sx * sx + sz * sz, sx * sx + sy * sy) * (m / 12.0);
            let (body, _) = world.insert(
                RigidBodyBuilder::dynamic()
                    .translation(start)
                    .additional_mass_properties(MassProperties::new(Vec3::ZERO, m, inertia))
                    .can_sleep(false),
                ColliderBuilder::cuboid(sx / 2.0, sy / 2.0, sz / 2.0).density(0.0),
            );
            for (i, d) in drones.iter().enumerate() {
                let rope = RopeJointBuilder::new(params.cable_length_m)
                    .local_anchor1(drone_anchor_m)
                    .local_anchor2(layout.payload_anchors_m[i])
                    .contacts_enabled(true);
                cables.push(world.insert_impulse_joint(d.body, body, rope));
            }
            payload = Some(body);
        }
        let geometry = CableGeometry {
            drone_anchor_m,
            payload_anchors_m: layout.payload_anchors_m.clone(),
            length_m: params.cable_length_m,
        };
        Ok(Simulation {
            world,
            drones,
            payload,
            cables,
            geometry,
            layout,
            params,
            wind: Wind::new(&s.wind, seed, s.world.physics_dt_s),
            noise_rng: rng::stream(seed, rng::Stream::SensorNoise),
            scenario: s.clone(),
            physics_steps_per_control: s.physics_steps_per_control(),
            physics_step: 0,
            termination: None,
            pending_faults: fault::draw_faults(s, seed),
            lost: vec![false; n],
            attached: vec![s.payload.enabled; n],
            frozen: vec![None; n],
            events: Vec::new(),
            payload_touched_ground: false,
            held_forces: vec![None; n],
            flying_positions: Vec::with_capacity(n),
        })
    }

    /// The failures still to come this episode (drawn from its seed), in time order.
    pub fn pending_faults(&self) -> &[fault::Fault] {
        &self.pending_faults
    }

    /// Whether drone `i` can no longer fly.
    pub fn is_lost(&self, i: usize) -> bool {
        self.lost[i]
    }

    /// Whether drone `i`'s cable still holds the payload.
    pub fn is_attached(&self, i: usize) -> bool {
        self.attached[i]
    }

    /// Whether the payload has touched the ground this episode.
    pub fn payload_touched_ground(&self) -> bool {
        self.payload_touched_ground
    }

    /// What happened since the last call (failures, released cables).
    pub fn take_events(&mut self) -> Vec<SimEvent> {
        std::mem::take(&mut self.events)
    }

    /// Drone `drone` fails now (`kind`); returns false (and does nothing) for a drone that is
    /// not in the team.
    pub fn inject(&mut self, drone: usize, kind: fault::FaultKind) -> bool {
        if drone >= self.drones.len() {
            return false;
        }
        let now = self.time_s();
        match kind {
            fault::FaultKind::Rotor { rotor } => {
                self.drones[drone].quad.fail_rotor(rotor.min(3));
                self.lost[drone] = true;
            }
            fault::FaultKind::Power => {
                for r in 0..4 {
                    self.drones[drone].quad.fail_rotor(r);
                }
                self.lost[drone] = true;
            }
            fault::FaultKind::Cable => self.detach(drone),
            fault::FaultKind::Sensor { duration_s } => {
                let shown = self.true_state().drones[drone];
                self.frozen[drone] = Some((now + duration_s as f64, shown));
            }
        }
        self.events.push(SimEvent {
            time_s: now,
            drone,
            event: "fault".into(),
            fault: Some(kind),
        });
        true
    }

    /// Drone `drone` lets go of its cable (a command of the controller: a drone that cannot fly
    /// would drag the payload down). Nothing happens if it holds none.
    pub fn release(&mut self, drone: usize) {
        if drone < self.drones.len() && self.attached[drone] {
            self.detach(drone);
            self.events.push(SimEvent {
                time_s: self.time_s(),
                drone,
                event: "released".into(),
                fault: None,
            });
        }
    }

    fn detach(&mut self, drone: usize) {
        if self.attached[drone] {
            self.attached[drone] = false;
            self.world.impulse_joints.remove(self.cables[drone], true);
        }
    }

    /// Simulated time since the start, s (step count × step: no wall clock).
    pub fn time_s(&self) -> f64 {
        // Through whole nanoseconds, so that times print as the round numbers they are.
        let dt_ns = (self.scenario.world.physics_dt_s as f64 * 1e9).round();
        self.physics_step as f64 * dt_ns * 1e-9
    }

    /// Physics steps taken so far.
    pub fn physics_steps(&self) -> u64 {
        self.physics_step
    }

    /// The scenario this world was built from.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The physical parameters of this episode.
    pub fn params(&self) -> &EpisodeParams {
        &self.params
    }

    /// The start geometry of this episode.
    pub fn layout(&self) -> &HoverLayout {
        &self.layout
    }

    /// Cable anchors and length, for swing angles.
    pub fn cable_geometry(&self) -> &CableGeometry {
        &self.geometry
    }

    /// The wind velocity now, m/s.
    pub fn wind_m_s(&self) -> Vec3 {
        self.wind.velocity_m_s()
    }

    /// Why the episode ended, if it has.
    pub fn termination(&self) -> Option<&Termination> {
        self.termination.as_ref()
    }

    /// Each rotor's thrust now, per drone, N.
    pub fn rotor_thrusts_n(&self) -> Vec<[f32; 4]> {
        self.drones
            .iter()
            .map(|d| d.quad.rotor_thrust_n())
            .collect()
    }

    /// Distance between each cable's two anchors, m (equal to the length when taut).
    pub fn cable_spans_m(&self) -> Vec<f32> {
        let Some(p) = self.payload else {
            return Vec::new();
        };
        let payload = &self.world.bodies[p];
        self.drones
            .iter()
            .enumerate()
            .map(|(i, d)| {
                let drone = &self.world.bodies[d.body];
                let a = drone.position() * self.geometry.drone_anchor_m;
                let b = payload.position() * self.geometry.payload_anchors_m[i];
                (a - b).length()
            })
            .collect()
    }

    /// Whether each cable is taut (stretched to within 1 mm of its length).
    pub fn cables_taut(&self) -> Vec<bool> {
        self.cable_spans_m()
            .iter()
            .map(|&s| s >= self.geometry.length_m - 1e-3)
            .collect()
    }

    /// The true state, world frame.
    pub fn true_state(&self) -> TeamState {
        let drones = self
            .drones
            .iter()
            .map(|d| {
                let b = &self.world.bodies[d.body];
                let rot = *b.rotation();
                DroneState {
                    position_m: b.translation(),
                    velocity_m_s: b.linvel(),
                    attitude_rad: attitude_from_rotation(rot),
                    body_rates_rad_s: rot.inverse() * b.angvel(),
                }
            })
            .collect();
        let payload = self.payload.map(|p| {
            let b = &self.world.bodies[p];
            PayloadState {
                position_m: b.translation(),
                velocity_m_s: b.linvel(),
                attitude_rad: attitude_from_rotation(*b.rotation()),
            }
        });
        TeamState { drones, payload }
    }

    /// What the controllers see: the true state plus seeded Gaussian sensor noise. Each call
    /// draws fresh noise, so call it once per control step.
    pub fn observe(&mut self) -> TeamState {
        let mut state = self.true_state();
        let n = &self.scenario.sensor_noise;
        if !n.enabled {
            self.freeze(&mut state);
            return state;
        }
        let rng = &mut self.noise_rng;
        let mut noisy = |v: &mut Vec3, std: f32| {
            *v += Vec3::new(
                rng::standard_normal(rng),
                rng::standard_normal(rng),
                rng::standard_normal(rng),
            ) * std;
        };
        let att = n.attitude_std_deg.to_radians();
        let rate = n.rate_std_deg_s.to_radians();
        for d in &mut state.drones {
            noisy(&mut d.position_m, n.position_std_m);
            noisy(&mut d.velocity_m_s, n.velocity_std_m_s);
            noisy(&mut d.attitude_rad, att);
            noisy(&mut d.body_rates_rad_s, rate);
        }
        if let Some(p) = &mut state.payload {
            noisy(&mut p.position_m, n.position_std_m);
            noisy(&mut p.velocity_m_s, n.velocity_std_m_s);
            noisy(&mut p.attitude_rad, att);
        }
        self.freeze(&mut state);
        state
    }

    /// A frozen sensor shows what it showed when it froze (the noise is still drawn, so the
    /// other drones' noise does not shift).
    fn freeze(&mut self, state: &mut TeamState) {
        let now = self.time_s();
        for (i, f) in self.frozen.iter_mut().enumerate() {
            match f {
                Some((until, _)) if now >= *until => *f = None,
                Some((_, shown)) => state.drones[i] = *shown,
                None => {}
            }
        }
    }

    /// Holds `sticks` (one per drone) for one control period. Returns the termination if the
    /// episode ended during it (then the remaining physics steps are not taken).
    pub fn step_control(&mut self, sticks: &[Stick]) -> Result<Option<Termination>, SimError> {
        if sticks.len() != self.drones.len() {
            return Err(SimError::ActionCount {
                expected: self.drones.len(),
                got: sticks.len(),
            });
        }
        if self.termination.is_some() {
            return Ok(self.termination.clone());
        }
        if let Some(i) = sticks.iter().position(|s| !s.is_finite()) {
            self.termination = Some(Termination::NonFinite {
                what: format!("action of drone {i}"),
            });
            return Ok(self.termination.clone());
        }
        for _ in 0..self.physics_steps_per_control {
            self.physics_step_with(sticks);
            if self.termination.is_some() {
                break;
            }
        }
        Ok(self.termination.clone())
    }

    /// One physics step with the sticks held.
    fn physics_step_with(&mut self, sticks: &[Stick]) {
        while let Some(f) = self.pending_faults.first().copied() {
            if f.at_s > self.time_s() {
                break;
            }
            self.pending_faults.remove(0);
            self.inject(f.drone, f.kind);
        }
        let wind = self.wind.velocity_m_s();
        let drone_drag = self.scenario.drone.drag_n_s_per_m;
        for ((d, stick), held) in self.drones.iter_mut().zip(sticks).zip(&self.held_forces) {
            let body = &mut self.world.bodies[d.body];
            let mut wrench = d.quad.step(stick, *body.rotation(), body.angvel());
            if let Some(force_n) = *held {
                wrench = quadrotor::Wrench {
                    force_n,
                    torque_n_m: Vec3::ZERO,
                };
            }
            let drag = (wind - body.linvel()) * drone_drag;
            body.reset_forces(false);
            body.reset_torques(false);
            body.add_force(wrench.force_n + drag, true);
            body.add_torque(wrench.torque_n_m, true);
        }
        if let Some(p) = self.payload {
            let body = &mut self.world.bodies[p];
            let drag = (wind - body.linvel()) * self.scenario.payload.drag_n_s_per_m;
            body.reset_forces(false);
            body.add_force(drag, true);
        }
        self.world.step();
        self.wind.step();
        self.physics_step += 1;
        self.termination = self.check_termination();
    }

    /// Non-finite values, leaving the bounds, ground crashes, drone collisions, flips (of the
    /// drones that still fly); notes when the payload touches the ground.
    fn check_termination(&mut self) -> Option<Termination> {
        if let Some(p) = self.payload.filter(|_| !self.payload_touched_ground) {
            // Its lowest point, whatever its attitude, within 2 cm of the ground (once noted,
            // it stays noted: not looked at again).
            let b = &self.world.bodies[p];
            let [sx, sy, sz] = self.scenario.payload.size_m.map(|x| 0.5 * x);
            let r = *b.rotation();
            let reach = (r * Vec3::X).z.abs() * sx
                + (r * Vec3::Y).z.abs() * sy
                + (r * Vec3::Z).z.abs() * sz;
            if b.translation().z - reach <= 0.02 {
                self.payload_touched_ground = true;
            }
        }
        let w = &self.scenario.world;
        let lo = Vec3::from_array(w.bounds_min_m);
        let hi = Vec3::from_array(w.bounds_max_m);
        let radius = self.scenario.drone.collision_radius_m;
        let finite = |b: &RigidBody| {
            b.translation().is_finite()
                && b.linvel().is_finite()
                && b.angvel().is_finite()
                && b.rotation().is_finite()
        };
        if !self.world.quarantine().is_empty() {
            return Some(Termination::NonFinite {
                what: "physics engine quarantined a body".into(),
            });
        }
        let positions = &mut self.flying_positions;
        positions.clear();
        for (i, d) in self.drones.iter().enumerate() {
            let b = &self.world.bodies[d.body];
            if !finite(b) {
                return Some(Termination::NonFinite {
                    what: format!("state of drone {i}"),
                });
            }
            // A drone that can no longer fly falls: its crash is the failure, not the episode's.
            if self.lost[i] {
                continue;
            }
            let p = b.translation();
            if p.z - radius <= 0.02 {
                let speed = b.linvel().length();
                if speed > w.crash_speed_m_s {
                    return Some(Termination::CrashGround {
                        drone: i,
                        speed_m_s: speed,
                    });
                }
            }
            if p.cmplt(lo).any() || p.cmpgt(hi).any() {
                return Some(Termination::OutOfBounds {
                    body: format!("drone {i}"),
                });
            }
            // Body z axis pointing less than cos(80°) up: lost.
            if (*b.rotation() * Vec3::Z).z < 0.1736 {
                return Some(Termination::Flipped { drone: i });
            }
            positions.push((i, p));
        }
        // Two drones collide when their spheres overlap, or when the contact solver had to push
        // them apart: at a coarse step its speculative contacts stop two spheres closing fast at
        // touching distance (a gap of ~10 µm at 10 ms), so overlap alone would miss the crash.
        let near = 2.0 * radius + self.world.integration_parameters.prediction_distance();
        let (world, drones) = (&self.world, &self.drones);
        let pushed_apart = |a: usize, b: usize| {
            world
                .contact_pair(drones[a].collider, drones[b].collider)
                .is_some_and(|pair| pair.total_impulse_magnitude() > 0.0)
        };
        for (k, &(a, pa)) in positions.iter().enumerate() {
            for &(b, pb) in &positions[k + 1..] {
                let gap = pa.distance(pb);
                if gap < 2.0 * radius || (gap < near && pushed_apart(a, b)) {
                    return Some(Termination::CrashCollision { a, b });
                }
            }
        }
        if let Some(p) = self.payload {
            let b = &self.world.bodies[p];
            if !finite(b) {
                return Some(Termination::NonFinite {
                    what: "state of the payload".into(),
                });
            }
            let pos = b.translation();
            if pos.cmplt(lo).any() || pos.cmpgt(hi).any() {
                return Some(Termination::OutOfBounds {
                    body: "payload".into(),
                });
            }
        }
        None
    }

    /// Puts the team in a state (position, velocity, attitude, rates per body), for tests and
    /// for starting from a recorded state. Rotor thrusts keep their values.
    pub fn set_state(&mut self, state: &TeamState) {
        for (d, s) in self.drones.iter().zip(&state.drones) {
            let b = &mut self.world.bodies[d.body];
            let rot = state::rotation_from_attitude(s.attitude_rad);
            b.set_position(Pose::from_parts(s.position_m, rot), true);
            b.set_linvel(s.velocity_m_s, true);
            b.set_angvel(rot * s.body_rates_rad_s, true);
        }
        if let (Some(h), Some(s)) = (self.payload, &state.payload) {
            let b = &mut self.world.bodies[h];
            b.set_position(
                Pose::from_parts(s.position_m, state::rotation_from_attitude(s.attitude_rad)),
                true,
            );
            b.set_linvel(s.velocity_m_s, true);
        }
    }

    /// Number of cables (one per drone when there is a payload, else none).
    pub fn cable_count(&self) -> usize {
        self.cables.len()
    }

    /// Rotation of drone `i` (world_from_body).
    pub fn drone_rotation(&self, i: usize) -> Quat {
        *self.world.bodies[self.drones[i].body].rotation()
    }
}
