//! The payload hanging still from its formation: each cable's tension against the statics of
//! the hover geometry (force and moment balance), and each drone's hover thrust against its own
//! weight plus its cable's pull.

use super::*;
use crate::control::team::TeamController;
use crate::control::Controller;
use crate::scenario::layout::{cable_statics, static_cable_tensions_n, CableStatics};

/// The largest relative difference between two lists, over the reference's entries.
fn worst_relative(reference: &[f64], simulated: &[f64]) -> (f64, f64, f64) {
    reference
        .iter()
        .zip(simulated)
        .map(|(r, x)| (r, x, (x - r).abs() / r.abs()))
        .fold((f64::NAN, f64::NAN, -1.0), |worst, (r, x, e)| {
            if e > worst.2 || e.is_nan() {
                (*r, *x, e)
            } else {
                worst
            }
        })
}

/// Each cable's tension, N, measured from its drone's momentum balance while every drone is
/// driven by the force the statics solution says it needs (its weight plus its cable's pull;
/// rotations locked, no drag): `T = |F − m g ẑ − m Δv/Δt|` over 2 s. If the statics are the
/// simulator's, nothing moves and each tension is the reference's.
fn held_tensions(stated: &Scenario, physics: Physics, statics: &CableStatics) -> Vec<f64> {
    let mut s = stated.clone();
    s.drone.drag_n_s_per_m = 0.0;
    s.payload.drag_n_s_per_m = 0.0;
    let mut sim = build(&s, physics);
    let n = s.team.drones;
    let g = s.world.gravity_m_s2 as f64;
    let m = s.drone.mass_kg as f64;
    let forces: Vec<[f64; 3]> = (0..n)
        .map(|i| {
            let u = statics.directions[i];
            let t = statics.tensions_n[i];
            [u.x as f64 * t, u.y as f64 * t, u.z as f64 * t + m * g]
        })
        .collect();
    for (i, f) in forces.iter().enumerate() {
        sim.hold_drone_with_force(i, Vec3::new(f[0] as f32, f[1] as f32, f[2] as f32));
    }
    let before = sim.true_state();
    let dt = s.world.physics_dt_s as f64;
    let duration = 2.0;
    let sticks = idle(n);
    for _ in 0..(duration / dt).round() as usize {
        step(&mut sim, &sticks);
    }
    let after = sim.true_state();
    (0..n)
        .map(|i| {
            let dv = after.drones[i].velocity_m_s - before.drones[i].velocity_m_s;
            let a = [dv.x as f64, dv.y as f64, dv.z as f64].map(|x| x / duration);
            let pull = [
                forces[i][0] - m * a[0],
                forces[i][1] - m * a[1],
                forces[i][2] - m * g - m * a[2],
            ];
            (pull[0] * pull[0] + pull[1] * pull[1] + pull[2] * pull[2]).sqrt()
        })
        .collect()
}

fn tension_check(base: &Scenario, physics: Physics, drones: usize, name: &'static str) -> Check {
    let s = formation(base, drones);
    let statics = static_cable_tensions_n(&s, &vec![true; drones])
        .expect("a formation with a payload has statics");
    let simulated = held_tensions(&s, physics, &statics);
    let (reference, sim, _) = worst_relative(&statics.tensions_n, &simulated);
    Check::relative(
        name,
        format!(
            "{drones} drones, each driven by its weight plus its cable's pull from the statics              of the hover geometry (least-squares force and moment balance of the {} kg              payload): the cable tension furthest from it, measured from its drone's momentum              over 2 s, against it",
            s.payload.mass_kg
        ),
        "N",
        reference,
        sim,
        0.01,
    )
}

/// A free hover of the PID team: each drone's vertical rotor thrust, N (the mean over 2 s after
/// 8 s to settle), and the team's state at the end.
fn hover(stated: &Scenario, physics: Physics) -> (Vec<f64>, Simulation) {
    let mut sim = build(stated, physics);
    let n = stated.team.drones;
    let mut team = TeamController::new(stated);
    let goal = Vec3::from_array(stated.team.start_position_m);
    let mut sticks = idle(n);
    let dt = stated.world.control_dt_s as f64;
    let settle = (8.0 / dt).round() as usize;
    let average = (2.0 / dt).round() as usize;
    let mut sum = vec![0.0; n];
    for k in 0..settle + average {
        let state = sim.true_state();
        team.act(&state, goal, &mut sticks);
        step(&mut sim, &sticks);
        if k >= settle {
            for (i, (acc, rotors)) in sum.iter_mut().zip(sim.rotor_thrusts_n()).enumerate() {
                let up = (sim.drone_rotation(i) * Vec3::Z).z as f64;
                *acc += up * rotors.iter().map(|f| *f as f64).sum::<f64>();
            }
        }
    }
    (sum.iter().map(|t| t / average as f64).collect(), sim)
}

fn thrust_checks(base: &Scenario, physics: Physics) -> Vec<Check> {
    // Three cables: a determinate suspension (with four or more, how the weight splits depends
    // on millimetres of height, not on statics).
    let mut s = formation(base, 3);
    // The PID team at its own control period.
    s.world.control_dt_s = base.world.control_dt_s;
    let n = s.team.drones;
    let g = s.world.gravity_m_s2 as f64;
    let own = s.drone.mass_kg as f64 * g;
    let (thrusts, sim) = hover(&s, physics);
    // Each drone's share from the statics of the geometry the team holds at the end.
    let state = sim.true_state();
    let payload = state.payload.expect("payload");
    let turn = crate::sim::state::rotation_from_attitude(payload.attitude_rad);
    let geometry = sim.cable_geometry();
    let drone_anchors: Vec<Vec3> = (0..n)
        .map(|i| state.drones[i].position_m + sim.drone_rotation(i) * geometry.drone_anchor_m)
        .collect();
    let payload_anchors: Vec<Vec3> = geometry
        .payload_anchors_m
        .iter()
        .map(|a| turn * *a)
        .collect();
    let weight = s.payload.mass_kg as f64 * g;
    let statics = cable_statics(
        &drone_anchors,
        payload.position_m,
        &payload_anchors,
        weight,
        &vec![true; n],
    )
    .expect("statics");
    let reference: Vec<f64> = (0..n)
        .map(|i| own + statics.tensions_n[i] * statics.directions[i].z as f64)
        .collect();
    let (r, x, _) = worst_relative(&reference, &thrusts);
    vec![
        Check::relative(
            "hover_thrust_total",
            format!(
                "the PID team of {n} hovering with the payload (no wind), 2 s after 8 s: the sum                  of the drones' vertical rotor thrust against the team's weight"
            ),
            "N",
            n as f64 * own + weight,
            thrusts.iter().sum(),
            0.002,
        ),
        Check::relative(
            "hover_thrust_share",
            "the same hover: the drone whose vertical thrust is furthest from its own weight              plus its cable's vertical pull (statics of the geometry the team holds) against it",
            "N",
            r,
            x,
            0.005,
        ),
    ]
}

/// This group's checks (see [`super::run_all`]).
pub fn checks(base: &Scenario, physics: Physics) -> Vec<Check> {
    vec![
        tension_check(base, physics, 3, "cable_tensions_3_drones"),
        tension_check(base, physics, 4, "cable_tensions_4_drones"),
    ]
    .into_iter()
    .chain(thrust_checks(base, physics))
    .collect()
}
