//! The search's own parts beside `plan`'s CEM: the spread and bounds it starts from, the
//! PID team's sequence it injects, the live deadline's test, iCEM, and its colored noise.

use super::*;

impl MpcController {
    /// The CEM search's starting spread of each step: the correction's (`residual`) or the
    /// stick's; the yaw rate is not searched.
    pub(super) fn initial_spread(&self) -> [f32; 4] {
        match (self.cfg.residual, self.cfg.reference_plan) {
            (Some(r), _) => [r.tilt, r.tilt, 0.0, r.throttle],
            (_, Some(p)) => [p.spread_m_s2, p.spread_m_s2, 0.0, p.vertical_spread_m_s2],
            _ => [0.25f32, 0.25, 0.0, 0.15],
        }
    }

    /// Planned values are clipped to ± this: stick units, or a planned reference's top
    /// acceleration.
    pub(super) fn plan_bound(&self) -> f32 {
        self.cfg.reference_plan.map_or(1.0, |p| p.max_accel_m_s2)
    }

    /// The sequence of the PID team's own closed loop: no correction, or the PID's own
    /// reference profile (with a planned reference).
    pub(super) fn base_sequence(&self) -> Vec<[f32; 4]> {
        let h = self.cfg.horizon;
        match (&self.base_step, self.cfg.reference_plan) {
            (Some(b), Some(_)) => b
                .law
                .reference_accelerations(h)
                .into_iter()
                .map(|a| {
                    let bound = self.plan_bound();
                    [a.x, a.y, 0.0, a.z].map(|v| v.clamp(-bound, bound))
                })
                .collect(),
            _ => vec![[0.0; 4]; h],
        }
    }

    /// Whether a plan's iteration `iteration` runs: always the first; then as recorded (a
    /// replay), or while one more iteration fits the live deadline.
    pub(super) fn iteration_runs(
        &self,
        iteration: usize,
        recorded: Option<usize>,
        started: Option<std::time::Instant>,
    ) -> bool {
        match (recorded, started, self.cfg.deadline_s) {
            _ if iteration == 0 => true,
            (Some(r), _, _) => iteration < r,
            (None, Some(t0), Some(limit)) => {
                let spent = t0.elapsed().as_secs_f32();
                spent + spent / iteration as f32 <= limit
            }
            _ => true,
        }
    }

    /// iCEM ([`Optimizer::Icem`]): returns the first action of the best sequence it saw.
    pub(super) fn plan_icem(&mut self, current: &[f32], targets: &[Vec3]) -> [f32; 4] {
        let h = self.cfg.horizon;
        let icem = self.cfg.icem;
        let n0 = self.cfg.sequences.max(1);
        let elites = self.cfg.elites.clamp(1, n0);
        let alpha = self.cfg.alpha;
        // Warm start: the previous mean and elites, shifted by one step.
        self.mean.rotate_left(1);
        self.mean[h - 1] = self.hover;
        let mut std = vec![self.initial_spread(); h];
        let shifted: Vec<Vec<[f32; 4]>> = {
            let keep = (icem.shift_elites * elites as f32).ceil() as usize;
            let last = self.mean[h - 1];
            self.last_elites
                .iter()
                .take(keep)
                .map(|e| {
                    let mut e = e.clone();
                    e.rotate_left(1);
                    e[h - 1] = last;
                    e
                })
                .collect()
        };
        let base = self.cfg.inject_base && self.base_step.is_some();
        let base_sequence = base.then(|| self.base_sequence());
        let bound = self.plan_bound();
        self.last_base_return = None;
        let started = self.cfg.deadline_s.map(|_| std::time::Instant::now());
        let recorded = self.recorded_iterations.take();
        let iterations_max = self.cfg.iterations.max(1);
        let mut best: Option<(f32, Vec<[f32; 4]>, bool)> = None;
        let mut kept: Vec<Vec<[f32; 4]>> = Vec::new();
        let mut elite_set: Vec<Vec<[f32; 4]>> = Vec::new();
        let (mut iterations, mut evaluated) = (0, 0);
        let knots = (h - 1).div_ceil(self.cfg.knot_steps) + 1;
        for iteration in 0..iterations_max {
            if !self.iteration_runs(iteration, recorded, started) {
                break;
            }
            iterations += 1;
            let size = ((n0 as f32 / icem.population_decay.powi(iteration as i32)).round()
                as usize)
                .max(2 * elites)
                .max(1);
            // The population: the carried-over sequences first, then fresh samples.
            let mut population: Vec<Vec<[f32; 4]>> = Vec::with_capacity(size + 2);
            let mut base_at = None;
            if iteration == 0 {
                population.extend(shifted.iter().cloned());
                if let Some(b) = &base_sequence {
                    base_at = Some(population.len());
                    population.push(b.clone());
                }
            } else {
                population.append(&mut kept);
            }
            if iteration + 1 == iterations_max {
                population.push(self.mean.clone());
            }
            population.truncate(size);
            let fresh = size - population.len();
            for _ in 0..fresh {
                // Colored noise per planned value at the knots, interpolated along the steps.
                let noise: [Vec<f32>; 3] =
                    std::array::from_fn(|_| colored_noise(knots, icem.noise_beta, &mut self.rng));
                let seq = (0..h)
                    .map(|t| {
                        let (j, frac) = (
                            t / self.cfg.knot_steps,
                            (t % self.cfg.knot_steps) as f32 / self.cfg.knot_steps as f32,
                        );
                        let mut a = self.mean[t];
                        for (v, k) in [(0usize, 0usize), (1, 1), (2, 3)] {
                            let z = noise[v][j] * (1.0 - frac)
                                + noise[v][(j + 1).min(knots - 1)] * frac;
                            a[k] = (a[k] + std[t][k] * z).clamp(-bound, bound);
                        }
                        a
                    })
                    .collect();
                population.push(seq);
            }
            let n = population.len();
            let seqs: Vec<[f32; 4]> = population.iter().flatten().copied().collect();
            let returns = self.evaluate(current, targets, &seqs, n, iteration as u64);
            evaluated += n;
            let mut order: Vec<usize> = (0..n).collect();
            order.sort_by(|a, b| returns[*b].total_cmp(&returns[*a]));
            let top = order[0];
            if let Some(b) = base_at.filter(|b| *b < n) {
                self.last_base_return = Some(returns[b]);
            }
            if best.as_ref().is_none_or(|(r, _, _)| returns[top] > *r) {
                best = Some((returns[top], population[top].clone(), base_at == Some(top)));
            }
            let e = elites.min(n);
            elite_set = order[..e].iter().map(|&c| population[c].clone()).collect();
            for t in 0..h {
                for k in [0usize, 1, 3] {
                    let vals: Vec<f32> = elite_set.iter().map(|s| s[t][k]).collect();
                    let m = vals.iter().sum::<f32>() / e as f32;
                    let v = vals.iter().map(|x| (x - m).powi(2)).sum::<f32>() / e as f32;
                    self.mean[t][k] = alpha * self.mean[t][k] + (1.0 - alpha) * m;
                    std[t][k] = alpha * std[t][k] + (1.0 - alpha) * v.sqrt();
                }
            }
            let keep = (icem.keep_elites * e as f32).ceil() as usize;
            kept = elite_set.iter().take(keep).cloned().collect();
        }
        self.last_elites = elite_set;
        self.last_iterations = iterations;
        self.last_sequences = evaluated;
        let (r, seq, is_base) = best.expect("at least one iteration ran");
        self.last_best_return = r;
        self.last_base_won = is_base;
        seq[0]
    }
}

/// `n` values of Gaussian noise with power spectrum ∝ 1/f^β (unit variance), drawn from `rng`:
/// the `colorednoise` package's algorithm (Timmer & König 1995: Gaussian Fourier coefficients
/// scaled by f^(−β/2), an inverse real DFT) written out directly, in f64 with libm's cosine
/// and sine (the same bits on every CPU).
pub fn colored_noise(n: usize, beta: f32, rng: &mut ChaCha8Rng) -> Vec<f32> {
    if n == 0 {
        return Vec::new();
    }
    if n == 1 || beta == 0.0 {
        return (0..n).map(|_| standard_normal(rng)).collect();
    }
    let half = n / 2;
    let fmin = 1.0 / n as f64;
    // Frequencies 0, 1/n, …, ⌊n/2⌋/n; the scale f^(−β/2), the zero frequency at fmin's.
    let scale: Vec<f64> = (0..=half)
        .map(|k| ((k as f64 / n as f64).max(fmin)).powf(-(beta as f64) / 2.0))
        .collect();
    // The variance of every y_t below (the same for all t): (2 s₀² + 4 Σ s_k² + 2 s²_{n/2}) / n²,
    // the last for even n only. Dividing by its root gives unit variance, the mean included
    // (the package's normalization leaves the zero frequency out, which for short horizons
    // and β = 2 gives samples of variance ≈ 1.4).
    let variance = (0..=half)
        .map(|k| {
            let weight = if k == 0 || (n.is_multiple_of(2) && k == half) {
                2.0
            } else {
                4.0
            };
            weight * scale[k] * scale[k]
        })
        .sum::<f64>()
        / (n * n) as f64;
    let sigma = variance.sqrt();
    let mut re: Vec<f64> = scale
        .iter()
        .map(|s| standard_normal(rng) as f64 * s)
        .collect();
    let mut im: Vec<f64> = scale
        .iter()
        .map(|s| standard_normal(rng) as f64 * s)
        .collect();
    if n.is_multiple_of(2) {
        im[half] = 0.0;
        re[half] *= std::f64::consts::SQRT_2;
    }
    im[0] = 0.0;
    re[0] *= std::f64::consts::SQRT_2;
    // The inverse real DFT: y_t = (1/n) Σ_k c_k (Re X_k cos(2πkt/n) − Im X_k sin(2πkt/n)),
    // with c_k = 1 at 0 (and n/2 for even n), 2 elsewhere.
    (0..n)
        .map(|t| {
            let mut y = 0.0;
            for k in 0..=half {
                let c = if k == 0 || (n.is_multiple_of(2) && k == half) {
                    1.0
                } else {
                    2.0
                };
                let phase = 2.0 * std::f64::consts::PI * (k * t % n) as f64 / n as f64;
                y += c * (re[k] * libm::cos(phase) - im[k] * libm::sin(phase));
            }
            (y / n as f64 / sigma) as f32
        })
        .collect()
}
