//! `skyhaul validate`: the physics checked against answers known without the simulator —
//! closed forms (a pendulum's period, free fall, ballistic flight) and small independent
//! calculations (the payload's statics, the rotors' torque, an Ornstein–Uhlenbeck process's
//! statistics). Each check builds its own small world from a scenario, flies it, and compares
//! one measured number with its reference within a stated tolerance (the reasons are in
//! `docs/model.md`).
//!
//! The reference always comes from the scenario as stated; the simulator is built from the
//! scenario after `physics` has changed it (identity for the real check). A test hands in a
//! deliberately wrong world — a longer cable, a weaker gravity — and sees the checks fail.

pub mod cable;
pub mod energy;
pub mod flight;
pub mod pendulum;
pub mod statics;
pub mod wind;

use crate::scenario::Scenario;
use crate::sim::state::TeamState;
use crate::sim::{Simulation, Stick};
use rapier3d::glamx::Vec3;
use serde::Serialize;

/// One check's result.
#[derive(Debug, Clone, Serialize)]
pub struct Check {
    /// Short identifier (`pendulum_period_small_angle`, …).
    pub name: &'static str,
    /// The world it builds and what it measures.
    pub setup: String,
    /// Unit of `reference`, `simulated` and `tolerance`.
    pub unit: &'static str,
    /// What the law or the independent calculation gives.
    pub reference: f64,
    /// What the simulator gave.
    pub simulated: f64,
    /// Largest accepted |simulated − reference|, in `unit`.
    pub tolerance: f64,
    /// Whether |simulated − reference| ≤ tolerance (false for a non-finite value).
    pub passed: bool,
}

impl Check {
    fn new(
        name: &'static str,
        setup: impl Into<String>,
        unit: &'static str,
        reference: f64,
        simulated: f64,
        tolerance: f64,
    ) -> Check {
        let passed = simulated.is_finite() && (simulated - reference).abs() <= tolerance;
        Check {
            name,
            setup: setup.into(),
            unit,
            reference,
            simulated,
            tolerance,
            passed,
        }
    }

    /// A check with a tolerance relative to the reference (`fraction` of |reference|).
    fn relative(
        name: &'static str,
        setup: impl Into<String>,
        unit: &'static str,
        reference: f64,
        simulated: f64,
        fraction: f64,
    ) -> Check {
        Check::new(
            name,
            setup,
            unit,
            reference,
            simulated,
            fraction * reference.abs(),
        )
    }
}

/// How the simulated world may differ from the stated one: the identity for a real check; a
/// test passes a wrong physics (a longer cable) to see the checks fail.
pub type Physics<'a> = &'a dyn Fn(&mut Scenario);

/// Every check on the physics of `base` (its drone, payload, cable and gravity; wind only where
/// a check is about the wind).
pub fn run_all(base: &Scenario, physics: Physics) -> Vec<Check> {
    let mut checks = Vec::new();
    checks.extend(pendulum::checks(base, physics));
    checks.extend(statics::checks(base, physics));
    checks.extend(cable::checks(base, physics));
    checks.extend(flight::checks(base, physics));
    checks.extend(wind::checks(base, physics));
    checks.extend(energy::checks(base, physics));
    checks
}

/// The real physics: the scenario as stated.
pub fn as_stated(_: &mut Scenario) {}

/// `base` made into a world for checks: no wind, no sensor noise, no faults, no randomization,
/// one physics step per control step (so a step of the check is a physics step), large bounds
/// and a long episode.
fn quiet(base: &Scenario) -> Scenario {
    let mut s = base.clone();
    s.wind.enabled = false;
    s.sensor_noise.enabled = false;
    s.randomization.enabled = false;
    s.faults.clear();
    s.world.control_dt_s = s.world.physics_dt_s;
    s.world.bounds_min_m = [-100.0, -100.0, 0.0];
    s.world.bounds_max_m = [100.0, 100.0, 100.0];
    s.episode.duration_s = 1.0e6;
    s.team.start_position_m = [0.0, 0.0, 20.0];
    s
}

/// One drone carrying a point-like payload (a 2 cm cube, its cable on its centre): a simple
/// pendulum hangs from the drone's cable anchor.
fn point_payload(base: &Scenario) -> Scenario {
    let mut s = quiet(base);
    s.team.drones = 1;
    s.team.leader = 0;
    s.team.formation_offsets_m = vec![[0.0, 0.0, 0.0]];
    s.payload.enabled = true;
    s.payload.size_m = [0.02, 0.02, 0.02];
    s.payload.attachment_points_m = vec![[0.0, 0.0, 0.0]];
    s
}

/// [`point_payload`] without air drag, and its cable length, gravity and mass.
fn undamped_point_payload(base: &Scenario) -> (Scenario, f64, f64, f64) {
    let mut s = point_payload(base);
    s.payload.drag_n_s_per_m = 0.0;
    let (l, g, m) = (
        s.cable.length_m as f64,
        s.world.gravity_m_s2 as f64,
        s.payload.mass_kg as f64,
    );
    (s, l, g, m)
}

/// A simple pendulum's world: drone 0 held still, the payload released at rest `angle_rad`
/// from vertical (toward +x) on the simulated cable's length, so the cable is taut from the
/// start whatever the scenario says. Returns the world and the pivot.
fn released_pendulum(stated: &Scenario, physics: Physics, angle_rad: f32) -> (Simulation, Vec3) {
    let mut sim = build(stated, physics);
    sim.pin_drone(0);
    let hung = sim.cable_geometry().length_m;
    let top = pivot(&sim);
    let start = top + Vec3::new(angle_rad.sin(), 0.0, -angle_rad.cos()) * hung;
    let state = with_payload(&sim.true_state(), start, Vec3::ZERO);
    sim.set_state(&state);
    (sim, top)
}

/// One drone, no payload.
fn lone_drone(base: &Scenario) -> Scenario {
    let mut s = quiet(base);
    s.team.drones = 1;
    s.team.leader = 0;
    s.team.formation_offsets_m = vec![[0.0, 0.0, 0.0]];
    s.payload.enabled = false;
    s
}

/// `drones` in a regular polygon (the default triangle's slots for three), carrying the base
/// scenario's payload on its default anchors.
fn formation(base: &Scenario, drones: usize) -> Scenario {
    let mut s = quiet(base);
    s.team.drones = drones;
    s.team.leader = 0;
    if drones != base.team.drones {
        s.team.formation_offsets_m.clear();
    }
    s.payload.enabled = true;
    s.payload.attachment_points_m.clear();
    s
}

/// The simulator for `stated` as `physics` makes it (seed 1: the checks draw nothing).
fn build(stated: &Scenario, physics: Physics) -> Simulation {
    let mut s = stated.clone();
    physics(&mut s);
    Simulation::new(&s, 1).expect("a check's world is a valid scenario")
}

/// Where the cable hangs from on drone 0, world frame, m.
fn pivot(sim: &Simulation) -> Vec3 {
    let s = sim.true_state();
    s.drones[0].position_m + sim.cable_geometry().drone_anchor_m
}

/// The team's state with the payload moved to `position_m` and given `velocity_m_s`.
fn with_payload(state: &TeamState, position_m: Vec3, velocity_m_s: Vec3) -> TeamState {
    let mut s = state.clone();
    let p = s.payload.as_mut().expect("the check's world has a payload");
    p.position_m = position_m;
    p.velocity_m_s = velocity_m_s;
    s
}

/// Sticks that ask nothing of a pinned drone (it ignores them).
fn idle(n: usize) -> Vec<Stick> {
    vec![Stick::default(); n]
}

/// One physics step (the check's scenarios have one per control step).
fn step(sim: &mut Simulation, sticks: &[Stick]) {
    sim.step_control(sticks)
        .expect("one stick per drone in a check");
}

/// Times at which `x(t)` crosses zero going up, linearly interpolated between samples.
fn upward_crossings(samples: &[(f64, f64)]) -> Vec<f64> {
    samples
        .windows(2)
        .filter(|w| w[0].1 < 0.0 && w[1].1 >= 0.0)
        .map(|w| {
            let (t0, x0) = w[0];
            let (t1, x1) = w[1];
            t0 + (t1 - t0) * (-x0 / (x1 - x0))
        })
        .collect()
}

/// The mean period between the first and the last upward crossing (NaN with fewer than two).
fn mean_period(samples: &[(f64, f64)]) -> f64 {
    let c = upward_crossings(samples);
    if c.len() < 2 {
        return f64::NAN;
    }
    (c[c.len() - 1] - c[0]) / (c.len() - 1) as f64
}

/// A table of the checks for a terminal.
pub fn table(checks: &[Check]) -> String {
    let mut out = format!(
        "{:<34} {:>14} {:>14} {:>11} {:<8} {}\n",
        "check", "reference", "simulated", "tolerance", "unit", "result"
    );
    for c in checks {
        out += &format!(
            "{:<34} {:>14.6} {:>14.6} {:>11.6} {:<8} {}\n",
            c.name,
            c.reference,
            c.simulated,
            c.tolerance,
            c.unit,
            if c.passed { "pass" } else { "FAIL" }
        );
    }
    let failed = checks.iter().filter(|c| !c.passed).count();
    out += &format!(
        "{} checks, {} passed, {failed} failed\n",
        checks.len(),
        checks.len() - failed
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crossings_of_a_sine_give_its_period() {
        let samples: Vec<(f64, f64)> = (0..2000)
            .map(|k| {
                let t = k as f64 * 0.01;
                (t, (std::f64::consts::TAU * t / 2.5 + 0.3).sin())
            })
            .collect();
        assert!((mean_period(&samples) - 2.5).abs() < 1e-4);
    }

    #[test]
    fn a_check_passes_only_within_its_tolerance() {
        assert!(Check::new("a", "", "s", 1.0, 1.04, 0.05).passed);
        assert!(!Check::new("a", "", "s", 1.0, 1.06, 0.05).passed);
        assert!(!Check::new("a", "", "s", 1.0, f64::NAN, 0.05).passed);
        assert!(Check::relative("a", "", "s", -2.0, -2.09, 0.05).passed);
    }
}
