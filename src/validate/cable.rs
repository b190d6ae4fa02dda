//! Taut and slack: a cable goes slack when its payload is thrown up or its drone is pulled down
//! faster than g, and goes taut again losing (never gaining) energy, as an inextensible rope does.

use super::*;

/// The payload's position relative to the pivot on a ballistic flight from `r0` at `v0`.
fn ballistic(r0: [f64; 3], v0: [f64; 3], g: f64, t: f64) -> ([f64; 3], [f64; 3]) {
    (
        [
            r0[0] + v0[0] * t,
            r0[1] + v0[1] * t,
            r0[2] + v0[2] * t - 0.5 * g * t * t,
        ],
        [v0[0], v0[1], v0[2] - g * t],
    )
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// When a payload thrown from the bottom of its cable (`r0`, at `v0`) is at the cable's length
/// from the pivot again: the root of |r(t)| = L after it has come inside, by scanning then
/// bisecting.
fn retaut_time(r0: [f64; 3], v0: [f64; 3], g: f64, l: f64) -> f64 {
    let outside = |t: f64| norm(ballistic(r0, v0, g, t).0) >= l;
    let step = 1e-4;
    let mut t = step;
    while outside(t) {
        t += step; // leaving the circle (not at all for a throw inward)
    }
    while !outside(t) {
        t += step;
    }
    let (mut lo, mut hi) = (t - step, t);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if outside(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    0.5 * (lo + hi)
}

fn thrown_up(base: &Scenario, physics: Physics) -> Vec<Check> {
    let (s, l, g, m) = undamped_point_payload(base);
    let v0 = [1.0, 0.0, 2.0];

    // The reference: a ballistic flight from the bottom, then the cable takes the radial
    // velocity (a perfectly inelastic jerk): what is left is the tangential part.
    let t_star = retaut_time([0.0, 0.0, -l], v0, g, l);
    let (r, v) = ballistic([0.0, 0.0, -l], v0, g, t_star);
    let radial = (v[0] * r[0] + v[1] * r[1] + v[2] * r[2]) / l;
    let tangential = [
        v[0] - radial * r[0] / l,
        v[1] - radial * r[1] / l,
        v[2] - radial * r[2] / l,
    ];
    let energy_after = 0.5 * m * norm(tangential).powi(2) + m * g * (r[2] + l);
    let energy_before = 0.5 * m * norm(v0).powi(2);

    let mut sim = build(&s, physics);
    sim.pin_drone(0);
    let hung = sim.cable_geometry().length_m;
    let top = pivot(&sim);
    let rest = top - Vec3::Z * hung;
    let v0f = Vec3::new(v0[0] as f32, v0[1] as f32, v0[2] as f32);
    let state = with_payload(&sim.true_state(), rest, v0f);
    sim.set_state(&state);
    let dt = s.world.physics_dt_s as f64;
    let sticks = idle(1);
    let slack = hung - 1e-3;
    let mut previous = sim.cable_spans_m()[0];
    let mut was_slack = false;
    let mut taut_at = f64::NAN;
    let mut k = 0usize;
    while k < (3.0 / dt) as usize {
        step(&mut sim, &sticks);
        k += 1;
        let span = sim.cable_spans_m()[0];
        if span < slack {
            was_slack = true;
        } else if was_slack {
            // Between the two steps, where the span reached the slack threshold.
            let f = ((slack - previous) / (span - previous)).clamp(0.0, 1.0) as f64;
            taut_at = (k as f64 - 1.0 + f) * dt;
            break;
        }
        previous = span;
    }
    // Swing on for 0.2 s: the energy a pendulum keeps from the jerk on.
    for _ in 0..(0.2 / dt).round() as usize {
        step(&mut sim, &sticks);
    }
    let rest_energy = m * g * rest.z as f64;
    let energy_sim = sim.mechanical_energy_j() - rest_energy;
    vec![
        Check::new(
            "slack_throw_up_time",
            format!(
                "1 drone held still, a point payload thrown from the bottom of its {l} m cable at \
                 (1, 0, 2) m/s: the time until the cable is taut again against the ballistic \
                 flight's return to the cable's length"
            ),
            "s",
            t_star,
            taut_at,
            dt,
        ),
        Check::new(
            "retaut_energy",
            format!(
                "the same throw: the payload's energy (above its rest) 0.2 s after the cable \
                 snaps taut against the ballistic energy left without the radial velocity the \
                 jerk takes ({energy_before:.3} J before)"
            ),
            "J",
            energy_after,
            energy_sim,
            0.02 * energy_before,
        ),
    ]
}

/// The pinned drone pulled down from rest at `accel` m/s² for `duration_s`: the cable's mean
/// tension over the last half of it, from the payload's momentum (`T = m |Δv/Δt + g ẑ|`, a
/// point payload without drag), and the cable's span at its end.
fn pulled_down(stated: &Scenario, physics: Physics, accel: f64, duration_s: f64) -> (f64, f64) {
    let mut sim = build(stated, physics);
    sim.pin_drone(0);
    let start = sim.true_state().drones[0].position_m;
    let dt = stated.world.physics_dt_s as f64;
    let steps = (duration_s / dt).round() as usize;
    let sticks = idle(1);
    let g = stated.world.gravity_m_s2 as f64;
    let m = stated.payload.mass_kg as f64;
    let payload_velocity =
        |sim: &Simulation| sim.true_state().payload.expect("payload").velocity_m_s;
    let mut from = Vec3::ZERO;
    for k in 1..=steps {
        let t = k as f64 * dt;
        let drop = (0.5 * accel * t * t) as f32;
        sim.move_pinned_drone(0, start - Vec3::Z * drop);
        step(&mut sim, &sticks);
        if 2 * k == steps {
            from = payload_velocity(&sim);
        }
    }
    let dv = payload_velocity(&sim) - from;
    let window = (steps - steps / 2) as f64 * dt;
    let a = [dv.x as f64, dv.y as f64, dv.z as f64 + g * window].map(|x| x / window);
    let tension = m * (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    (tension, sim.cable_spans_m()[0] as f64)
}

fn pulled(base: &Scenario, physics: Physics) -> Vec<Check> {
    let (s, l, g, m) = undamped_point_payload(base);
    let duration = 0.4;
    let (tension, _) = pulled_down(&s, physics, 0.5 * g, duration);
    let (_, span) = pulled_down(&s, physics, 1.5 * g, duration);
    vec![
        Check::relative(
            "taut_descent_tension",
            "1 drone with a point payload pulled down from rest at 0.5 g for 0.4 s: the cable's \
             mean tension over its last 0.2 s (from the payload's momentum) against m (g − a)",
            "N",
            m * (g - 0.5 * g),
            tension,
            0.02,
        ),
        Check::relative(
            "slack_descent_gap",
            "the same drone pulled down at 1.5 g: how much shorter than the cable the span is \
             after 0.4 s (the payload falls freely behind it) against ½ (a − g) t²",
            "m",
            0.5 * (1.5 * g - g) * duration * duration,
            l - span,
            0.02,
        ),
    ]
}

/// This group's checks (see [`super::run_all`]).
pub fn checks(base: &Scenario, physics: Physics) -> Vec<Check> {
    let mut out = thrown_up(base, physics);
    out.extend(pulled(base, physics));
    out
}
