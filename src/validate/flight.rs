//! A drone on its own: free fall with its power lost, and the angular acceleration the
//! remaining rotors give it when one rotor stops.

use super::*;
use crate::sim::fault::FaultKind;

fn free_fall(base: &Scenario, physics: Physics) -> Vec<Check> {
    let mut s = lone_drone(base);
    s.drone.drag_n_s_per_m = 0.0;
    let g = s.world.gravity_m_s2 as f64;
    let mut sim = build(&s, physics);
    let start = sim.true_state().drones[0];
    sim.inject(0, FaultKind::Power);
    let dt = s.world.physics_dt_s as f64;
    let duration = 1.0;
    let sticks = idle(1);
    for _ in 0..(duration / dt).round() as usize {
        step(&mut sim, &sticks);
    }
    let end = sim.true_state().drones[0];
    vec![
        Check::relative(
            "free_fall_speed",
            "1 drone, no payload, no drag, every rotor stopped at rest: its speed after 1 s \
             against g t",
            "m/s",
            g * duration,
            -(end.velocity_m_s.z - start.velocity_m_s.z) as f64,
            0.001,
        ),
        // Semi-implicit Euler drops ½ g t² (1 + dt/t): its first-order error, plus 0.1 %.
        Check::relative(
            "free_fall_drop",
            format!(
                "the same fall: its drop after 1 s against ½ g t² (the integrator's first-order \
                 error is dt/t = {:.1} %)",
                100.0 * dt / duration
            ),
            "m",
            0.5 * g * duration * duration,
            (start.position_m.z - end.position_m.z) as f64,
            dt / duration + 0.001,
        ),
    ]
}

/// The X frame as `docs/model.md` states it: (x, y) sign of each rotor's arm and its spin
/// (+1 counter-clockwise seen from above, so its reaction torque on the body is +z).
const FRAME: [(f64, f64, f64); 4] = [
    (1.0, -1.0, 1.0),
    (-1.0, 1.0, 1.0),
    (1.0, 1.0, -1.0),
    (-1.0, -1.0, -1.0),
];

fn rotor_out(base: &Scenario, physics: Physics) -> Check {
    let s = lone_drone(base);
    let d = &s.drone;
    let mut sim = build(&s, physics);
    // Hover level for 0.5 s, then rotor 0 stops.
    let hover = Stick {
        throttle: 2.0 * d.mass_kg * s.world.gravity_m_s2 / d.max_total_thrust_n() - 1.0,
        ..Stick::default()
    };
    let sticks = vec![hover];
    let dt = s.world.physics_dt_s as f64;
    for _ in 0..(0.5 / dt).round() as usize {
        step(&mut sim, &sticks);
    }
    let before = sim.true_state().drones[0].body_rates_rad_s;
    sim.inject(0, FaultKind::Rotor { rotor: 0 });
    step(&mut sim, &sticks);
    let after = sim.true_state().drones[0].body_rates_rad_s;
    let thrusts = sim.rotor_thrusts_n()[0];

    // Torque of the thrusts the rotors gave in that step: r × f ẑ plus each reaction torque.
    let arm = d.arm_length_m as f64 / std::f64::consts::SQRT_2;
    let k = d.yaw_moment_per_thrust_m as f64;
    let mut torque = [0.0f64; 3];
    for (f, (sx, sy, spin)) in thrusts.iter().zip(FRAME) {
        let f = *f as f64;
        torque[0] += sy * arm * f;
        torque[1] -= sx * arm * f;
        torque[2] += spin * k * f;
    }
    let inertia = d.inertia_kg_m2.map(|x| x as f64);
    let expected: Vec<f64> = (0..3).map(|i| torque[i] / inertia[i]).collect();
    let measured: Vec<f64> = (0..3)
        .map(|i| (after.to_array()[i] - before.to_array()[i]) as f64 / dt)
        .collect();
    let size = expected.iter().map(|x| x * x).sum::<f64>().sqrt();
    let along = expected
        .iter()
        .zip(&measured)
        .map(|(e, m)| e * m)
        .sum::<f64>()
        / size;
    Check::relative(
        "rotor_out_angular_acceleration",
        "1 drone hovering level loses rotor 0: its angular acceleration in the next step \
         (along the expected one) against I⁻¹ τ, τ from the thrusts the other three gave, the \
         arm and the yaw moment per thrust",
        "rad/s²",
        size,
        along,
        0.01,
    )
}

/// This group's checks (see [`super::run_all`]).
pub fn checks(base: &Scenario, physics: Physics) -> Vec<Check> {
    let mut out = free_fall(base, physics);
    out.push(rotor_out(base, physics));
    out
}
