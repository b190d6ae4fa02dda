//! Energy: the payload swinging and turning on three taut cables under drones held still, with wind,
//! drag and control off, keeps its mechanical energy over a minute (within the solver's
//! stated drift).

use super::*;

/// This group's checks (see [`super::run_all`]).
pub fn checks(base: &Scenario, physics: Physics) -> Vec<Check> {
    // The scenario's own team and payload.
    let mut s = quiet(base);
    s.payload.enabled = true;
    let n = s.team.drones;
    // The hover layout hangs the payload from its shortest cable (the others a few mm slack):
    // let it come to rest on all of them first, under a heavy drag, and start from there.
    s.payload.drag_n_s_per_m = 5.0;
    let mut settling = build(&s, physics);
    for i in 0..n {
        settling.pin_drone(i);
    }
    for _ in 0..(4.0 / s.world.physics_dt_s).round() as usize {
        step(&mut settling, &idle(n));
    }
    let rested = settling.true_state();
    s.payload.drag_n_s_per_m = 0.0;
    let mut sim = build(&s, physics);
    for i in 0..n {
        sim.pin_drone(i);
    }
    let g = s.world.gravity_m_s2 as f64;
    let m = s.payload.mass_kg as f64;
    let rest = rested.payload.expect("payload").position_m;
    // A swing of about 5° whatever the cable: √(g L) sets the speed scale.
    let speed = 0.09 * (g * s.cable.length_m as f64).sqrt();
    let push = Vec3::new(0.894, 0.447, 0.0) * speed as f32;
    sim.set_state(&with_payload(&rested, rest, push));
    // rapier computes the bodies' masses in its first step: take the start after it.
    step(&mut sim, &idle(n));
    let rest_energy = m * g * rest.z as f64;
    let start = sim.mechanical_energy_j() - rest_energy;
    let dt = s.world.physics_dt_s as f64;
    let duration = 60.0;
    let sticks = idle(n);
    let mut worst: f64 = 0.0;
    let mut gain: f64 = 0.0;
    let mut slack_steps = 0usize;
    let steps = (duration / dt).round() as usize;
    let length = sim.cable_geometry().length_m;
    for _ in 0..steps {
        step(&mut sim, &sticks);
        let e = sim.mechanical_energy_j() - rest_energy;
        if (e - start).abs() > worst.abs() {
            worst = e - start;
        }
        gain = gain.max(e - start);
        if sim.cable_spans_m().iter().any(|&x| x < length - 1e-3) {
            slack_steps += 1;
        }
    }
    // A cable that goes slack and snaps taut again takes energy (an inextensible rope's jerk is
    // inelastic): then only a gain is a fault.
    let (measured, rule) = if slack_steps == 0 {
        (
            worst,
            "every cable stayed taut: the largest change".to_string(),
        )
    } else {
        (
            gain,
            format!(
                "a cable went slack in {:.1} % of the steps, and each re-taut takes energy: the \
                 largest gain",
                100.0 * slack_steps as f64 / steps as f64
            ),
        )
    };
    vec![Check::new(
        "energy_drift_60_s",
        format!(
            "{n} drones held at their hover slots, the payload pushed sideways at {speed:.2} m/s \
             (0.09 √(g L); no wind, drag or control), {duration} s: {rule} of its mechanical \
             energy against none ({start:.4} J at the start)"
        ),
        "J",
        0.0,
        measured,
        0.05 * start,
    )]
}
