//! dfdx's training of a member (`--trainer dfdx`, the reference the kernel trainer is tested
//! against; the shipped models were made with it), and dfdx's forward for checking the kernels.

use super::{adam_step, Gradients, MemberOutcome, MemberStep, NormalizedRows};
use crate::nn::mlp::{Layer, Member};
use crate::pets::dataset::Dataset;
use crate::pets::model::{Ensemble, Loss};
use ::dfdx::prelude::*;

pub(super) type T2 = Tensor<(usize, usize), f32, Cpu>;
pub(super) type T1 = Tensor<(usize,), f32, Cpu>;

/// One member's parameters as dfdx tensors, with Adam moments.
pub(super) struct MemberParams {
    pub(super) weights: Vec<T2>,
    pub(super) biases: Vec<T1>,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
}

impl MemberParams {
    pub(super) fn new(dev: &Cpu, initial: Vec<(usize, usize, Vec<f32>)>) -> MemberParams {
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
    pub(super) fn to_member(&self) -> Member {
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

pub(super) type Traced2 = Tensor<(usize, usize), f32, Cpu, OwnedTape<f32, Cpu>>;

/// `x · sigmoid(x)` with gradients through both factors (dfdx 0.13 has no SiLU). The sigmoid
/// branch shares `x`'s tape, so backprop reaches `x` along both paths.
pub(super) fn silu(x: Traced2) -> Traced2 {
    let (x, tape) = x.split_tape();
    let s = x.clone().put_tape(tape).sigmoid();
    let (s, tape) = s.split_tape();
    x.put_tape(tape) * s
}

pub(super) fn softplus_t(x: Traced2) -> Traced2 {
    (x.exp() + 1.0).ln()
}

/// Forward of one member with the tape: (mean, bounded log-variance), normalized units.
pub(super) fn forward_traced(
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

/// The loss of one batch, with the tape.
pub(super) fn batch_loss(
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

/// The normalized `rows` as dfdx tensors.
pub(super) fn rows_to_tensors(
    dev: &Cpu,
    data: &Dataset,
    normalized: &NormalizedRows,
    rows: &[usize],
) -> (T2, T2) {
    let (s, a) = (data.header.state_dim, data.header.action_dim);
    let (mut x, mut y) = (Vec::new(), Vec::new());
    normalized.gather(rows, &mut x, &mut y);
    (
        dev.tensor_from_vec(x, (rows.len(), s + a)),
        dev.tensor_from_vec(y, (rows.len(), s)),
    )
}

/// Validation MSE and NLL (per value) of the ensemble mean prediction on `x`, `y`.
pub(super) fn evaluate(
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

impl MemberStep<'_> {
    /// One Adam step of member `p` on `rows`, with dfdx.
    pub(super) fn run_dfdx(
        &self,
        dev: &Cpu,
        p: &mut MemberParams,
        rows: &[usize],
    ) -> MemberOutcome {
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
    pub(super) fn dfdx_gradients(&self, dev: &Cpu, p: &MemberParams, rows: &[usize]) -> Gradients {
        let (cfg, s) = (self.cfg, self.data.header.state_dim);
        let (x, y) = rows_to_tensors(dev, self.data, self.normalized, rows);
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
