//! Ensemble training on the planner's kernel: the forward, the backward pass and Adam written
//! out for the one network PETS uses (SiLU hidden layers, a linear output of mean and raw
//! log-variance, the bounded log-variance and its Gaussian NLL, or MSE), instead of dfdx's
//! autograd. Every product — `z = b + x·W`, `∂W = xᵀ·∂z`, `∂x = ∂z·Wᵀ` — goes through
//! [`kernel::gemm`](crate::nn::kernel::gemm), one fused multiply-add chain per output in a fixed
//! order, so a model is the same bits on the scalar, AVX2 and AVX-512 paths and for any thread
//! count (members are split over the threads; nothing is summed across them but the
//! log-variance bounds' gradients, in member order, by the caller). The element-wise maths uses
//! `fastmath`'s exp and ln (plain IEEE operations), not the platform's libm.
//!
//! dfdx's training (`dfdx.rs`, `--trainer dfdx`) is the reference: the gradients agree with
//! it to float rounding (tested), and the shipped models were made with it.

#[cfg(test)]
use super::Gradients;
use super::{adam_step, rows_to_vecs, split_members, MemberOutcome, MemberStep, Validation};
use crate::nn::fastmath;
use crate::nn::kernel::{self, Aligned, Gemm, KernelPath, PackedMember};
use crate::nn::mlp::{Layer, Member};
use crate::pets::dataset::Dataset;
use crate::pets::model::Loss;

/// The members in the kernel's layout (weights `inputs × padded`), with Adam's moments in the
/// same layout (the padding's gradients are zero, so it stays zero).
pub(super) struct KernelMembers {
    path: KernelPath,
    members: Vec<KernelMember>,
    /// One per training thread, reused from step to step.
    workspaces: Vec<Workspace>,
}

struct KernelMember {
    net: PackedMember,
    /// Per layer: weights' first and second moments, then the bias's.
    moments: Vec<[Vec<f32>; 4]>,
}

/// A training thread's buffers.
#[derive(Default)]
struct Workspace {
    x: Vec<f32>,
    y: Vec<f32>,
    /// Per layer, `rows × padded`: the sums before SiLU.
    z: Vec<Aligned>,
    /// Per hidden layer, `rows × padded`: SiLU of `z`, and σ(z).
    h: Vec<Aligned>,
    sig: Vec<Aligned>,
    /// The loss's flat arrays (`rows × state_dim`): mean, raw log-variance, the bounds, the
    /// gradients of mean and raw log-variance, each value's share of the bounds' gradients.
    loss: [Vec<f32>; 8],
    /// The gradient of the current layer's sums, and of the one below.
    dz: Aligned,
    dz_below: Aligned,
    /// The gradient of the layer's input.
    dh: Aligned,
    /// The layer's weights, transposed (`outputs × padded inputs`).
    weights_t: Aligned,
    zeros: Aligned,
    /// Per layer: the gradient of the weights (`inputs × padded`) and of the bias.
    grad_w: Vec<Aligned>,
    grad_b: Vec<Vec<f32>>,
    forward: kernel::Buffers,
}

/// At least `len` values (the contents are not kept when it grows).
fn room(buffer: &mut Aligned, len: usize) {
    if buffer.len() < len {
        *buffer = Aligned::zeros(len);
    }
}

#[inline(always)]
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + fastmath::exp(-x))
}

#[inline(always)]
fn softplus(x: f32) -> f32 {
    fastmath::ln(1.0 + fastmath::exp(x))
}

/// The log-variance bound, as the dfdx trainer writes it: `u = hi − softplus(hi − raw)`,
/// `lv = lo + softplus(u − lo)`; gives `(lv, σ(hi − raw), σ(u − lo))`.
#[inline(always)]
fn bounded(raw: f32, hi: f32, lo: f32) -> (f32, f32, f32) {
    let a = hi - raw;
    let u = hi - softplus(a);
    let b = u - lo;
    (lo + softplus(b), sigmoid(a), sigmoid(b))
}

/// `to[c · to_stride + r] = from[r · from_stride + c]` for `rows × cols`, in 16 × 16 blocks
/// (both sides then touch few cache lines at a time).
#[inline(always)]
fn transpose(
    from: &[f32],
    from_stride: usize,
    rows: usize,
    cols: usize,
    to: &mut [f32],
    to_stride: usize,
) {
    const B: usize = 16;
    for r0 in (0..rows).step_by(B) {
        for c0 in (0..cols).step_by(B) {
            for r in r0..(r0 + B).min(rows) {
                for c in c0..(c0 + B).min(cols) {
                    to[c * to_stride + r] = from[r * from_stride + c];
                }
            }
        }
    }
}

impl KernelMembers {
    /// Members from their initial layers (`(inputs, outputs, weights)`, biases zero).
    pub(super) fn new(path: KernelPath, initial: Vec<Vec<(usize, usize, Vec<f32>)>>) -> Self {
        let members = initial
            .into_iter()
            .map(|layers| {
                let member = Member {
                    layers: layers
                        .into_iter()
                        .map(|(inputs, outputs, weights)| Layer {
                            inputs,
                            outputs,
                            weights,
                            bias: vec![0.0; outputs],
                        })
                        .collect(),
                };
                let net = PackedMember::pack(&member);
                let moments = net
                    .layers
                    .iter()
                    .map(|l| {
                        let (w, b) = (l.inputs * l.padded, l.padded);
                        [vec![0.0; w], vec![0.0; w], vec![0.0; b], vec![0.0; b]]
                    })
                    .collect();
                KernelMember { net, moments }
            })
            .collect();
        KernelMembers {
            path,
            members,
            workspaces: Vec::new(),
        }
    }

    /// The trained members, unpadded.
    pub(super) fn to_members(&self) -> Vec<Member> {
        self.members
            .iter()
            .map(|m| Member {
                layers: m
                    .net
                    .layers
                    .iter()
                    .map(|l| Layer {
                        inputs: l.inputs,
                        outputs: l.outputs,
                        weights: l.unpad(l.weights.as_slice()),
                        bias: l.bias.as_slice()[..l.outputs].to_vec(),
                    })
                    .collect(),
            })
            .collect()
    }

    /// Runs `work(member index, member, workspace)` for every member, the members split over
    /// `threads` threads in fixed chunks; the results in member order.
    fn each<R: Send>(
        &mut self,
        threads: usize,
        work: &(dyn Fn(usize, &mut KernelMember, &mut Workspace) -> R + Sync),
    ) -> Vec<R> {
        self.workspaces.resize_with(
            threads.clamp(1, self.members.len().max(1)),
            Workspace::default,
        );
        split_members(&mut self.members, &mut self.workspaces, work)
    }

    /// One Adam step of every member, member `k` on `rows_of(k)`.
    pub(super) fn step<'r>(
        &mut self,
        step: &MemberStep,
        rows_of: &(dyn Fn(usize) -> &'r [usize] + Sync),
        threads: usize,
    ) -> Vec<MemberOutcome> {
        let path = self.path;
        self.each(threads, &|k, member, ws| {
            member_step(path, step, member, rows_of(k), ws)
        })
    }

    /// Validation MSE and NLL per value of the members' predictions, averaged over members.
    pub(super) fn evaluate(
        &mut self,
        validation: &Validation,
        max_lv: &[f32],
        min_lv: &[f32],
        threads: usize,
    ) -> (f32, f32) {
        let path = self.path;
        let s = max_lv.len();
        let rows = validation.rows;
        let inputs = validation.x.len() / rows.max(1);
        let per_member = self.each(threads, &|_, member, ws| {
            let out = kernel::forward(
                path,
                &member.net,
                &validation.x,
                inputs,
                rows,
                &mut ws.forward,
            );
            let stride = member.net.output_stride();
            let (mut mse, mut nll) = (0.0f32, 0.0f32);
            for r in 0..rows {
                for j in 0..s {
                    let d = out[r * stride + j] - validation.y[r * s + j];
                    let (lv, _, _) = bounded(out[r * stride + s + j], max_lv[j], min_lv[j]);
                    mse += d * d;
                    nll += 0.5 * (d * d * fastmath::exp(-lv) + lv + std::f32::consts::TAU.ln());
                }
            }
            let n = (rows * s).max(1) as f32;
            (mse / n, nll / n)
        });
        let b = per_member.len().max(1) as f32;
        let (mse, nll) = per_member
            .iter()
            .fold((0.0, 0.0), |(a, c), (m, n)| (a + m, c + n));
        (mse / b, nll / b)
    }
}

/// One member's forward, backward and Adam step on `rows`. The element-wise work (SiLU, the
/// loss, Adam) is compiled once per vector width: plain IEEE arithmetic (Rust never fuses a
/// multiply and an add by itself), so the bits do not depend on the width.
fn member_step(
    path: KernelPath,
    step: &MemberStep,
    member: &mut KernelMember,
    rows: &[usize],
    ws: &mut Workspace,
) -> MemberOutcome {
    match path {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the training path is one this CPU runs (checked when it was chosen).
        KernelPath::Avx512 => unsafe { member_step_avx512(path, step, member, rows, ws) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        KernelPath::Avx2 => unsafe { member_step_avx2(path, step, member, rows, ws) },
        _ => member_step_body(path, step, member, rows, ws),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq")]
unsafe fn member_step_avx512(
    path: KernelPath,
    step: &MemberStep,
    member: &mut KernelMember,
    rows: &[usize],
    ws: &mut Workspace,
) -> MemberOutcome {
    member_step_body(path, step, member, rows, ws)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn member_step_avx2(
    path: KernelPath,
    step: &MemberStep,
    member: &mut KernelMember,
    rows: &[usize],
    ws: &mut Workspace,
) -> MemberOutcome {
    member_step_body(path, step, member, rows, ws)
}

#[inline(always)]
fn member_step_body(
    path: KernelPath,
    step: &MemberStep,
    member: &mut KernelMember,
    rows: &[usize],
    ws: &mut Workspace,
) -> MemberOutcome {
    let bound_grads = backward(path, step, &member.net, rows, ws);
    let (lr, t) = (step.cfg.learning_rate, step.t);
    for (k, layer) in member.net.layers.iter_mut().enumerate() {
        let [m_w, v_w, m_b, v_b] = &mut member.moments[k];
        let n = layer.inputs * layer.padded;
        adam_step(
            &mut layer.weights.as_mut_slice()[..n],
            &ws.grad_w[k].as_slice()[..n],
            m_w,
            v_w,
            lr,
            t,
        );
        adam_step(layer.bias.as_mut_slice(), &ws.grad_b[k], m_b, v_b, lr, t);
    }
    MemberOutcome {
        bound_grads,
        rows: rows.len(),
    }
}

/// The kernel trainer's gradients of `member`'s loss on `rows`, unpadded (for tests).
#[cfg(test)]
pub(super) fn gradients(
    path: KernelPath,
    step: &MemberStep,
    member: &Member,
    rows: &[usize],
) -> Gradients {
    let net = PackedMember::pack(member);
    let mut ws = Workspace::default();
    let bounds = backward(path, step, &net, rows, &mut ws);
    Gradients {
        weights: net
            .layers
            .iter()
            .zip(&ws.grad_w)
            .map(|(l, g)| l.unpad(g.as_slice()))
            .collect(),
        biases: net
            .layers
            .iter()
            .zip(&ws.grad_b)
            .map(|(l, g)| g[..l.outputs].to_vec())
            .collect(),
        bounds,
    }
}

/// The forward keeping every layer's sums and activations, then the backward pass: the
/// gradients of the weights and biases into `ws.grad_w`/`ws.grad_b`, and those of the
/// log-variance bounds returned (NLL).
#[inline(always)]
fn backward(
    path: KernelPath,
    step: &MemberStep,
    net: &PackedMember,
    rows: &[usize],
    ws: &mut Workspace,
) -> Option<[Vec<f32>; 2]> {
    let data: &Dataset = step.data;
    let s = data.header.state_dim;
    let n_rows = rows.len();
    rows_to_vecs(data, rows, step.norms, &mut ws.x, &mut ws.y);
    let layers = net.layers.len();
    ws.z.resize_with(layers, Aligned::default);
    ws.h.resize_with(layers - 1, Aligned::default);
    ws.sig.resize_with(layers - 1, Aligned::default);
    ws.grad_w.resize_with(layers, Aligned::default);
    ws.grad_b.resize_with(layers, Vec::new);
    // The zero bias of the backward products (at most a layer's padded width).
    room(&mut ws.zeros, net.max_padded());
    let in0 = net.layers[0].inputs;

    // Forward, keeping every layer's sums and activations.
    for k in 0..layers {
        let l = &net.layers[k];
        room(&mut ws.z[k], n_rows * l.padded);
        let g = Gemm {
            silu: false,
            ..l.gemm()
        };
        let z = ws.z[k].as_mut_slice();
        if k == 0 {
            kernel::gemm(path, &g, &ws.x, in0, n_rows, z);
        } else {
            let below = net.layers[k - 1].padded;
            kernel::gemm(path, &g, ws.h[k - 1].as_slice(), below, n_rows, z);
        }
        if k + 1 < layers {
            // SiLU as z · σ(z), σ kept for the backward pass (one exp per value).
            room(&mut ws.h[k], n_rows * l.padded);
            room(&mut ws.sig[k], n_rows * l.padded);
            let z = &ws.z[k].as_slice()[..n_rows * l.padded];
            let sig = &mut ws.sig[k].as_mut_slice()[..n_rows * l.padded];
            let h = &mut ws.h[k].as_mut_slice()[..n_rows * l.padded];
            for ((h, sg), z) in h.iter_mut().zip(sig).zip(z) {
                *sg = sigmoid(*z);
                *h = z * *sg;
            }
        }
    }

    // The loss's gradient with respect to the output sums (mean, raw log-variance).
    let out_layer = &net.layers[layers - 1];
    let po = out_layer.padded;
    room(&mut ws.dz, n_rows * po);
    let n = (n_rows * s) as f32;
    let mut bound_grads = (step.cfg.loss == Loss::Nll).then(|| [vec![0.0f32; s], vec![0.0f32; s]]);
    {
        // Over all values of the batch as flat arrays (no branches, no strides), so that it
        // vectorizes; then scattered into the rows and summed over rows in row order.
        let out = ws.z[layers - 1].as_slice();
        let values = n_rows * s;
        for buffer in ws.loss.iter_mut() {
            buffer.clear();
            buffer.resize(values, 0.0);
        }
        let [mean, raw, hi, lo, d_mean, d_raw, c_hi, c_lo] = &mut ws.loss;
        for r in 0..n_rows {
            mean[r * s..(r + 1) * s].copy_from_slice(&out[r * po..r * po + s]);
            raw[r * s..(r + 1) * s].copy_from_slice(&out[r * po + s..r * po + 2 * s]);
            hi[r * s..(r + 1) * s].copy_from_slice(&step.max_lv[..s]);
            lo[r * s..(r + 1) * s].copy_from_slice(&step.min_lv[..s]);
        }
        match &mut bound_grads {
            None => {
                for ((g, m), y) in d_mean.iter_mut().zip(&*mean).zip(&ws.y[..values]) {
                    *g = 2.0 * (m - y) / n;
                }
            }
            Some([g_hi, g_lo]) => {
                let grads = d_mean
                    .iter_mut()
                    .zip(d_raw.iter_mut())
                    .zip(c_hi.iter_mut().zip(c_lo.iter_mut()));
                let inputs = mean
                    .iter()
                    .zip(&ws.y[..values])
                    .zip(raw.iter().zip(hi.iter().zip(lo.iter())));
                for (((g_mean, g_raw), (g_hi, g_lo)), ((m, y), (raw, (hi, lo)))) in
                    grads.zip(inputs)
                {
                    let d = m - y;
                    let (lv, s_a, s_b) = bounded(*raw, *hi, *lo);
                    let inv_var = fastmath::exp(-lv);
                    *g_mean = 2.0 * d * inv_var / n;
                    let g_lv = (1.0 - d * d * inv_var) / n;
                    *g_raw = g_lv * s_b * s_a;
                    *g_hi = g_lv * s_b * (1.0 - s_a);
                    *g_lo = g_lv * (1.0 - s_b);
                }
                for r in 0..n_rows {
                    for j in 0..s {
                        g_hi[j] += c_hi[r * s + j];
                        g_lo[j] += c_lo[r * s + j];
                    }
                }
            }
        }
        let dz = ws.dz.as_mut_slice();
        for r in 0..n_rows {
            let row = &mut dz[r * po..(r + 1) * po];
            row[..s].copy_from_slice(&d_mean[r * s..(r + 1) * s]);
            row[s..2 * s].copy_from_slice(&d_raw[r * s..(r + 1) * s]);
            row[2 * s..].fill(0.0);
        }
    }
    if let Some([g_hi, g_lo]) = &mut bound_grads {
        // The regularizer 0.01 · (Σ hi − Σ lo) that keeps the bounds tight.
        for g in g_hi.iter_mut() {
            *g += 0.01;
        }
        for g in g_lo.iter_mut() {
            *g -= 0.01;
        }
    }

    // Backward, top layer first.
    for k in (0..layers).rev() {
        let (inputs, outputs, padded) = {
            let l = &net.layers[k];
            (l.inputs, l.outputs, l.padded)
        };
        let (input, input_stride): (&[f32], usize) = if k == 0 {
            (&ws.x, in0)
        } else {
            (ws.h[k - 1].as_slice(), net.layers[k - 1].padded)
        };
        // ∂W = inputᵀ · ∂z (the input read transposed in place).
        room(&mut ws.grad_w[k], inputs * padded);
        let dz = &ws.dz.as_slice()[..n_rows * padded];
        kernel::gemm_t(
            path,
            &Gemm {
                inputs: n_rows,
                padded,
                weights: dz,
                bias: &ws.zeros.as_slice()[..padded],
                silu: false,
            },
            input,
            input_stride,
            inputs,
            ws.grad_w[k].as_mut_slice(),
        );
        // ∂b = Σ over rows of ∂z, rows in order.
        let grad_b = &mut ws.grad_b[k];
        grad_b.clear();
        grad_b.resize(padded, 0.0);
        for row in dz.chunks_exact(padded) {
            for (g, d) in grad_b.iter_mut().zip(row) {
                *g += d;
            }
        }
        if k > 0 {
            // ∂input = ∂z · Wᵀ, then through the SiLU below: ∂z' = ∂input ⊙ silu'(z').
            let below = net.layers[k - 1].padded;
            room(&mut ws.weights_t, outputs * below);
            {
                let wt = ws.weights_t.as_mut_slice();
                let w = net.layers[k].weights.as_slice();
                transpose(w, padded, inputs, outputs, wt, below);
                for row in wt[..outputs * below].chunks_exact_mut(below) {
                    row[inputs..].fill(0.0);
                }
            }
            room(&mut ws.dh, n_rows * below);
            kernel::gemm(
                path,
                &Gemm {
                    inputs: outputs,
                    padded: below,
                    weights: &ws.weights_t.as_slice()[..outputs * below],
                    bias: &ws.zeros.as_slice()[..below],
                    silu: false,
                },
                dz,
                padded,
                n_rows,
                ws.dh.as_mut_slice(),
            );
            room(&mut ws.dz_below, n_rows * below);
            let z = &ws.z[k - 1].as_slice()[..n_rows * below];
            let sig = &ws.sig[k - 1].as_slice()[..n_rows * below];
            let dh = &ws.dh.as_slice()[..n_rows * below];
            let below_grads = ws.dz_below.as_mut_slice().iter_mut();
            for (((g, d), z), sg) in below_grads.zip(dh).zip(z).zip(sig) {
                *g = d * (sg * (1.0 + z * (1.0 - sg)));
            }
            std::mem::swap(&mut ws.dz, &mut ws.dz_below);
        }
    }
    bound_grads
}

#[cfg(test)]
mod tests {
    use super::super::{gradients_both_ways, initial_weights, MemberStep};
    use super::*;
    use crate::control::{modal::ModalController, Mode};
    use crate::pets::dataset::{DatasetBuilder, Normalizer};
    use crate::pets::model::{Loss, TrainConfig};
    use crate::scenario::Scenario;
    use rand::{Rng, SeedableRng};

    fn close(kernel: &[f32], dfdx: &[f32], what: &str) {
        assert_eq!(kernel.len(), dfdx.len(), "{what}");
        let scale = dfdx.iter().fold(1e-12f32, |m, v| m.max(v.abs()));
        for (i, (a, b)) in kernel.iter().zip(dfdx).enumerate() {
            assert!(
                (a - b).abs() <= 2e-5 * scale,
                "{what}[{i}]: kernel {a} vs dfdx {b} (largest {scale})"
            );
        }
    }

    /// The written-out backward pass against dfdx's autograd: the same gradients (to float
    /// rounding) for every weight, bias and log-variance bound, on flight data, both losses,
    /// with bounds tight enough that both soft limits bend the log-variance.
    #[test]
    fn gradients_agree_with_dfdx() {
        let mut s = Scenario::embedded_default();
        s.episode.duration_s = 2.0;
        let mut builder = DatasetBuilder::new(&s);
        let mut controller = ModalController::new(&s, Mode::Pid);
        builder
            .fly(&s, &mut controller, 7..8, &|_, _| Vec::new(), &mut || {})
            .unwrap();
        let data = builder.finish();
        let (sd, ad) = (data.header.state_dim, data.header.action_dim);
        let norms = [
            Normalizer::fit(&data.states, sd),
            Normalizer::fit(&data.actions, ad),
            Normalizer::fit(&data.deltas, sd),
        ];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let member = Member {
            layers: initial_weights(&[sd + ad, 40, 24, 2 * sd], &mut rng)
                .into_iter()
                .map(|(inputs, outputs, weights)| Layer {
                    inputs,
                    outputs,
                    weights,
                    bias: (0..outputs).map(|_| rng.random_range(-0.2..0.2)).collect(),
                })
                .collect(),
        };
        let max_lv: Vec<f32> = (0..sd).map(|j| 0.2 + 0.05 * (j % 7) as f32).collect();
        let min_lv: Vec<f32> = (0..sd).map(|j| -0.8 - 0.1 * (j % 5) as f32).collect();
        let rows: Vec<usize> = (0..data.len()).step_by(3).take(37).collect();
        for loss in [Loss::Nll, Loss::Mse] {
            let cfg = TrainConfig {
                loss,
                ..TrainConfig::default()
            };
            let step = MemberStep {
                data: &data,
                norms: [&norms[0], &norms[1], &norms[2]],
                max_lv: &max_lv,
                min_lv: &min_lv,
                cfg: &cfg,
                t: 1,
            };
            let (kernel, dfdx) = gradients_both_ways(&step, &member, &rows);
            for (k, (a, b)) in kernel.weights.iter().zip(&dfdx.weights).enumerate() {
                close(a, b, &format!("{loss:?} layer {k} weights"));
            }
            for (k, (a, b)) in kernel.biases.iter().zip(&dfdx.biases).enumerate() {
                close(a, b, &format!("{loss:?} layer {k} bias"));
            }
            match (&kernel.bounds, &dfdx.bounds) {
                (Some([kh, kl]), Some([dh, dl])) => {
                    close(kh, dh, "upper bound");
                    close(kl, dl, "lower bound");
                }
                (None, None) => assert_eq!(loss, Loss::Mse),
                _ => panic!("{loss:?}: one trainer has bound gradients, the other not"),
            }
        }
    }
}
