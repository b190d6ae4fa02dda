//! The dynamics model: an ensemble of B probabilistic MLPs (SiLU hidden layers) that predict the
//! mean and log-variance of the normalized state delta from the normalized state and the action
//! (thesis §3.3.2, PETS). Trained on the planner's kernel (`pets::trainer`, the default) or with
//! dfdx on runtime-shaped tensors (`Trainer::Dfdx`, the reference): Gaussian negative
//! log-likelihood with soft-bounded, learned log-variance limits (the PETS paper), or MSE (the
//! thesis); Adam; each member on its own bootstrap of the training rows.

use super::dataset::{scenario_hash, Dataset, Normalizer};
use crate::scenario::Scenario;
use dfdx::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The format name of model files (safetensors with this header).
pub const MODEL_FORMAT: &str = "skyhaul-ensemble-3";

/// The models embedded in the binary, by scenario name.
const SHIPPED: &[(&str, &[u8])] = &[
    (
        "default",
        include_bytes!("../../assets/models/default.safetensors"),
    ),
    (
        "single_payload",
        include_bytes!("../../assets/models/single_payload.safetensors"),
    ),
    (
        "single",
        include_bytes!("../../assets/models/single.safetensors"),
    ),
];

/// The training loss.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Loss {
    /// Gaussian negative log-likelihood with bounded log-variance (PETS).
    Nll,
    /// Mean squared error of the mean (the thesis).
    Mse,
}

/// What computes the members' gradients.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Trainer {
    /// Forward, backward and Adam written out on the planner's fixed-order kernel
    /// (`pets::trainer`): the same bits for any thread count and kernel path.
    #[default]
    Kernel,
    /// dfdx's autograd: the reference, and what the shipped models were trained with.
    Dfdx,
}

impl Trainer {
    fn dfdx() -> Trainer {
        Trainer::Dfdx
    }

    fn is_dfdx(&self) -> bool {
        *self == Trainer::Dfdx
    }
}

/// How to train.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Ensemble members.
    pub ensemble: usize,
    /// Hidden layers.
    pub hidden_layers: usize,
    /// Units per hidden layer.
    pub hidden_units: usize,
    /// Loss.
    pub loss: Loss,
    /// Adam learning rate.
    pub learning_rate: f32,
    /// Rows per gradient step and member.
    pub batch_size: usize,
    /// Passes over the training rows.
    pub epochs: usize,
    /// Fraction of rows held out for validation.
    pub holdout_fraction: f32,
    /// Seed of initialization, bootstraps and batches.
    pub seed: u64,
    /// What computes the gradients (files from before it existed were trained with dfdx, and
    /// dfdx-trained models leave it out, so their files stay byte for byte as they were).
    #[serde(default = "Trainer::dfdx", skip_serializing_if = "Trainer::is_dfdx")]
    pub trainer: Trainer,
    /// The kernel trainer's path (None: `SKYHAUL_KERNEL` or the widest). Not saved: every path
    /// gives the same bits.
    #[serde(skip)]
    pub kernel: Option<super::kernel::KernelPath>,
    /// Threads the members are trained on (0: every core). Not saved: the model is the same
    /// bits for any count.
    #[serde(skip)]
    pub threads: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            ensemble: 5,
            hidden_layers: 3,
            hidden_units: 128,
            loss: Loss::Nll,
            learning_rate: 1e-3,
            batch_size: 256,
            epochs: 40,
            holdout_fraction: 0.1,
            seed: 1,
            trainer: Trainer::default(),
            kernel: None,
            threads: 0,
        }
    }
}

/// One dense layer, `y = x W + b`, W row-major `inputs × outputs`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Layer {
    /// Inputs.
    pub inputs: usize,
    /// Outputs.
    pub outputs: usize,
    /// Weights, `inputs × outputs`.
    pub weights: Vec<f32>,
    /// Biases.
    pub bias: Vec<f32>,
}

/// One ensemble member: hidden layers with SiLU, then a linear layer to `2 × state_dim`
/// (mean, raw log-variance).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Member {
    /// The layers, input first.
    pub layers: Vec<Layer>,
}

/// A trained ensemble with everything needed to use it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ensemble {
    /// Format name and version.
    pub format: String,
    /// Scenario it was trained for.
    pub scenario: String,
    /// Hash of that scenario's text.
    pub scenario_hash: u64,
    /// Drones and payload (the state layout).
    pub drones: usize,
    /// Whether there is a payload.
    pub payload: bool,
    /// The leader (positions are taken relative to it).
    #[serde(default)]
    pub leader: usize,
    /// State length.
    pub state_dim: usize,
    /// Action length.
    pub action_dim: usize,
    /// Normalizer of states (inputs).
    pub state_norm: Normalizer,
    /// Normalizer of actions (inputs).
    pub action_norm: Normalizer,
    /// Normalizer of deltas (outputs).
    pub delta_norm: Normalizer,
    /// Upper log-variance bound per output (learned).
    pub max_logvar: Vec<f32>,
    /// Lower log-variance bound per output (learned).
    pub min_logvar: Vec<f32>,
    /// The members.
    pub members: Vec<Member>,
    /// How it was trained.
    pub train: TrainConfig,
}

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

impl Ensemble {
    /// Input length (state and action).
    pub fn input_dim(&self) -> usize {
        self.state_dim + self.action_dim
    }

    /// An untrained ensemble with uniform random weights (for benchmarks and tests).
    pub fn random(
        state_dim: usize,
        action_dim: usize,
        drones: usize,
        payload: bool,
        hidden: &[usize],
        members: usize,
        seed: u64,
    ) -> Ensemble {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut dims = vec![state_dim + action_dim];
        dims.extend_from_slice(hidden);
        dims.push(2 * state_dim);
        let members = (0..members)
            .map(|_| Member {
                layers: dims
                    .windows(2)
                    .map(|d| Layer {
                        inputs: d[0],
                        outputs: d[1],
                        weights: (0..d[0] * d[1])
                            .map(|_| rng.random_range(-0.3..0.3))
                            .collect(),
                        bias: (0..d[1]).map(|_| rng.random_range(-0.1..0.1)).collect(),
                    })
                    .collect(),
            })
            .collect();
        Ensemble {
            format: MODEL_FORMAT.into(),
            scenario: "random".into(),
            scenario_hash: 0,
            drones,
            payload,
            leader: 0,
            state_dim,
            action_dim,
            state_norm: Normalizer::identity(state_dim),
            action_norm: Normalizer::identity(action_dim),
            delta_norm: Normalizer::identity(state_dim),
            max_logvar: vec![0.5; state_dim],
            min_logvar: vec![-10.0; state_dim],
            members,
            train: TrainConfig::default(),
        }
    }

    /// Saves the model: a safetensors file (`member<m>.layer<l>.weight`, `inputs × outputs`,
    /// and `.bias`), everything else in its `skyhaul` header.
    pub fn save(&self, path: &Path) -> super::Result<()> {
        let (header, tensors) = self.split();
        let named: Vec<(String, Vec<usize>, &[f32])> = tensors
            .iter()
            .map(|(n, shape, d)| (n.clone(), shape.clone(), d.as_slice()))
            .collect();
        super::tensors::write(path, &header, &named)?;
        Ok(())
    }

    /// The header (the model without its weights) and the weight tensors.
    #[allow(clippy::type_complexity)]
    fn split(&self) -> (Ensemble, Vec<(String, Vec<usize>, Vec<f32>)>) {
        let mut header = self.clone();
        header.format = MODEL_FORMAT.into();
        let mut tensors = Vec::new();
        for (m, member) in header.members.iter_mut().enumerate() {
            for (l, layer) in member.layers.iter_mut().enumerate() {
                let weights = std::mem::take(&mut layer.weights);
                let bias = std::mem::take(&mut layer.bias);
                tensors.push((
                    format!("member{m}.layer{l}.weight"),
                    vec![layer.inputs, layer.outputs],
                    weights,
                ));
                tensors.push((
                    format!("member{m}.layer{l}.bias"),
                    vec![layer.outputs],
                    bias,
                ));
            }
        }
        (header, tensors)
    }

    /// Loads a model file (safetensors; a file of the old JSON format is refused, naming it).
    pub fn load(path: &Path) -> super::Result<Ensemble> {
        let bytes = std::fs::read(path)
            .map_err(|e| super::PetsError::Invalid(format!("{}: {e}", path.display())))?;
        Self::from_safetensors(&bytes, &path.display().to_string())
    }

    /// Reads a model from a safetensors file's bytes; `origin` names it in errors.
    pub fn from_safetensors(bytes: &[u8], origin: &str) -> super::Result<Ensemble> {
        let (mut model, mut tensors): (Ensemble, _) =
            super::tensors::decode(bytes, origin, MODEL_FORMAT)?;
        for (m, member) in model.members.iter_mut().enumerate() {
            for (l, layer) in member.layers.iter_mut().enumerate() {
                let (i, o) = (layer.inputs, layer.outputs);
                let mut take = |name: String, shape: &[usize]| {
                    super::tensors::take(&mut tensors, &name, shape, origin)
                };
                layer.weights = take(format!("member{m}.layer{l}.weight"), &[i, o])?;
                layer.bias = take(format!("member{m}.layer{l}.bias"), &[o])?;
            }
        }
        Ok(model)
    }

    /// The model shipped inside the binary for the scenario named `scenario`, if there is one
    /// (`assets/models/<name>.json`, embedded at build time so an installed binary has it).
    pub fn shipped(scenario: &str) -> Option<super::Result<Ensemble>> {
        SHIPPED
            .iter()
            .find(|(name, _)| *name == scenario)
            .map(|(name, bytes)| {
                Self::from_safetensors(bytes, &format!("the shipped model `{name}`"))
            })
    }

    /// Checks that the model fits a scenario (same state layout; warns via the error text when the
    /// scenario text differs but the layout fits is not an error).
    pub fn check_fits(&self, s: &Scenario) -> super::Result<()> {
        let dim = crate::sim::state::state_dim(s.team.drones, s.payload.enabled);
        super::ensure!(
            self.drones == s.team.drones && self.payload == s.payload.enabled && self.state_dim == dim,
            "the model was trained for scenario `{}` ({} drones, payload {}, state {} values); scenario `{}` has {} drones, payload {}, state {} values",
            self.scenario,
            self.drones,
            self.payload,
            self.state_dim,
            s.name,
            s.team.drones,
            s.payload.enabled,
            dim
        );
        Ok(())
    }

    /// Whether the model was trained on exactly this scenario text.
    pub fn same_scenario(&self, s: &Scenario) -> bool {
        self.scenario_hash == scenario_hash(s)
    }
}

type T2 = Tensor<(usize, usize), f32, Cpu>;
type T1 = Tensor<(usize,), f32, Cpu>;

/// One member's parameters as dfdx tensors, with Adam moments.
struct MemberParams {
    weights: Vec<T2>,
    biases: Vec<T1>,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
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

impl MemberParams {
    fn new(dev: &Cpu, initial: Vec<(usize, usize, Vec<f32>)>) -> MemberParams {
        let mut weights = Vec::new();
        let mut biases = Vec::new();
        for (i, o, values) in initial {
            weights.push(dev.tensor_from_vec(values, (i, o)));
            biases.push(dev.tensor_from_vec(vec![0.0; o], (o,)));
        }
        let sizes: Vec<usize> = weights
            .iter()
            .map(|w| w.shape().0 * w.shape().1)
            .chain(biases.iter().map(|b| b.shape().0))
            .collect();
        MemberParams {
            weights,
            biases,
            m: sizes.iter().map(|n| vec![0.0; *n]).collect(),
            v: sizes.iter().map(|n| vec![0.0; *n]).collect(),
        }
    }

    /// The member as a model's layers.
    fn to_member(&self) -> Member {
        Member {
            layers: self
                .weights
                .iter()
                .zip(&self.biases)
                .map(|(w, b)| Layer {
                    inputs: w.shape().0,
                    outputs: w.shape().1,
                    weights: w.as_vec(),
                    bias: b.as_vec(),
                })
                .collect(),
        }
    }
}

type Traced2 = Tensor<(usize, usize), f32, Cpu, OwnedTape<f32, Cpu>>;

/// `x · sigmoid(x)` with gradients through both factors (dfdx 0.13 has no SiLU). The sigmoid
/// branch shares `x`'s tape, so backprop reaches `x` along both paths.
fn silu(x: Traced2) -> Traced2 {
    let (x, tape) = x.split_tape();
    let s = x.clone().put_tape(tape).sigmoid();
    let (s, tape) = s.split_tape();
    x.put_tape(tape) * s
}

fn softplus_t(x: Traced2) -> Traced2 {
    (x.exp() + 1.0).ln()
}

/// Forward of one member with the tape: (mean, bounded log-variance), normalized units.
fn forward_traced(
    p: &MemberParams,
    x: &T2,
    max_lv: &T1,
    min_lv: &T1,
    state_dim: usize,
) -> (Traced2, T2) {
    let rows = x.shape().0;
    let mut h: Traced2 = x.leaky_trace();
    let last = p.weights.len() - 1;
    for (k, (w, b)) in p.weights.iter().zip(&p.biases).enumerate() {
        let o = w.shape().1;
        let z = h.matmul(w.clone()) + b.clone().broadcast_like::<_, Axis<0>>(&(rows, o));
        h = if k < last { silu(z) } else { z };
    }
    let (out, tape) = h.split_tape();
    let mean = out
        .clone()
        .put_tape(tape)
        .slice((.., 0..state_dim))
        .realize::<(usize, usize)>();
    let (mean, tape) = mean.split_tape();
    let raw = out
        .put_tape(tape)
        .slice((.., state_dim..2 * state_dim))
        .realize::<(usize, usize)>();
    let hi: T2 = max_lv
        .clone()
        .broadcast_like::<_, Axis<0>>(&(rows, state_dim));
    let lo: T2 = min_lv
        .clone()
        .broadcast_like::<_, Axis<0>>(&(rows, state_dim));
    // logvar = hi − softplus(hi − raw); logvar = lo + softplus(logvar − lo). The traced tensor
    // always stands on the left of an operation.
    let (raw, tape) = raw.split_tape();
    let upper = softplus_t(raw.put_tape(tape).negate() + hi.clone()).negate() + hi;
    let lv = softplus_t(upper - lo.clone()) + lo;
    let (lv, tape) = lv.split_tape();
    // The mean carries the tape; the log-variance's id is on it.
    (mean.put_tape(tape), lv)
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

/// The loss of one batch, with the tape.
fn batch_loss(
    mean: Traced2,
    lv: T2,
    y: &T2,
    loss: Loss,
) -> Tensor<(), f32, Cpu, OwnedTape<f32, Cpu>> {
    let err = (mean - y.clone()).square();
    match loss {
        Loss::Mse => err.mean(),
        Loss::Nll => {
            // mean((μ − y)² · exp(−logvar) + logvar), threading the one tape through logvar's ops.
            let (err, tape) = err.split_tape();
            let inv_var = lv.clone().put_tape(tape).negate().exp();
            let (inv_var, tape) = inv_var.split_tape();
            let weighted = err.put_tape(tape) * inv_var;
            (weighted + lv).mean()
        }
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
        super::dataset::model_features(
            &data.states[r * s..(r + 1) * s],
            data.header.drones,
            data.header.payload,
            data.header.leader,
            &mut features,
        );
        x.extend(features.iter().enumerate().map(|(i, v)| sn.apply(i, *v)));
        x.extend(
            data.actions[r * a..(r + 1) * a]
                .iter()
                .enumerate()
                .map(|(i, v)| an.apply(i, *v)),
        );
        y.extend(
            data.deltas[r * s..(r + 1) * s]
                .iter()
                .enumerate()
                .map(|(i, v)| dn.apply(i, *v)),
        );
    }
}

/// [`rows_to_vecs`] as dfdx tensors.
fn rows_to_tensors(dev: &Cpu, data: &Dataset, rows: &[usize], norms: [&Normalizer; 3]) -> (T2, T2) {
    let (s, a) = (data.header.state_dim, data.header.action_dim);
    let (mut x, mut y) = (Vec::new(), Vec::new());
    rows_to_vecs(data, rows, norms, &mut x, &mut y);
    (
        dev.tensor_from_vec(x, (rows.len(), s + a)),
        dev.tensor_from_vec(y, (rows.len(), s)),
    )
}

/// Validation MSE and NLL (per value) of the ensemble mean prediction on `x`, `y`.
fn evaluate(
    members: &[MemberParams],
    x: &T2,
    y: &T2,
    max_lv: &T1,
    min_lv: &T1,
    state_dim: usize,
) -> (f32, f32) {
    let (mut mse, mut nll) = (0.0f32, 0.0f32);
    for p in members {
        let (mean, lv) = forward_traced(p, x, max_lv, min_lv, state_dim);
        let (mean, _) = mean.split_tape();
        let (m, l, t) = (mean.as_vec(), lv.as_vec(), y.as_vec());
        let n = t.len().max(1) as f32;
        mse += m.iter().zip(&t).map(|(a, b)| (a - b).powi(2)).sum::<f32>() / n;
        nll += m
            .iter()
            .zip(&t)
            .zip(&l)
            .map(|((a, b), lv)| {
                0.5 * ((a - b).powi(2) * (-lv).exp() + lv + std::f32::consts::TAU.ln())
            })
            .sum::<f32>()
            / n;
    }
    let b = members.len().max(1) as f32;
    (mse / b, nll / b)
}

/// What one member's gradient step reads (shared by the training threads).
pub(super) struct MemberStep<'a> {
    pub(super) data: &'a Dataset,
    /// State, action and delta normalizers.
    pub(super) norms: [&'a Normalizer; 3],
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

impl MemberStep<'_> {
    /// One Adam step of member `p` on `rows`, with dfdx.
    fn run_dfdx(&self, dev: &Cpu, p: &mut MemberParams, rows: &[usize]) -> MemberOutcome {
        let (cfg, t) = (self.cfg, self.t);
        let grads = self.dfdx_gradients(dev, p, rows);
        let nw = p.weights.len();
        for (i, w) in p.weights.iter_mut().enumerate() {
            let mut values = w.as_vec();
            adam_step(
                &mut values,
                &grads.weights[i],
                &mut p.m[i],
                &mut p.v[i],
                cfg.learning_rate,
                t,
            );
            w.copy_from(&values);
        }
        for (i, bias) in p.biases.iter_mut().enumerate() {
            let mut values = bias.as_vec();
            adam_step(
                &mut values,
                &grads.biases[i],
                &mut p.m[nw + i],
                &mut p.v[nw + i],
                cfg.learning_rate,
                t,
            );
            bias.copy_from(&values);
        }
        MemberOutcome {
            bound_grads: grads.bounds,
            rows: rows.len(),
        }
    }

    /// The loss's gradients for member `p` on `rows`, by dfdx's autograd.
    fn dfdx_gradients(&self, dev: &Cpu, p: &MemberParams, rows: &[usize]) -> Gradients {
        let (cfg, s) = (self.cfg, self.data.header.state_dim);
        let (x, y) = rows_to_tensors(dev, self.data, rows, self.norms);
        let lvt = |v: &[f32]| -> T1 { dev.tensor_from_vec(v.to_vec(), (s,)) };
        let (hi, lo) = (lvt(self.max_lv), lvt(self.min_lv));
        let (mean, lv) = forward_traced(p, &x, &hi, &lo, s);
        let mut loss = batch_loss(mean, lv, &y, cfg.loss);
        if cfg.loss == Loss::Nll {
            // Keep the bounds tight (the PETS regularizer), on the same tape.
            let (l, tape) = loss.split_tape();
            let reg_hi = hi.clone().put_tape(tape).sum::<(), _>() * 0.01;
            let (reg_hi, tape) = reg_hi.split_tape();
            let reg_lo = lo.clone().put_tape(tape).sum::<(), _>() * -0.01;
            let (reg_lo, tape) = reg_lo.split_tape();
            loss = l.put_tape(tape) + reg_hi + reg_lo;
        }
        let grads = loss.backward();
        Gradients {
            weights: p.weights.iter().map(|w| grads.get(w).as_vec()).collect(),
            biases: p.biases.iter().map(|b| grads.get(b).as_vec()).collect(),
            bounds: (cfg.loss == Loss::Nll)
                .then(|| [grads.get(&hi).as_vec(), grads.get(&lo).as_vec()]),
        }
    }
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
    let path = super::kernel::KernelPath::widest();
    let kernel = super::trainer::gradients(path, step, member, rows);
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
        /// The held-out rows as tensors, made at the first evaluation.
        validation_tensors: Option<(T2, T2)>,
    },
    Kernel(super::trainer::KernelMembers),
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
                dev, params, pools, ..
            } => {
                let dev = &*dev;
                split_members(params, pools, &|k, p, pool| {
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

/// Runs `work(k, member k, its thread's context)` for every member, the members split over
/// one thread per context in fixed chunks (⌈members / contexts⌉ each); the results in member
/// order. Nothing crosses members, so the split does not change a bit.
pub(super) fn split_members<M: Send, C: Send, R: Send>(
    members: &mut [M],
    contexts: &mut [C],
    work: &(dyn Fn(usize, &mut M, &mut C) -> R + Sync),
) -> Vec<R> {
    let chunk = members.len().div_ceil(contexts.len().max(1)).max(1);
    std::thread::scope(|scope| {
        let handles: Vec<_> = members
            .chunks_mut(chunk)
            .zip(contexts.iter_mut())
            .enumerate()
            .map(|(c, (group, context))| {
                scope.spawn(move || {
                    group
                        .iter_mut()
                        .enumerate()
                        .map(|(j, m)| work(c * chunk + j, m, context))
                        .collect::<Vec<R>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("a training thread panicked"))
            .collect()
    })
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
    let holdout =
        ((data.len() as f32 * cfg.holdout_fraction).round() as usize).clamp(1, data.len() / 2);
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
        0 => super::planner::default_threads(),
        n => n,
    }
    .clamp(1, cfg.ensemble);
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
                pools,
                validation_tensors: None,
            }
        }
        Trainer::Kernel => {
            let path = match cfg.kernel {
                Some(path) => path,
                None => super::kernel::KernelPath::from_env().map_err(super::PetsError::Invalid)?,
            };
            Members::Kernel(super::trainer::KernelMembers::new(path, initial))
        }
    };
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

    let batch = cfg.batch_size.min(train_rows.len()).max(1);
    let batches = (train_rows.len() / batch).max(1);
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
                norms,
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

/// dfdx's forward of one member (no tape), for checking the fast forward: rows × 2·state_dim.
pub fn dfdx_forward(model: &Ensemble, member: usize, inputs: &[f32], rows: usize) -> Vec<f32> {
    let dev = Cpu::default();
    let mut h: T2 = dev.tensor_from_vec(inputs.to_vec(), (rows, model.input_dim()));
    let layers = &model.members[member].layers;
    for (k, l) in layers.iter().enumerate() {
        let w: T2 = dev.tensor_from_vec(l.weights.clone(), (l.inputs, l.outputs));
        let b: T1 = dev.tensor_from_vec(l.bias.clone(), (l.outputs,));
        let z = h.matmul(w) + b.broadcast_like::<_, Axis<0>>(&(rows, l.outputs));
        h = if k + 1 < layers.len() {
            z.clone() * z.sigmoid()
        } else {
            z
        };
    }
    h.as_vec()
}
