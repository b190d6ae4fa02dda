//! The wind model's statistics over a long run against the scenario's mean, gust standard
//! deviation and correlation time (an Ornstein–Uhlenbeck process per axis).

use super::*;
use crate::sim::wind::Wind;

/// Simulated time the statistics are taken over, s: 20 000 correlation times of the default
/// 2 s, so the sample mean's standard error is σ √(2τ/T) ≈ 0.8 % of σ.
const SECONDS: f64 = 40_000.0;
/// The lag the correlation time is read at, s.
const LAG_S: f64 = 1.0;

/// This group's checks (see [`super::run_all`]).
pub fn checks(base: &Scenario, physics: Physics) -> Vec<Check> {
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
