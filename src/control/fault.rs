//! Detecting a failed drone from what the controllers observe (no privileged flag): each
//! drone's vertical acceleration against what its last throttle predicts, its body rates, and
//! whether its observation still changes. The residual `e = a_observed − a_predicted` of a
//! healthy carrier is about the pull of its cable (its payload share × g / its mass, downward);
//! a drone without thrust falls (`e` ≈ −its commanded thrust / mass), one that lost a rotor
//! tumbles, and one whose cable snapped no longer feels the payload (`e` ≈ 0).

use super::Stick;
use crate::scenario::Scenario;
use crate::sim::state::TeamState;
use rapier3d::glamx::Vec3;

/// Why a drone was declared failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FailureCause {
    /// It falls while commanding thrust.
    NoThrust,
    /// Its body rates or tilt are far beyond what any command asks.
    Tumbling,
    /// It no longer carries its share of the payload.
    NoCableLoad,
    /// Its observation stopped changing.
    FrozenSensor,
}

impl FailureCause {
    /// As recorded: `no thrust`, `tumbling`, `no cable load`, `frozen sensor`.
    pub fn name(&self) -> &'static str {
        match self {
            FailureCause::NoThrust => "no thrust",
            FailureCause::Tumbling => "tumbling",
            FailureCause::NoCableLoad => "no cable load",
            FailureCause::FrozenSensor => "frozen sensor",
        }
    }

    /// Whether the drone can no longer fly (then it lets go of its cable).
    pub fn grounds_the_drone(&self) -> bool {
        matches!(self, FailureCause::NoThrust | FailureCause::Tumbling)
    }
}

/// Steps after the start (or a reset) before anything is judged: the filters settle.
const WARMUP_STEPS: u32 = 10;
/// Steps a sign must persist: the detection time is bounded by the filter and this count.
const FAST_STEPS: u32 = 3;
const TUMBLE_STEPS: u32 = 2;
const CABLE_STEPS: u32 = 8;
const FROZEN_STEPS: u32 = 3;
/// Steps after a drone is declared failed in which the others' load checks rest: a failing
/// drone yanks the payload and every cable's pull swings (measured: a rotor failure's tumble
/// pulled the leader's residual past the no-thrust line).
const SETTLE_STEPS: u32 = 20;
/// Body rate beyond any commanded motion, rad/s, and tilt, rad (the stick's limit is 30°).
const TUMBLE_RATE_RAD_S: f32 = 5.0;
const TUMBLE_TILT_RAD: f32 = 1.05;

/// The per-drone check.
#[derive(Debug, Clone)]
pub struct FaultMonitor {
    dt_s: f32,
    gravity_m_s2: f32,
    drone_mass_kg: f32,
    max_thrust_n: f32,
    /// Each drone's payload share × g / its mass: the cable's pull in hover, m/s².
    cable_pull_m_s2: Vec<f32>,
    sensor_noise: bool,
    /// Below this height the payload rests on the ground (its cables may go slack): no load
    /// check then, m.
    payload_rest_z_m: f32,
    steps: u32,
    previous: Vec<Option<crate::sim::state::DroneState>>,
    fast: Vec<f32>,
    slow: Vec<f32>,
    counts: Vec<[u32; 4]>,
    declared: Vec<bool>,
    /// Steps left in which the load checks rest (after a declared failure).
    settling: u32,
}

impl FaultMonitor {
    /// The monitor of a scenario's team (all carrying equal shares).
    pub fn new(s: &Scenario) -> FaultMonitor {
        let n = s.team.drones;
        let pull = s.equal_payload_share_kg() * s.world.gravity_m_s2 / s.drone.mass_kg;
        FaultMonitor {
            dt_s: s.world.control_dt_s,
            gravity_m_s2: s.world.gravity_m_s2,
            drone_mass_kg: s.drone.mass_kg,
            max_thrust_n: s.drone.max_total_thrust_n(),
            cable_pull_m_s2: vec![pull; n],
            sensor_noise: s.sensor_noise.enabled,
            payload_rest_z_m: 0.5 * s.payload.size_m[2] + 0.2,
            steps: 0,
            previous: vec![None; n],
            fast: vec![-pull; n],
            slow: vec![-pull; n],
            counts: vec![[0; 4]; n],
            declared: vec![false; n],
            settling: 0,
        }
    }

    /// Drone `i` now carries `share_kg` of the payload (after the team re-formed).
    pub fn set_share(&mut self, i: usize, share_kg: f32) {
        self.cable_pull_m_s2[i] = share_kg * self.gravity_m_s2 / self.drone_mass_kg;
    }

    /// Looks at a new observation, given the sticks of the step that led to it; returns the
    /// drones newly declared failed. With `judge` false it only follows the flight (its filters
    /// stay warm) and declares nothing.
    pub fn observe(
        &mut self,
        state: &TeamState,
        last_sticks: &[Stick],
        judge: bool,
    ) -> Vec<(usize, FailureCause)> {
        self.steps += 1;
        self.settling = self.settling.saturating_sub(1);
        let settling = self.settling > 0;
        let airborne = state
            .payload
            .as_ref()
            .is_some_and(|p| p.position_m.z > self.payload_rest_z_m);
        let mut found = Vec::new();
        for (i, d) in state.drones.iter().enumerate() {
            let previous = self.previous[i].replace(*d);
            if self.declared[i] {
                continue;
            }
            let (Some(prev), Some(stick)) = (previous, last_sticks.get(i)) else {
                continue;
            };
            // The vertical acceleration the command predicts, cable left out.
            let thrust = stick.collective_thrust_n(self.max_thrust_n);
            let up = (prev.attitude_rad.x.cos() * prev.attitude_rad.y.cos()).max(0.0);
            let predicted = thrust * up / self.drone_mass_kg - self.gravity_m_s2;
            let observed = (d.velocity_m_s.z - prev.velocity_m_s.z) / self.dt_s;
            let e = observed - predicted;
            self.fast[i] += 0.5 * (e - self.fast[i]);
            self.slow[i] += 0.15 * (e - self.slow[i]);
            if self.steps <= WARMUP_STEPS || !judge {
                continue;
            }
            let pull = self.cable_pull_m_s2[i];
            let tilt = (d.attitude_rad.x.cos() * d.attitude_rad.y.cos())
                .clamp(-1.0, 1.0)
                .acos();
            let frozen = self.sensor_noise
                && d.position_m == prev.position_m
                && d.velocity_m_s == prev.velocity_m_s;
            let signs = [
                !settling && self.fast[i] < -(pull + 0.8 * self.gravity_m_s2),
                Vec3::length(d.body_rates_rad_s) > TUMBLE_RATE_RAD_S || tilt > TUMBLE_TILT_RAD,
                !settling && airborne && pull > 0.5 && self.slow[i] > -0.35 * pull,
                frozen,
            ];
            let needed = [FAST_STEPS, TUMBLE_STEPS, CABLE_STEPS, FROZEN_STEPS];
            let causes = [
                FailureCause::NoThrust,
                FailureCause::Tumbling,
                FailureCause::NoCableLoad,
                FailureCause::FrozenSensor,
            ];
            for (count, sign) in self.counts[i].iter_mut().zip(signs) {
                *count = if sign { *count + 1 } else { 0 };
            }
            if let Some(k) = (0..3).find(|&k| self.counts[i][k] >= needed[k]) {
                self.declared[i] = true;
                self.settling = SETTLE_STEPS;
                found.push((i, causes[k]));
            } else if self.counts[i][3] == needed[3] {
                // A frozen sensor is reported once per freeze, not acted on: the drone flies.
                found.push((i, causes[3]));
            }
        }
        found
    }
}
