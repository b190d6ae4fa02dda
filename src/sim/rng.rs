//! Seeded random streams: one independent ChaCha stream per purpose, so that drawing more wind
//! samples never shifts the sensor noise (and adding a purpose never changes the others).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// What a random stream is used for. The discriminant is the ChaCha stream number: never reuse one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub enum Stream {
    /// Wind gusts.
    Wind = 1,
    /// Noise on observations.
    SensorNoise = 2,
    /// Random waypoints.
    Goal = 3,
    /// Per-episode parameter randomization.
    Randomization = 4,
    /// Which drone fails, when and how (`[[faults]]`).
    Faults = 5,
}

/// The random stream `stream` of the episode seeded with `seed`.
pub fn stream(seed: u64, stream: Stream) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream as u64);
    rng
}

/// A standard normal sample (Box–Muller with `libm`, so it is the same on every platform).
pub fn standard_normal(rng: &mut ChaCha8Rng) -> f32 {
    // u1 in (0, 1]: never ln(0).
    let u1 = 1.0 - rng.random::<f64>();
    let u2 = rng.random::<f64>();
    (libm::sqrt(-2.0 * libm::log(u1)) * libm::cos(std::f64::consts::TAU * u2)) as f32
}

/// A uniform sample in [lo, hi].
pub fn uniform(rng: &mut ChaCha8Rng, lo: f32, hi: f32) -> f32 {
    lo + (hi - lo) * rng.random::<f32>()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_differ_and_repeat() {
        let a: Vec<f32> = (0..4)
            .map(|_| standard_normal(&mut stream(7, Stream::Wind)))
            .collect();
        let mut w = stream(7, Stream::Wind);
        let mut n = stream(7, Stream::SensorNoise);
        let x = standard_normal(&mut w);
        let y = standard_normal(&mut n);
        assert_eq!(a[0].to_bits(), x.to_bits());
        assert_ne!(x.to_bits(), y.to_bits());
    }

    #[test]
    fn normal_has_unit_moments() {
        let mut rng = stream(3, Stream::Wind);
        let xs: Vec<f32> = (0..20_000).map(|_| standard_normal(&mut rng)).collect();
        let mean = xs.iter().sum::<f32>() / xs.len() as f32;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / xs.len() as f32;
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((var - 1.0).abs() < 0.05, "var {var}");
    }
}
