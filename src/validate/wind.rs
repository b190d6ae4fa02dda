//! The wind model's statistics over a long run against the scenario's mean, gust standard
//! deviation and correlation time (an Ornstein–Uhlenbeck process per axis), and the wind's push
//! through drag in the simulated world: a payload hanging in a steady wind leans as statics says.

use super::*;
use crate::sim::wind::Wind;

/// Simulated time the statistics are taken over, s: 20 000 correlation times of the default
/// 2 s, so the sample mean's standard error is σ √(2τ/T) ≈ 0.8 % of σ.
const SECONDS: f64 = 40_000.0;
/// The lag the correlation time is read at, s.
const LAG_S: f64 = 1.0;

/// This group's checks (see [`super::run_all`]).
pub fn checks(base: &Scenario, physics: Physics) -> Vec<Check> {
    let mut out = statistics(base, physics);
    out.push(deflection(base, physics));
    out
}

/// A point payload under a drone held still, in a steady 3 m/s wind along x (no gusts): it
/// swings about the angle where drag, weight and cable balance, tan θ = c w / (m g). Released
/// at rest at that angle, the mean angle over two periods is the balance's whatever the start.
fn deflection(base: &Scenario, physics: Physics) -> Check {
    let mut s = point_payload(base);
    let w = 3.0f32;
    s.wind.enabled = true;
    s.wind.mean_m_s = [w, 0.0, 0.0];
    s.wind.gust_std_m_s = 0.0;
    s.payload.drag_n_s_per_m = 0.1;
    let (c, m, g) = (
        s.payload.drag_n_s_per_m as f64,
        s.payload.mass_kg as f64,
        s.world.gravity_m_s2 as f64,
    );
    let reference = (c * w as f64 / (m * g)).atan().to_degrees();
    let (mut sim, top) = released_pendulum(&s, physics, reference.to_radians() as f32);
    let dt = s.world.physics_dt_s as f64;
    let l = s.cable.length_m as f64;
    let steps = (2.0 * std::f64::consts::TAU * (l / g).sqrt() / dt).round() as usize;
    let sticks = idle(1);
    let mut sum = 0.0;
    for _ in 0..steps {
        step(&mut sim, &sticks);
        let r = sim.true_state().payload.expect("payload").position_m - top;
        sum += (r.x as f64).atan2(-r.z as f64).to_degrees();
    }
    Check::relative(
        "wind_drag_deflection",
        format!(
            "1 drone held still, a point payload with {c} N·s/m of drag in a steady {w} m/s \
             wind (no gusts): its mean angle from vertical over two periods against \
             atan(c w / (m g))"
        ),
        "°",
        reference,
        sum / steps as f64,
        0.02,
    )
}

fn statistics(base: &Scenario, physics: Physics) -> Vec<Check> {
    let mut stated = base.clone();
    stated.wind.enabled = true;
    let mut simulated = stated.clone();
    physics(&mut simulated);
    // Sampled every control step: the process is discretized exactly, so the step does not
    // change its statistics, only how many draws they cost.
    let dt = stated.world.control_dt_s;
    let mut wind = Wind::new(&simulated.wind, 1, dt);
    let n = (SECONDS / dt as f64) as usize;
    let lag = (LAG_S / dt as f64).round() as usize;
    let xs: Vec<f64> = (0..n)
        .map(|_| {
            wind.step();
            wind.velocity_m_s().x as f64
        })
        .collect();
    let mean = xs.iter().sum::<f64>() / n as f64;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
    let cov = xs
        .windows(lag + 1)
        .map(|w| (w[0] - mean) * (w[lag] - mean))
        .sum::<f64>()
        / (n - lag) as f64;
    let tau = -LAG_S / (cov / var).ln();
    let w = &stated.wind;
    let setup = |what: &str| {
        format!(
            "the wind of the scenario (mean {:?} m/s, gusts {} m/s, τ {} s) over {SECONDS} s: \
             {what}",
            w.mean_m_s, w.gust_std_m_s, w.correlation_time_s
        )
    };
    let sigma = w.gust_std_m_s as f64;
    vec![
        Check::new(
            "wind_mean",
            setup("the mean of the x component against the mean wind"),
            "m/s",
            w.mean_m_s[0] as f64,
            mean,
            0.05 * sigma,
        ),
        Check::relative(
            "wind_gust_std",
            setup("the standard deviation of the x component against the gust's"),
            "m/s",
            sigma,
            var.sqrt(),
            0.03,
        ),
        Check::relative(
            "wind_correlation_time",
            setup("−lag / ln(autocorrelation at 1 s) against the correlation time"),
            "s",
            w.correlation_time_s as f64,
            tau,
            0.05,
        ),
    ]
}
