//! Ensemble training on the planner's kernel: the forward, the backward pass and Adam written
//! out for the one network PETS uses (SiLU hidden layers, a linear output of mean and raw
//! log-variance, the bounded log-variance and its Gaussian NLL, or MSE), instead of dfdx's
//! autograd. Every product — `z = b + x·W`, `∂W = xᵀ·∂z`, `∂x = ∂z·Wᵀ` — goes through
//! [`kernel::gemm`](crate::nn::kernel::gemm), one fused multiply-add chain per output in a fixed
//! order, so a model is the same bits on the scalar, AVX2 and AVX-512 paths and for any thread
//! count (a member's step is cut into pieces for all the threads — slices of its rows, slices
//! of its weights' gradients — each value computed by one piece in one order, see [`Batch`];
//! nothing is summed across members but the log-variance bounds' gradients, in member order,
//! by the caller). The element-wise maths uses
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
use crate::pets::model::Loss;

/// The members in the kernel's layout (weights `inputs × padded`), with Adam's moments in the
/// same layout (the padding's gradients are zero, so it stays zero).
pub(super) struct KernelMembers {
    path: KernelPath,
    members: Vec<KernelMember>,
    /// One per training thread, reused from step to step.
    workspaces: Vec<Workspace>,
    /// The batch of the member stepping (one at a time, so that its buffers stay in cache).
    batch: Box<Batch>,
}

struct KernelMember {
    net: PackedMember,
    /// Per layer: weights' first and second moments, then the bias's.
    moments: Vec<[Vec<f32>; 4]>,
}

/// One member's batch through a step: what its rows' work leaves for the weights' gradients.
/// A step runs in phases over all members at once, each phase's work cut into pieces that the
/// threads take as they come (`run_pieces`): the batch (inputs, the transposed weights); the
/// rows, in slices (forward, loss, the sums' gradients down to the first layer); the weights'
/// gradients, in slices of their rows; Adam, layer by layer. Every value is computed by one
/// piece alone, in the same order whatever the slices and the threads (a row's forward and
/// backward depend on that row only; a weight's gradient is one chain over all the batch's
/// rows), so the bits are those of one member on one thread, and five members keep two cores
/// busy where whole members on threads left one idle a sixth of the time (and any thread count
/// is used, not at most one per member).
#[derive(Default)]
struct Batch {
    /// Rows in the batch.
    rows: usize,
    x: Vec<f32>,
    y: Vec<f32>,
    /// Per layer, `rows × padded`: the sums before SiLU.
    z: Vec<Aligned>,
    /// Per hidden layer, `rows × padded`: SiLU of `z`, and σ(z).
    h: Vec<Aligned>,
    sig: Vec<Aligned>,
    /// Per layer, `rows × padded`: the loss's gradient with respect to the sums.
    dz: Vec<Aligned>,
    /// The loss's flat arrays (`rows × state_dim`): mean, raw log-variance, the bounds, the
    /// gradients of mean and raw log-variance, each value's share of the bounds' gradients.
    loss: [Vec<f32>; 8],
    /// Per layer above the first, its weights transposed (`outputs × padded inputs`).
    weights_t: Vec<Aligned>,
    /// Per layer: the gradient of the weights (`inputs × padded`) and of the bias.
    grad_w: Vec<Aligned>,
    grad_b: Vec<Vec<f32>>,
    /// The log-variance bounds' gradients (NLL).
    bound_grads: Option<[Vec<f32>; 2]>,
}

/// A training thread's own buffers.
#[derive(Default)]
struct Workspace {
    /// The gradient of a layer's input, for a slice of rows.
    dh: Aligned,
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

/// Runs `work` on every piece, the pieces taken in turn by `workspaces.len()` threads (this
/// one among them), each thread with its own workspace. What a piece computes must not depend
/// on which thread runs it or when.
fn run_pieces<P: Send>(
    pieces: Vec<P>,
    workspaces: &mut [Workspace],
    work: &(dyn Fn(P, &mut Workspace) + Sync),
) {
    let threads = workspaces.len().clamp(1, pieces.len().max(1));
    if threads == 1 {
        let ws = &mut workspaces[0];
        for piece in pieces {
            work(piece, ws);
        }
        return;
    }
    let queue = std::sync::Mutex::new(pieces.into_iter());
    let take = || {
        queue
            .lock()
            .expect("no piece panics while holding the queue")
            .next()
    };
    std::thread::scope(|scope| {
        let (first, others) = workspaces[..threads]
            .split_first_mut()
            .expect("a workspace");
        for ws in others {
            let take = &take;
            scope.spawn(move || {
                while let Some(piece) = take() {
                    work(piece, ws);
                }
            });
        }
        while let Some(piece) = take() {
            work(piece, first);
        }
    });
}

/// `buffer`'s first `rows × stride` values cut at the given row bounds (consecutive, from 0).
fn row_slices<'a>(
    buffer: &'a mut [f32],
    stride: usize,
    bounds: &[(usize, usize)],
) -> Vec<&'a mut [f32]> {
    let mut rest = buffer;
    let mut slices = Vec::with_capacity(bounds.len());
    for &(r0, r1) in bounds {
        let (slice, after) = std::mem::take(&mut rest).split_at_mut((r1 - r0) * stride);
        debug_assert!(r0 * stride + slice.len() == r1 * stride);
        slices.push(slice);
        rest = after;
    }
    slices
}

/// Consecutive `(first, end)` bounds cutting `n` into at most `parts` slices of whole groups
/// of `group` (the kernel's row group), the last one holding the rest.
fn bounds(n: usize, parts: usize, group: usize) -> Vec<(usize, usize)> {
    let per = n.div_ceil(parts.max(1)).div_ceil(group).max(1) * group;
    (0..n)
        .step_by(per)
        .map(|r0| (r0, (r0 + per).min(n)))
        .collect()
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
            batch: Box::default(),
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

    /// One Adam step of every member, member `k` on `rows_of(k)`: member after member, each
    /// in the phases of [`Batch`] over all the threads.
    pub(super) fn step<'r>(
        &mut self,
        step: &MemberStep,
        rows_of: &(dyn Fn(usize) -> &'r [usize] + Sync),
        threads: usize,
    ) -> Vec<MemberOutcome> {
        let path = self.path;
        let threads = threads.max(1);
        self.workspaces.resize_with(threads, Workspace::default);
        let workspaces = &mut self.workspaces[..threads];
        let batch = &mut self.batch;
        let (lr, t) = (step.cfg.learning_rate, step.t);
        let mut outcomes = Vec::with_capacity(self.members.len());
        for (k, member) in self.members.iter_mut().enumerate() {
            let net = &member.net;
            prepare(step, net, rows_of(k), batch);
            // The rows, in slices (of whole row groups of the kernel).
            let cuts = bounds(batch.rows, threads, 6);
            run_pieces(row_pieces(net, batch, &cuts), workspaces, &|piece, ws| {
                rows_piece(path, step, piece, ws)
            });
            // The weights' gradients in slices of their rows, the biases' and bounds' sums.
            run_pieces(
                gradient_pieces(net, batch, threads),
                workspaces,
                &|piece, _| gradient_piece(path, piece),
            );
            // Adam, layer by layer.
            let grads = batch.grad_w.iter().zip(&batch.grad_b);
            let pieces: Vec<_> = member
                .net
                .layers
                .iter_mut()
                .zip(member.moments.iter_mut())
                .zip(grads)
                .collect();
            run_pieces(
                pieces,
                workspaces,
                &|((layer, [m_w, v_w, m_b, v_b]), (grad_w, grad_b)), _| {
                    let n = layer.inputs * layer.padded;
                    let weights = &mut layer.weights.as_mut_slice()[..n];
                    adam(path, weights, &grad_w.as_slice()[..n], m_w, v_w, lr, t);
                    adam(path, layer.bias.as_mut_slice(), grad_b, m_b, v_b, lr, t);
                },
            );
            outcomes.push(MemberOutcome {
                bound_grads: batch.bound_grads.take(),
                rows: batch.rows,
            });
        }
        outcomes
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

/// Adam on the vector width of the kernel's path (plain IEEE arithmetic: the same bits on
/// every width).
fn adam(
    path: KernelPath,
    values: &mut [f32],
    grads: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    lr: f32,
    t: i32,
) {
    match path {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the training path is one this CPU runs (checked when it was chosen).
        KernelPath::Avx512 => unsafe { adam_avx512(values, grads, m, v, lr, t) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        KernelPath::Avx2 => unsafe { adam_avx2(values, grads, m, v, lr, t) },
        _ => adam_step(values, grads, m, v, lr, t),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq")]
unsafe fn adam_avx512(
    values: &mut [f32],
    grads: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    lr: f32,
    t: i32,
) {
    adam_step(values, grads, m, v, lr, t)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn adam_avx2(
    values: &mut [f32],
    grads: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    lr: f32,
    t: i32,
) {
    adam_step(values, grads, m, v, lr, t)
}

/// The batch of `rows`: normalized inputs and targets, every buffer sized, each layer above
/// the first transposed for the backward products.
fn prepare(step: &MemberStep, net: &PackedMember, rows: &[usize], batch: &mut Batch) {
    let s = step.data.header.state_dim;
    let n = rows.len();
    batch.rows = n;
    batch.bound_grads = (step.cfg.loss == Loss::Nll).then(|| [Vec::new(), Vec::new()]);
    rows_to_vecs(step.data, rows, step.norms, &mut batch.x, &mut batch.y);
    let layers = net.layers.len();
    batch.z.resize_with(layers, Aligned::default);
    batch.dz.resize_with(layers, Aligned::default);
    batch.h.resize_with(layers - 1, Aligned::default);
    batch.sig.resize_with(layers - 1, Aligned::default);
    batch.weights_t.resize_with(layers, Aligned::default);
    batch.grad_w.resize_with(layers, Aligned::default);
    batch.grad_b.resize_with(layers, Vec::new);
    for (k, l) in net.layers.iter().enumerate() {
        room(&mut batch.z[k], n * l.padded);
        room(&mut batch.dz[k], n * l.padded);
        room(&mut batch.grad_w[k], l.inputs * l.padded);
        if k + 1 < layers {
            room(&mut batch.h[k], n * l.padded);
            room(&mut batch.sig[k], n * l.padded);
        }
        if k > 0 {
            let below = net.layers[k - 1].padded;
            room(&mut batch.weights_t[k], l.outputs * below);
            let wt = batch.weights_t[k].as_mut_slice();
            transpose(
                l.weights.as_slice(),
                l.padded,
                l.inputs,
                l.outputs,
                wt,
                below,
            );
            for row in wt[..l.outputs * below].chunks_exact_mut(below) {
                row[l.inputs..].fill(0.0);
            }
        }
    }
    for buffer in batch.loss.iter_mut() {
        buffer.clear();
        buffer.resize(n * s, 0.0);
    }
}

/// A slice of a batch's rows: its inputs and targets, and its rows of every layer's buffers.
struct RowsPiece<'a> {
    net: &'a PackedMember,
    weights_t: &'a [Aligned],
    /// Rows in the whole batch (the loss is their mean).
    batch_rows: usize,
    rows: usize,
    x: &'a [f32],
    y: &'a [f32],
    z: Vec<&'a mut [f32]>,
    h: Vec<&'a mut [f32]>,
    sig: Vec<&'a mut [f32]>,
    dz: Vec<&'a mut [f32]>,
    loss: Vec<&'a mut [f32]>,
}

/// The batch cut at `bounds` into pieces of rows.
fn row_pieces<'a>(
    net: &'a PackedMember,
    batch: &'a mut Batch,
    bounds: &[(usize, usize)],
) -> Vec<RowsPiece<'a>> {
    let n = batch.rows;
    let layers = net.layers.len();
    let in0 = net.layers[0].inputs;
    let s = batch.y.len() / n.max(1);
    let Batch {
        x,
        y,
        z,
        h,
        sig,
        dz,
        loss,
        weights_t,
        ..
    } = batch;
    // Per buffer, its slices; then regrouped piece by piece.
    let per_layer = |buffers: &'a mut [Aligned], count: usize| -> Vec<Vec<&'a mut [f32]>> {
        buffers[..count]
            .iter_mut()
            .zip(&net.layers)
            .map(|(b, l)| row_slices(&mut b.as_mut_slice()[..n * l.padded], l.padded, bounds))
            .collect()
    };
    let mut z = per_layer(z, layers);
    let mut dz = per_layer(dz, layers);
    let mut h = per_layer(h, layers - 1);
    let mut sig = per_layer(sig, layers - 1);
    let mut loss: Vec<Vec<&mut [f32]>> = loss
        .iter_mut()
        .map(|b| row_slices(&mut b[..n * s], s, bounds))
        .collect();
    let (x, y, weights_t) = (&x[..], &y[..], &weights_t[..]);
    let mut pieces: Vec<RowsPiece> = bounds
        .iter()
        .rev()
        .map(|&(r0, r1)| {
            let take = |v: &mut Vec<Vec<&'a mut [f32]>>| -> Vec<&'a mut [f32]> {
                v.iter_mut()
                    .map(|slices| slices.pop().expect("a slice per piece"))
                    .collect()
            };
            RowsPiece {
                net,
                weights_t,
                batch_rows: n,
                rows: r1 - r0,
                x: &x[r0 * in0..r1 * in0],
                y: &y[r0 * s..r1 * s],
                z: take(&mut z),
                h: take(&mut h),
                sig: take(&mut sig),
                dz: take(&mut dz),
                loss: take(&mut loss),
            }
        })
        .collect();
    pieces.reverse();
    pieces
}

/// [`rows_piece_body`] compiled for the kernel's vector width (the element-wise work: SiLU,
/// the loss): plain IEEE arithmetic (Rust never fuses a multiply and an add by itself), so the
/// bits do not depend on the width.
fn rows_piece(path: KernelPath, step: &MemberStep, piece: RowsPiece, ws: &mut Workspace) {
    match path {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the training path is one this CPU runs (checked when it was chosen).
        KernelPath::Avx512 => unsafe { rows_piece_avx512(path, step, piece, ws) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        KernelPath::Avx2 => unsafe { rows_piece_avx2(path, step, piece, ws) },
        _ => rows_piece_body(path, step, piece, ws),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq")]
unsafe fn rows_piece_avx512(
    path: KernelPath,
    step: &MemberStep,
    piece: RowsPiece,
    ws: &mut Workspace,
) {
    rows_piece_body(path, step, piece, ws)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn rows_piece_avx2(
    path: KernelPath,
    step: &MemberStep,
    piece: RowsPiece,
    ws: &mut Workspace,
) {
    rows_piece_body(path, step, piece, ws)
}

/// A slice of rows through the member: the forward keeping every layer's sums and
/// activations, the loss's gradient with respect to the output sums (and each value's share of
/// the bounds' gradients), then down the layers the gradient of every layer's sums.
#[inline(always)]
fn rows_piece_body(path: KernelPath, step: &MemberStep, piece: RowsPiece, ws: &mut Workspace) {
    let RowsPiece {
        net,
        weights_t,
        batch_rows,
        rows: n_rows,
        x,
        y,
        mut z,
        mut h,
        mut sig,
        mut dz,
        mut loss,
    } = piece;
    let s = step.data.header.state_dim;
    let layers = net.layers.len();
    let in0 = net.layers[0].inputs;
    let zeros = vec![0.0f32; net.max_padded()];

    // Forward, keeping every layer's sums and activations.
    for k in 0..layers {
        let l = &net.layers[k];
        let g = Gemm {
            silu: false,
            ..l.gemm()
        };
        if k == 0 {
            kernel::gemm(path, &g, x, in0, n_rows, &mut *z[k]);
        } else {
            let below = net.layers[k - 1].padded;
            kernel::gemm(path, &g, &*h[k - 1], below, n_rows, &mut *z[k]);
        }
        if k + 1 < layers {
            // SiLU as z · σ(z), σ kept for the backward pass (one exp per value).
            for ((h, sg), z) in h[k].iter_mut().zip(sig[k].iter_mut()).zip(z[k].iter()) {
                *sg = sigmoid(*z);
                *h = z * *sg;
            }
        }
    }

    // The loss's gradient with respect to the output sums (mean, raw log-variance).
    let po = net.layers[layers - 1].padded;
    let n = (batch_rows * s) as f32;
    {
        // Over all values of the rows as flat arrays (no branches, no strides), so that it
        // vectorizes; then scattered into the rows (and summed over rows in row order, by
        // `gradient_piece`).
        let out = &*z[layers - 1];
        let [mean, raw, hi, lo, d_mean, d_raw, c_hi, c_lo]: [&mut [f32]; 8] =
            std::mem::take(&mut loss)
                .try_into()
                .expect("eight loss arrays");
        for r in 0..n_rows {
            mean[r * s..(r + 1) * s].copy_from_slice(&out[r * po..r * po + s]);
            raw[r * s..(r + 1) * s].copy_from_slice(&out[r * po + s..r * po + 2 * s]);
            hi[r * s..(r + 1) * s].copy_from_slice(&step.max_lv[..s]);
            lo[r * s..(r + 1) * s].copy_from_slice(&step.min_lv[..s]);
        }
        match step.cfg.loss {
            Loss::Mse => {
                for ((g, m), y) in d_mean.iter_mut().zip(&*mean).zip(y) {
                    *g = 2.0 * (m - y) / n;
                }
            }
            Loss::Nll => {
                let grads = d_mean
                    .iter_mut()
                    .zip(d_raw.iter_mut())
                    .zip(c_hi.iter_mut().zip(c_lo.iter_mut()));
                let inputs = mean
                    .iter()
                    .zip(y)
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
            }
        }
        let top = &mut *dz[layers - 1];
        for r in 0..n_rows {
            let row = &mut top[r * po..(r + 1) * po];
            row[..s].copy_from_slice(&d_mean[r * s..(r + 1) * s]);
            row[s..2 * s].copy_from_slice(&d_raw[r * s..(r + 1) * s]);
            row[2 * s..].fill(0.0);
        }
    }

    // Down the layers: ∂input = ∂z · Wᵀ, then through the SiLU below: ∂z' = ∂input ⊙ silu'(z').
    for k in (1..layers).rev() {
        let (outputs, padded) = (net.layers[k].outputs, net.layers[k].padded);
        let below = net.layers[k - 1].padded;
        room(&mut ws.dh, n_rows * below);
        kernel::gemm(
            path,
            &Gemm {
                inputs: outputs,
                padded: below,
                weights: &weights_t[k].as_slice()[..outputs * below],
                bias: &zeros[..below],
                silu: false,
            },
            &*dz[k],
            padded,
            n_rows,
            ws.dh.as_mut_slice(),
        );
        let dh = &ws.dh.as_slice()[..n_rows * below];
        let below_grads = dz[k - 1].iter_mut();
        for (((g, d), z), sg) in below_grads
            .zip(dh)
            .zip(z[k - 1].iter())
            .zip(sig[k - 1].iter())
        {
            *g = d * (sg * (1.0 + z * (1.0 - sg)));
        }
    }
}

/// A piece of the weights' gradients: rows `first..end` of layer `layer`'s, or (`sums`) the
/// biases' and the bounds' gradients, sums over the batch's rows in row order.
enum GradientPiece<'a> {
    Weights {
        /// The layer's input (`rows × input_stride`) and its sums' gradient (`rows × padded`).
        input: &'a [f32],
        input_stride: usize,
        dz: &'a [f32],
        padded: usize,
        rows: usize,
        first: usize,
        end: usize,
        /// Rows `first..end` of the weights' gradient.
        out: &'a mut [f32],
    },
    Sums {
        batch: SumsOf<'a>,
    },
}

/// What the sums of a batch read and write.
struct SumsOf<'a> {
    net: &'a PackedMember,
    rows: usize,
    s: usize,
    dz: &'a [Aligned],
    c_hi: &'a [f32],
    c_lo: &'a [f32],
    grad_b: &'a mut [Vec<f32>],
    bound_grads: &'a mut Option<[Vec<f32>; 2]>,
}

/// A batch's gradient pieces: each layer's weights in about `threads` slices of rows, and its
/// sums.
fn gradient_pieces<'a>(
    net: &'a PackedMember,
    batch: &'a mut Batch,
    threads: usize,
) -> Vec<GradientPiece<'a>> {
    let n = batch.rows;
    let s = batch.y.len() / n.max(1);
    let Batch {
        x,
        h,
        dz,
        loss,
        grad_w,
        grad_b,
        bound_grads,
        ..
    } = batch;
    let mut pieces = Vec::new();
    for (k, (l, grad)) in net.layers.iter().zip(grad_w.iter_mut()).enumerate() {
        let (input, input_stride): (&[f32], usize) = if k == 0 {
            (&x[..], l.inputs)
        } else {
            (h[k - 1].as_slice(), net.layers[k - 1].padded)
        };
        let cuts = bounds(l.inputs, threads, 6);
        let grad = &mut grad.as_mut_slice()[..l.inputs * l.padded];
        for (out, &(first, end)) in row_slices(grad, l.padded, &cuts).into_iter().zip(&cuts) {
            pieces.push(GradientPiece::Weights {
                input,
                input_stride,
                dz: &dz[k].as_slice()[..n * l.padded],
                padded: l.padded,
                rows: n,
                first,
                end,
                out,
            });
        }
    }
    pieces.push(GradientPiece::Sums {
        batch: SumsOf {
            net,
            rows: n,
            s,
            dz: &dz[..],
            c_hi: &loss[6][..n * s],
            c_lo: &loss[7][..n * s],
            grad_b: &mut grad_b[..],
            bound_grads,
        },
    });
    pieces
}

/// One [`GradientPiece`].
fn gradient_piece(path: KernelPath, piece: GradientPiece) {
    match piece {
        GradientPiece::Weights {
            input,
            input_stride,
            dz,
            padded,
            rows,
            first,
            end,
            out,
        } => {
            // ∂W = inputᵀ · ∂z (the input read transposed in place), rows first..end.
            let zeros = vec![0.0f32; padded];
            kernel::gemm_t(
                path,
                &Gemm {
                    inputs: rows,
                    padded,
                    weights: dz,
                    bias: &zeros,
                    silu: false,
                },
                &input[first..],
                input_stride,
                end - first,
                out,
            );
        }
        GradientPiece::Sums { batch } => {
            let SumsOf {
                net,
                rows,
                s,
                dz,
                c_hi,
                c_lo,
                grad_b,
                bound_grads,
            } = batch;
            // ∂b = Σ over rows of ∂z, rows in order.
            for (k, l) in net.layers.iter().enumerate() {
                let g = &mut grad_b[k];
                g.clear();
                g.resize(l.padded, 0.0);
                for row in dz[k].as_slice()[..rows * l.padded].chunks_exact(l.padded) {
                    for (g, d) in g.iter_mut().zip(row) {
                        *g += d;
                    }
                }
            }
            if let Some([g_hi, g_lo]) = bound_grads {
                g_hi.clear();
                g_hi.resize(s, 0.0);
                g_lo.clear();
                g_lo.resize(s, 0.0);
                for r in 0..rows {
                    for j in 0..s {
                        g_hi[j] += c_hi[r * s + j];
                        g_lo[j] += c_lo[r * s + j];
                    }
                }
                // The regularizer 0.01 · (Σ hi − Σ lo) that keeps the bounds tight.
                for g in g_hi.iter_mut() {
                    *g += 0.01;
                }
                for g in g_lo.iter_mut() {
                    *g -= 0.01;
                }
            }
        }
    }
}

/// The kernel trainer's gradients of `member`'s loss on `rows`, unpadded (for tests), computed
/// in `slices` slices of rows on one thread.
#[cfg(test)]
pub(super) fn gradients(
    path: KernelPath,
    step: &MemberStep,
    member: &Member,
    rows: &[usize],
) -> Gradients {
    gradients_in_slices(path, step, member, rows, 1)
}

#[cfg(test)]
fn gradients_in_slices(
    path: KernelPath,
    step: &MemberStep,
    member: &Member,
    rows: &[usize],
    slices: usize,
) -> Gradients {
    let net = PackedMember::pack(member);
    let mut batch = Batch::default();
    let mut ws = vec![Workspace::default()];
    prepare(step, &net, rows, &mut batch);
    let cuts = bounds(batch.rows, slices, 6);
    run_pieces(row_pieces(&net, &mut batch, &cuts), &mut ws, &|p, ws| {
        rows_piece(path, step, p, ws)
    });
    run_pieces(
        gradient_pieces(&net, &mut batch, slices),
        &mut ws,
        &|p, _| gradient_piece(path, p),
    );
    Gradients {
        weights: net
            .layers
            .iter()
            .zip(&batch.grad_w)
            .map(|(l, g)| l.unpad(g.as_slice()))
            .collect(),
        biases: net
            .layers
            .iter()
            .zip(&batch.grad_b)
            .map(|(l, g)| g[..l.outputs].to_vec())
            .collect(),
        bounds: batch.bound_grads,
    }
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

    /// A batch cut into slices of rows, and the weights' gradients into slices of theirs, gives
    /// every gradient's bits as one piece does: what lets a step spread members over threads
    /// piece by piece without changing a model.
    #[test]
    fn slices_of_rows_give_the_same_gradient_bits() {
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
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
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
        // 37 rows: slices of 6-row groups that end inside a group.
        let rows: Vec<usize> = (0..data.len()).step_by(3).take(37).collect();
        let bits = |v: &[Vec<f32>]| -> Vec<Vec<u32>> {
            v.iter()
                .map(|x| x.iter().map(|f| f.to_bits()).collect())
                .collect()
        };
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
            for path in KernelPath::supported_paths() {
                let one = gradients_in_slices(path, &step, &member, &rows, 1);
                for slices in [2, 3, 7] {
                    let cut = gradients_in_slices(path, &step, &member, &rows, slices);
                    let what = format!("{loss:?}, {}, {slices} slices", path.name());
                    assert_eq!(bits(&one.weights), bits(&cut.weights), "{what}: weights");
                    assert_eq!(bits(&one.biases), bits(&cut.biases), "{what}: biases");
                    let bounds = |g: &Gradients| g.bounds.clone().map(|b| bits(&b));
                    assert_eq!(bounds(&one), bounds(&cut), "{what}: bounds");
                }
            }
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
