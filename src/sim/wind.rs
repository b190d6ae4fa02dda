//! Wind: a mean velocity plus a gust per axis that follows an Ornstein–Uhlenbeck process
//! (exponentially correlated noise), the same everywhere in the flight volume.

use super::rng::{standard_normal, stream, Stream};
use crate::scenario::WindConfig;
use rand_chacha::ChaCha8Rng;
use rapier3d::glamx::Vec3;

/// The wind of one episode, advanced once per physics step.
#[derive(Debug, Clone)]
pub struct Wind {
    mean_m_s: Vec3,
    /// Stationary standard deviation per axis (vertical is a third of horizontal).
    std_m_s: Vec3,
    /// exp(−dt/τ): how much of the gust survives one step.
    decay: f32,
    /// sqrt(1 − decay²): scale of the fresh noise per step (exact OU discretization).
    diffusion: f32,
    gust_m_s: Vec3,
    enabled: bool,
    rng: ChaCha8Rng,
}

impl Wind {
    /// Wind for an episode seeded with `seed`, stepped every `dt_s`.
    pub fn new(cfg: &WindConfig, seed: u64, dt_s: f32) -> Wind {
        let mut rng = stream(seed, Stream::Wind);
        let std_m_s = Vec3::new(cfg.gust_std_m_s, cfg.gust_std_m_s, cfg.gust_std_m_s / 3.0);
        let decay = libm::expf(-dt_s / cfg.correlation_time_s);
        let diffusion = libm::sqrtf(1.0 - decay * decay);
        // Start from the stationary distribution, so the first seconds are like the rest.
        let gust_m_s = if cfg.enabled {
            std_m_s
                * Vec3::new(
                    standard_normal(&mut rng),
                    standard_normal(&mut rng),
                    standard_normal(&mut rng),
                )
        } else {
            Vec3::ZERO
        };
        Wind {
            mean_m_s: Vec3::from_array(cfg.mean_m_s),
            std_m_s,
            decay,
            diffusion,
            gust_m_s,
            enabled: cfg.enabled,
            rng,
        }
    }

    /// The wind velocity now, m/s.
    pub fn velocity_m_s(&self) -> Vec3 {
        if self.enabled {
            self.mean_m_s + self.gust_m_s
        } else {
            Vec3::ZERO
        }
    }

    /// Advances the gust by one step.
    pub fn step(&mut self) {
        if !self.enabled {
            return;
        }
        let noise = Vec3::new(
            standard_normal(&mut self.rng),
            standard_normal(&mut self.rng),
            standard_normal(&mut self.rng),
        );
        self.gust_m_s = self.gust_m_s * self.decay + self.std_m_s * noise * self.diffusion;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gusts_have_the_configured_spread() {
        let cfg = WindConfig {
            enabled: true,
            mean_m_s: [1.0, 0.0, 0.0],
            gust_std_m_s: 0.5,
            correlation_time_s: 0.5,
        };
        let mut wind = Wind::new(&cfg, 11, 0.01);
        let mut sum = 0.0f64;
        let mut sq = 0.0f64;
        let n = 200_000;
        for _ in 0..n {
            wind.step();
            let x = (wind.velocity_m_s().x - 1.0) as f64;
            sum += x;
            sq += x * x;
        }
        let mean = sum / n as f64;
        let std = (sq / n as f64 - mean * mean).sqrt();
        assert!(mean.abs() < 0.1, "mean gust {mean}");
        assert!((std - 0.5).abs() < 0.08, "gust std {std}");
    }

    #[test]
    fn disabled_wind_is_still() {
        let cfg = WindConfig {
            enabled: false,
            ..WindConfig::default()
        };
        let mut wind = Wind::new(&cfg, 1, 0.01);
        wind.step();
        assert_eq!(wind.velocity_m_s(), Vec3::ZERO);
    }
}
