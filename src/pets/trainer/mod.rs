//! Training the ensemble (`train`): bootstrap rows per member, Adam, the Gaussian NLL with
//! learned log-variance bounds (the PETS paper) or MSE (the thesis), validation on held-out rows.
//! The members step on the planner's kernel (`kernel.rs`, the default: the same bits on every
//! path and thread count) or with dfdx's autograd (`dfdx.rs`, `--trainer dfdx`, the reference).

mod dfdx;
mod kernel;
mod pieces;

pub use dfdx::dfdx_forward;
use dfdx::{evaluate, MemberParams, T1, T2};
use kernel::KernelMembers;

use super::dataset::{scenario_hash, Dataset, Normalizer};
use super::model::{Ensemble, Loss, TrainConfig, Trainer, MODEL_FORMAT};
use crate::nn::mlp::Member;
use crate::scenario::Scenario;
use ::dfdx::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// Losses after training.
#[derive(Debug, Clone, Serialize)]
pub struct TrainReport {
    /// Training rows.
    pub train_rows: usize,
    /// Validation rows.
    pub validation_rows: usize,
    /// Validation MSE of the mean, in normalized delta units, before training.
    pub initial_validation_mse: f32,
    /// ... after training.
    pub validation_mse: f32,
    /// Validation Gaussian NLL per value, after training.
    pub validation_nll: f32,
    /// Validation MSE of predicting the training mean delta (a constant baseline).
    pub constant_baseline_mse: f32,
    /// Training samples processed per second (all members).
    pub samples_per_s: f64,
}

/// The initial layers of a member, `(inputs, outputs, weights)`: truncated-normal-like, std
/// 1/(2 √inputs) as in the PETS reference, biases zero. Both trainers start from these draws.
pub(super) fn initial_weights(
    dims: &[usize],
    rng: &mut ChaCha8Rng,
) -> Vec<(usize, usize, Vec<f32>)> {
    dims.windows(2)
        .map(|w| {
            let (i, o) = (w[0], w[1]);
            let std = 1.0 / (2.0 * (i as f32).sqrt());
            let values: Vec<f32> = (0..i * o)
                .map(|_| (crate::sim::rng::standard_normal(rng)).clamp(-2.0, 2.0) * std)
                .collect();
            (i, o, values)
        })
        .collect()
}

#[inline(always)]
pub(super) fn adam_step(
    values: &mut [f32],
    grads: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    lr: f32,
    t: i32,
) {
    let (b1, b2, eps) = (0.9f32, 0.999f32, 1e-8f32);
    let c1 = 1.0 - b1.powi(t);
    let c2 = 1.0 - b2.powi(t);
    assert!(grads.len() == values.len() && m.len() == values.len() && v.len() == values.len());
    // Zipped (no bounds checks) so that it vectorizes; the same operations in the same order.
    for (((x, g), m), v) in values
        .iter_mut()
        .zip(grads)
        .zip(m.iter_mut())
        .zip(v.iter_mut())
    {
        *m = b1 * *m + (1.0 - b1) * g;
        *v = b2 * *v + (1.0 - b2) * g * g;
        *x -= lr * (*m / c1) / ((*v / c2).sqrt() + eps);
    }
}

/// Normalized inputs (state, action) into `x` and targets (delta) into `y` of the given rows.
pub(super) fn rows_to_vecs(
    data: &Dataset,
    rows: &[usize],
    [sn, an, dn]: [&Normalizer; 3],
    x: &mut Vec<f32>,
    y: &mut Vec<f32>,
) {
    let (s, a) = (data.header.state_dim, data.header.action_dim);
    x.clear();
    y.clear();
    let mut features = Vec::with_capacity(s);
    for &r in rows {
        super::dataset::push_model_input(
            data.header.layout(),
            &data.states[r * s..(r + 1) * s],
            &data.actions[r * a..(r + 1) * a],
            [sn, an],
            &mut features,
            x,
        );
        y.extend(
            data.deltas[r * s..(r + 1) * s]
                .iter()
                .enumerate()
                .map(|(i, v)| dn.apply(i, *v)),
        );
    }
}

/// Every row of a dataset through [`rows_to_vecs`] once, so that a batch (either trainer's)
/// copies its rows instead of normalizing them again at every step (the same values: each
/// row's are its own).
pub(super) struct NormalizedRows {
    x: Vec<f32>,
    y: Vec<f32>,
    inputs: usize,
    outputs: usize,
}

impl NormalizedRows {
    pub(super) fn new(data: &Dataset, norms: [&Normalizer; 3]) -> NormalizedRows {
        let all: Vec<usize> = (0..data.len()).collect();
        let (mut x, mut y) = (Vec::new(), Vec::new());
        rows_to_vecs(data, &all, norms, &mut x, &mut y);
        let n = data.len().max(1);
        NormalizedRows {
            inputs: x.len() / n,
            outputs: y.len() / n,
            x,
            y,
        }
    }

    /// [`rows_to_vecs`] of `rows`, copied.
    pub(super) fn gather(&self, rows: &[usize], x: &mut Vec<f32>, y: &mut Vec<f32>) {
        let (i, o) = (self.inputs, self.outputs);
        x.clear();
        y.clear();
        for &r in rows {
            x.extend_from_slice(&self.x[r * i..(r + 1) * i]);
            y.extend_from_slice(&self.y[r * o..(r + 1) * o]);
        }
    }
}

/// What one member's gradient step reads (shared by the training threads).
pub(super) struct MemberStep<'a> {
    pub(super) data: &'a Dataset,
    /// `data`'s rows normalized (by the state, action and delta normalizers), which the
    /// batches copy theirs from.
    pub(super) normalized: &'a NormalizedRows,
    pub(super) max_lv: &'a [f32],
    pub(super) min_lv: &'a [f32],
    pub(super) cfg: &'a TrainConfig,
    /// Adam's step count.
    pub(super) t: i32,
}

/// What a member's step gives back to the ensemble.
pub(super) struct MemberOutcome {
    /// Gradients of the log-variance bounds (upper, lower), for the NLL.
    pub(super) bound_grads: Option<[Vec<f32>; 2]>,
    /// Rows trained on.
    pub(super) rows: usize,
}

/// One member's gradients: per layer the weights' (`inputs × outputs`) and the bias's, and the
/// log-variance bounds' (upper, lower) for the NLL.
#[derive(Debug, Clone)]
pub(super) struct Gradients {
    pub(super) weights: Vec<Vec<f32>>,
    pub(super) biases: Vec<Vec<f32>>,
    pub(super) bounds: Option<[Vec<f32>; 2]>,
}

/// The gradients of one member's loss on `rows` by both trainers, from the same weights (the
/// kernel's first): for testing the kernel trainer against dfdx.
#[cfg(test)]
pub(super) fn gradients_both_ways(
    step: &MemberStep,
    member: &Member,
    rows: &[usize],
) -> (Gradients, Gradients) {
    let dev = Cpu::default();
    let initial: Vec<_> = member
        .layers
        .iter()
        .map(|l| (l.inputs, l.outputs, l.weights.clone()))
        .collect();
    let mut p = MemberParams::new(&dev, initial);
    for (b, l) in p.biases.iter_mut().zip(&member.layers) {
        b.copy_from(&l.bias);
    }
    let path = crate::nn::kernel::KernelPath::widest();
    let kernel = kernel::gradients(path, step, member, rows);
    (kernel, step.dfdx_gradients(&dev, &p, rows))
}

/// Where a training run is, after each epoch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochProgress {
    /// Epochs done, from 1.
    pub epoch: usize,
    /// Epochs in all.
    pub epochs: usize,
    /// Validation mean squared error now (normalized targets).
    pub validation_mse: f32,
    /// The validation error of predicting no change, for comparison.
    pub constant_baseline_mse: f32,
}

/// The members while they train, on either trainer.
enum Members {
    Dfdx {
        dev: Cpu,
        params: Vec<MemberParams>,
        /// One single-worker rayon pool per training thread: dfdx's matrix products ask rayon
        /// for parallelism, and with the members already spread over the cores they only
        /// contend (members on 2 threads: 38.6k samples/s with one worker each, 27.8k with a
        /// shared pool).
        pools: Vec<rayon::ThreadPool>,
        /// The threads the members step on, one per pool.
        crew: pieces::Crew,
        /// The held-out rows as tensors, made at the first evaluation.
        validation_tensors: Option<(T2, T2)>,
    },
    Kernel(KernelMembers),
}

impl Members {
    /// One Adam step of every member, member `k` on `rows_of(k)`, the members split over
    /// `threads` threads in fixed chunks; the outcomes in member order.
    fn step<'r>(
        &mut self,
        step: &MemberStep,
        rows_of: &(dyn Fn(usize) -> &'r [usize] + Sync),
        threads: usize,
    ) -> Vec<MemberOutcome> {
        match self {
            Members::Dfdx {
                dev,
                params,
                pools,
                crew,
                ..
            } => {
                let dev = &*dev;
                crew.split_members(params, pools, &|k, p, pool| {
                    pool.install(|| step.run_dfdx(dev, p, rows_of(k)))
                })
            }
            Members::Kernel(members) => members.step(step, rows_of, threads),
        }
    }

    /// Validation MSE and NLL (per value) of the members' mean predictions.
    fn evaluate(
        &mut self,
        validation: &Validation,
        max_lv: &[f32],
        min_lv: &[f32],
        threads: usize,
    ) -> (f32, f32) {
        match self {
            Members::Dfdx {
                dev,
                params,
                validation_tensors,
                ..
            } => {
                let s = max_lv.len();
                let lvt = |v: &[f32]| -> T1 { dev.tensor_from_vec(v.to_vec(), (s,)) };
                let (x, y) = validation_tensors.get_or_insert_with(|| {
                    let inputs = validation.x.len() / validation.rows.max(1);
                    (
                        dev.tensor_from_vec(validation.x.clone(), (validation.rows, inputs)),
                        dev.tensor_from_vec(validation.y.clone(), (validation.rows, s)),
                    )
                });
                evaluate(params, x, y, &lvt(max_lv), &lvt(min_lv), s)
            }
            Members::Kernel(members) => members.evaluate(validation, max_lv, min_lv, threads),
        }
    }

    fn into_members(self) -> Vec<Member> {
        match self {
            Members::Dfdx { params, .. } => params.iter().map(MemberParams::to_member).collect(),
            Members::Kernel(members) => members.to_members(),
        }
    }
}

/// The held-out rows, normalized: `rows × inputs` and `rows × state_dim`.
pub(super) struct Validation {
    pub(super) rows: usize,
    pub(super) x: Vec<f32>,
    pub(super) y: Vec<f32>,
}

/// Trains an ensemble on a dataset; `progress` is told after each epoch.
pub fn train(
    data: &Dataset,
    scenario: &Scenario,
    cfg: &TrainConfig,
    progress: &mut dyn FnMut(&EpochProgress),
) -> super::Result<(Ensemble, TrainReport)> {
    let h = &data.header;
    super::ensure!(data.len() >= 20, "too few rows to train on: {}", data.len());
    // A small dataset's epochs raised to `min_steps` gradient steps (recorded in the model).
    let cfg = &cfg.for_rows(data.len(), cfg.min_steps);
    super::ensure!(
        cfg.ensemble >= 1 && cfg.hidden_layers >= 1 && cfg.hidden_units >= 1,
        "empty network"
    );
    let (s, a) = (h.state_dim, h.action_dim);
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut order: Vec<usize> = (0..data.len()).collect();
    for i in (1..order.len()).rev() {
        order.swap(i, rng.random_range(0..=i));
    }
    let holdout = cfg.holdout_rows(data.len());
    let (val_rows, train_rows) = order.split_at(holdout);
    let train_rows = train_rows.to_vec();
    // Normalizers from the training rows only.
    let gather = |v: &[f32], dim: usize| -> Vec<f32> {
        train_rows
            .iter()
            .flat_map(|&r| v[r * dim..(r + 1) * dim].to_vec())
            .collect()
    };
    let state_norm = Normalizer::fit(&gather(&data.states, s), s);
    let delta_norm = Normalizer::fit(&gather(&data.deltas, s), s);
    // Actions are normalized too: their spread in flight data is a few hundredths, far smaller
    // than the normalized states beside them, and the network would all but ignore them.
    let action_norm = Normalizer::fit(&gather(&data.actions, a), a);
    let norms = [&state_norm, &action_norm, &delta_norm];

    let mut dims = vec![s + a];
    dims.extend(std::iter::repeat_n(cfg.hidden_units, cfg.hidden_layers));
    dims.push(2 * s);
    let initial: Vec<_> = (0..cfg.ensemble)
        .map(|_| initial_weights(&dims, &mut rng))
        .collect();
    let threads = match cfg.threads {
        0 => crate::nn::cpu::default_threads(),
        n => n,
    };
    // dfdx steps whole members on their threads; the kernel cuts every member's step into
    // pieces for all of them (`kernel::KernelMembers::step`).
    let threads = match cfg.trainer {
        Trainer::Dfdx => threads.clamp(1, cfg.ensemble),
        Trainer::Kernel => threads.max(1),
    };
    let mut members = match cfg.trainer {
        Trainer::Dfdx => {
            let dev = Cpu::seed_from_u64(cfg.seed);
            let params = initial
                .into_iter()
                .map(|layers| MemberParams::new(&dev, layers))
                .collect();
            let pools = (0..threads)
                .map(|_| rayon::ThreadPoolBuilder::new().num_threads(1).build())
                .collect::<Result<Vec<_>, _>>()
                .map_err(|e| super::PetsError::Invalid(format!("training threads: {e}")))?;
            Members::Dfdx {
                dev,
                params,
                crew: pieces::Crew::new(pools.len()),
                pools,
                validation_tensors: None,
            }
        }
        Trainer::Kernel => {
            let path = match cfg.kernel {
                Some(path) => path,
                None => {
                    crate::nn::kernel::KernelPath::from_env().map_err(super::PetsError::Invalid)?
                }
            };
            Members::Kernel(KernelMembers::new(path, initial))
        }
    };
    let normalized = NormalizedRows::new(data, norms);
    let mut max_lv = vec![0.5f32; s];
    let mut min_lv = vec![-10.0f32; s];
    let (mut lv_m, mut lv_v) = (vec![vec![0.0f32; s]; 2], vec![vec![0.0f32; s]; 2]);
    let bootstraps: Vec<Vec<usize>> = (0..cfg.ensemble)
        .map(|_| {
            (0..train_rows.len())
                .map(|_| train_rows[rng.random_range(0..train_rows.len())])
                .collect()
        })
        .collect();
    let mut validation = Validation {
        rows: val_rows.len(),
        x: Vec::new(),
        y: Vec::new(),
    };
    rows_to_vecs(data, val_rows, norms, &mut validation.x, &mut validation.y);
    let (initial_mse, _) = members.evaluate(&validation, &max_lv, &min_lv, threads);
    // Constant baseline: predict the training mean delta (zero in normalized units).
    let baseline =
        validation.y.iter().map(|v| v * v).sum::<f32>() / validation.y.len().max(1) as f32;

    let (batch, batches) = cfg.batches(train_rows.len());
    let mut t = 0i32;
    let started = std::time::Instant::now();
    let mut samples = 0usize;
    for epoch in 0..cfg.epochs {
        let mut perms: Vec<Vec<usize>> = bootstraps.clone();
        for p in &mut perms {
            for i in (1..p.len()).rev() {
                p.swap(i, rng.random_range(0..=i));
            }
        }
        for b in 0..batches {
            t += 1;
            // Every member's step on its own (members split over the threads), then the
            // log-variance bounds' gradients summed in member order: the same bits for any
            // thread count.
            let step = MemberStep {
                data,
                normalized: &normalized,
                max_lv: &max_lv,
                min_lv: &min_lv,
                cfg,
                t,
            };
            let rows_of = |k: usize| &perms[k][b * batch..((b + 1) * batch).min(perms[k].len())];
            let outcomes = members.step(&step, &rows_of, threads);
            let mut lv_grads = [vec![0.0f32; s], vec![0.0f32; s]];
            for outcome in &outcomes {
                if let Some([hi, lo]) = &outcome.bound_grads {
                    for (acc, g) in lv_grads[0].iter_mut().zip(hi) {
                        *acc += g;
                    }
                    for (acc, g) in lv_grads[1].iter_mut().zip(lo) {
                        *acc += g;
                    }
                }
                samples += outcome.rows;
            }
            if cfg.loss == Loss::Nll {
                adam_step(
                    &mut max_lv,
                    &lv_grads[0],
                    &mut lv_m[0],
                    &mut lv_v[0],
                    cfg.learning_rate,
                    t,
                );
                adam_step(
                    &mut min_lv,
                    &lv_grads[1],
                    &mut lv_m[1],
                    &mut lv_v[1],
                    cfg.learning_rate,
                    t,
                );
            }
        }
        let (mse, _) = members.evaluate(&validation, &max_lv, &min_lv, threads);
        progress(&EpochProgress {
            epoch: epoch + 1,
            epochs: cfg.epochs,
            validation_mse: mse,
            constant_baseline_mse: baseline,
        });
    }
    let samples_per_s = samples as f64 / started.elapsed().as_secs_f64().max(1e-9);
    let (validation_mse, validation_nll) = members.evaluate(&validation, &max_lv, &min_lv, threads);
    let model = Ensemble {
        format: MODEL_FORMAT.into(),
        scenario: h.scenario.clone(),
        scenario_hash: scenario_hash(scenario),
        drones: h.drones,
        payload: h.payload,
        leader: h.leader,
        state_dim: s,
        action_dim: a,
        state_norm,
        action_norm,
        delta_norm,
        max_logvar: max_lv,
        min_logvar: min_lv,
        members: members.into_members(),
        train: cfg.clone(),
    };
    let report = TrainReport {
        train_rows: train_rows.len(),
        validation_rows: val_rows.len(),
        initial_validation_mse: initial_mse,
        validation_mse,
        validation_nll,
        constant_baseline_mse: baseline,
        samples_per_s,
    };
    Ok((model, report))
}
