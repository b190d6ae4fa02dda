//! The payload as a simple pendulum under a drone held still: its period at small and large
//! amplitude, and how fast its swing dies with and without air drag.

use super::*;

/// A pendulum flown for `periods` small-angle periods from `amplitude_deg`, released at rest:
/// the payload's x relative to the pivot at every physics step, and its mass.
struct Swing {
    samples: Vec<(f64, f64)>,
    length_m: f64,
    g: f64,
    mass_kg: f64,
}

fn swing(stated: &Scenario, physics: Physics, amplitude_deg: f64, periods: f64) -> Swing {
    let (mut sim, top) = released_pendulum(stated, physics, amplitude_deg.to_radians() as f32);
    let l = stated.cable.length_m as f64;
    let g = stated.world.gravity_m_s2 as f64;
    let dt = stated.world.physics_dt_s as f64;
    let steps = (periods * std::f64::consts::TAU * (l / g).sqrt() / dt).ceil() as usize;
    let sticks = idle(1);
    let mut samples = Vec::with_capacity(steps);
    for k in 1..=steps {
        step(&mut sim, &sticks);
        let p = sim.true_state().payload.expect("payload").position_m;
        samples.push((k as f64 * dt, (p.x - top.x) as f64));
    }
    Swing {
        samples,
        length_m: l,
        g,
        mass_kg: stated.payload.mass_kg as f64,
    }
}

/// The period of a simple pendulum of length `l` at amplitude `theta0` (rad): 2π√(l/g) over
/// the arithmetic–geometric mean of 1 and cos(θ₀/2) (the complete elliptic integral, exactly).
pub fn exact_period(l: f64, g: f64, theta0: f64) -> f64 {
    let (mut a, mut b) = (1.0f64, (theta0 / 2.0).cos());
    while (a - b).abs() > 1e-15 {
        (a, b) = ((a + b) / 2.0, (a * b).sqrt());
    }
    std::f64::consts::TAU * (l / g).sqrt() / a
}

/// The swing's exponential decay rate, 1/s, from its first and last positive peaks.
fn decay_rate(samples: &[(f64, f64)]) -> f64 {
    let peaks: Vec<(f64, f64)> = samples
        .windows(3)
        .filter(|w| w[1].1 > w[0].1 && w[1].1 >= w[2].1 && w[1].1 > 0.0)
        .map(|w| w[1])
        .collect();
    let (Some(first), Some(last)) = (peaks.first(), peaks.last()) else {
        return f64::NAN;
    };
    if last.0 <= first.0 {
        return f64::NAN;
    }
    (first.1 / last.1).ln() / (last.0 - first.0)
}

/// This group's checks (see [`super::run_all`]).
pub fn checks(base: &Scenario, physics: Physics) -> Vec<Check> {
    let (mut s, l, _, _) = undamped_point_payload(base);
    let mut out = Vec::new();

    let small = swing(&s, physics, 2.0, 10.0);
    out.push(Check::relative(
        "pendulum_period_small_angle",
        format!(
            "1 drone held still, a {l} m cable, a point payload released at 2° (no drag): \
             the mean period over 10 swings against 2π√(L/g)"
        ),
        "s",
        std::f64::consts::TAU * (small.length_m / small.g).sqrt(),
        mean_period(&small.samples),
        0.002,
    ));

    let wide = swing(&s, physics, 20.0, 10.0);
    out.push(Check::relative(
        "pendulum_period_20_deg",
        "the same pendulum released at 20°: the period against the exact one \
         (2π√(L/g)/AGM(1, cos 10°), 0.77 % above the small-angle one)",
        "s",
        exact_period(wide.length_m, wide.g, 20f64.to_radians()),
        mean_period(&wide.samples),
        0.002,
    ));

    out.push(Check::new(
        "pendulum_decay_undamped",
        "the 20° pendulum without drag: the decay rate of its swing over 10 periods against 0",
        "1/s",
        0.0,
        decay_rate(&wide.samples),
        0.001,
    ));

    let drag = 0.1;
    s.payload.drag_n_s_per_m = drag;
    let damped = swing(&s, physics, 10.0, 10.0);
    out.push(Check::relative(
        "pendulum_decay_drag",
        format!(
            "released at 10° with a payload drag of {drag} N·s/m: the decay rate of its swing \
             against c/(2m)"
        ),
        "1/s",
        drag as f64 / (2.0 * damped.mass_kg),
        decay_rate(&damped.samples),
        0.03,
    ));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_exact_period_grows_with_the_amplitude_as_tabulated() {
        let t0 = exact_period(1.0, 9.81, 0.0);
        assert!((t0 - std::f64::consts::TAU / 9.81f64.sqrt()).abs() < 1e-12);
        // T/T₀ at 20°: 1.00767 (the series 1 + θ²/16 + 11θ⁴/3072 + … gives 1.007669).
        let r = exact_period(1.0, 9.81, 20f64.to_radians()) / t0;
        assert!((r - 1.007669).abs() < 2e-6, "{r}");
    }
}
