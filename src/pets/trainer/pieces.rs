//! The pieces of the kernel trainer's step ([`super::kernel::KernelMembers::step`]): a member's
//! batch and what its rows and its weights' gradients are cut into, so that a member left over
//! when whole members go to the threads is stepped by all of them, each value computed by one
//! piece in one order; the crew of threads that runs them.

use super::{adam_step, MemberStep};
use crate::nn::fastmath;
use crate::nn::kernel::{self, Aligned, Gemm, KernelPath, PackedMember};
use crate::pets::model::Loss;

/// One member's batch through a step: what its rows' work leaves for the weights' gradients.
/// A member steps in phases, each phase's work cut into pieces that the threads take as they
/// come (`run_pieces`): the batch (inputs, the transposed weights); the rows, in slices
/// (forward, loss, the sums' gradients down to the first layer); the weights' gradients, in
/// slices of their rows; Adam, layer by layer. Every value is computed by one
/// piece alone, in the same order whatever the slices and the threads (a row's forward and
/// backward depend on that row only; a weight's gradient is one chain over all the batch's
/// rows), so the bits are those of one member on one thread. A whole member on one thread runs
/// the same phases with one piece each.
#[derive(Default)]
pub(super) struct Batch {
    /// Rows in the batch.
    pub(super) rows: usize,
    pub(super) x: Vec<f32>,
    pub(super) y: Vec<f32>,
    /// Per layer, `rows × padded`: the sums before SiLU.
    pub(super) z: Vec<Aligned>,
    /// Per hidden layer, `rows × padded`: SiLU of `z`, and σ(z).
    pub(super) h: Vec<Aligned>,
    pub(super) sig: Vec<Aligned>,
    /// Per layer, `rows × padded`: the loss's gradient with respect to the sums.
    pub(super) dz: Vec<Aligned>,
    /// The loss's flat arrays (`rows × state_dim`): mean, raw log-variance, the bounds, the
    /// gradients of mean and raw log-variance, each value's share of the bounds' gradients.
    pub(super) loss: [Vec<f32>; 8],
    /// Per layer above the first, its weights transposed (`outputs × padded inputs`).
    pub(super) weights_t: Vec<Aligned>,
    /// Per layer: the gradient of the weights (`inputs × padded`) and of the bias.
    pub(super) grad_w: Vec<Aligned>,
    pub(super) grad_b: Vec<Vec<f32>>,
    /// The log-variance bounds' gradients (NLL).
    pub(super) bound_grads: Option<[Vec<f32>; 2]>,
}

/// A training thread's own buffers.
#[derive(Default)]
pub(super) struct Workspace {
    /// The gradient of a layer's input, for a slice of rows.
    pub(super) dh: Aligned,
    /// Zeros, the starting sums of the backward products (at least a layer's padded width).
    pub(super) zeros: Vec<f32>,
    pub(super) forward: kernel::Buffers,
    /// A validation's squared errors and NLL terms, value by value (`validation_terms`).
    pub(super) terms: [Vec<f32>; 2],
}

/// At least `len` values (the contents are not kept when it grows).
pub(super) fn room(buffer: &mut Aligned, len: usize) {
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
pub(super) fn bounded(raw: f32, hi: f32, lo: f32) -> (f32, f32, f32) {
    let a = hi - raw;
    let u = hi - softplus(a);
    let b = u - lo;
    (lo + softplus(b), sigmoid(a), sigmoid(b))
}

/// `to[c · to_stride + r] = from[r · from_stride + c]` for `rows × cols`: 8 × 8 blocks in
/// AVX2 registers on the AVX2 and AVX-512 paths (a copy: the same values on every path), the
/// edges and the scalar path one value at a time in 16 × 16 blocks.
fn transpose(
    path: KernelPath,
    from: &[f32],
    from_stride: usize,
    rows: usize,
    cols: usize,
    to: &mut [f32],
    to_stride: usize,
) {
    assert!(rows == 0 || cols == 0 || (rows - 1) * from_stride + cols <= from.len());
    assert!(rows == 0 || cols == 0 || (cols - 1) * to_stride + rows <= to.len());
    let (mut rows8, mut cols8) = (0, 0);
    #[cfg(target_arch = "x86_64")]
    if matches!(path, KernelPath::Avx2 | KernelPath::Avx512) {
        (rows8, cols8) = (rows - rows % 8, cols - cols % 8);
        for r0 in (0..rows8).step_by(8) {
            for c0 in (0..cols8).step_by(8) {
                // SAFETY: the path is one this CPU runs (both have AVX2); the block's rows r0..r0 + 8 and columns c0..c0 + 8
                // are inside both slices (asserted above).
                unsafe {
                    transpose8_avx2(
                        from.as_ptr().add(r0 * from_stride + c0),
                        from_stride,
                        to.as_mut_ptr().add(c0 * to_stride + r0),
                        to_stride,
                    )
                }
            }
        }
    }
    // What the blocks left: the columns past `cols8` of their rows, then the rows past `rows8`.
    let scalar =
        |r_range: std::ops::Range<usize>, c_range: std::ops::Range<usize>, to: &mut [f32]| {
            const B: usize = 16;
            for r0 in r_range.clone().step_by(B) {
                for c0 in c_range.clone().step_by(B) {
                    for r in r0..(r0 + B).min(r_range.end) {
                        for c in c0..(c0 + B).min(c_range.end) {
                            to[c * to_stride + r] = from[r * from_stride + c];
                        }
                    }
                }
            }
        };
    scalar(0..rows8, cols8..cols, to);
    scalar(rows8..rows, 0..cols, to);
}

/// One 8 × 8 block of [`transpose`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn transpose8_avx2(from: *const f32, from_stride: usize, to: *mut f32, to_stride: usize) {
    use std::arch::x86_64::*;
    let r: [__m256; 8] = std::array::from_fn(|i| _mm256_loadu_ps(from.add(i * from_stride)));
    let t0 = _mm256_unpacklo_ps(r[0], r[1]);
    let t1 = _mm256_unpackhi_ps(r[0], r[1]);
    let t2 = _mm256_unpacklo_ps(r[2], r[3]);
    let t3 = _mm256_unpackhi_ps(r[2], r[3]);
    let t4 = _mm256_unpacklo_ps(r[4], r[5]);
    let t5 = _mm256_unpackhi_ps(r[4], r[5]);
    let t6 = _mm256_unpacklo_ps(r[6], r[7]);
    let t7 = _mm256_unpackhi_ps(r[6], r[7]);
    let s0 = _mm256_shuffle_ps::<0x44>(t0, t2);
    let s1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
    let s2 = _mm256_shuffle_ps::<0x44>(t1, t3);
    let s3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
    let s4 = _mm256_shuffle_ps::<0x44>(t4, t6);
    let s5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
    let s6 = _mm256_shuffle_ps::<0x44>(t5, t7);
    let s7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
    let out = [
        _mm256_permute2f128_ps::<0x20>(s0, s4),
        _mm256_permute2f128_ps::<0x20>(s1, s5),
        _mm256_permute2f128_ps::<0x20>(s2, s6),
        _mm256_permute2f128_ps::<0x20>(s3, s7),
        _mm256_permute2f128_ps::<0x31>(s0, s4),
        _mm256_permute2f128_ps::<0x31>(s1, s5),
        _mm256_permute2f128_ps::<0x31>(s2, s6),
        _mm256_permute2f128_ps::<0x31>(s3, s7),
    ];
    for (i, v) in out.iter().enumerate() {
        _mm256_storeu_ps(to.add(i * to_stride), *v);
    }
}

/// The training threads of one `train`: a pool made once (not threads spawned for every
/// phase of every member: a thread spawned while this one computes was often not running yet
/// when the phase's last piece was taken, so one thread did the whole phase).
pub(super) struct Crew {
    threads: usize,
    pool: Option<rayon::ThreadPool>,
}

impl Crew {
    /// A crew of `threads` threads (one: no pool, everything on the calling thread).
    pub(super) fn new(threads: usize) -> Crew {
        let threads = threads.max(1);
        let pool = (threads > 1).then(|| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .thread_name(|i| format!("skyhaul-train-{i}"))
                .build()
                .expect("training threads")
        });
        Crew { threads, pool }
    }

    /// Threads in the crew.
    pub(super) fn threads(&self) -> usize {
        self.threads
    }

    /// `job(i)` on every thread `i` of the crew at once; the results in thread order.
    pub(super) fn broadcast<R: Send>(&self, job: impl Fn(usize) -> R + Sync) -> Vec<R> {
        match &self.pool {
            None => vec![job(0)],
            Some(pool) => pool.broadcast(|ctx| job(ctx.index())),
        }
    }

    /// Runs `work(k, item k, its chunk's context)` for every item, the items cut into
    /// fixed chunks of ⌈items / contexts⌉, one chunk per context and crew thread; the results in
    /// item order. Nothing crosses items, so the cut does not change a bit.
    pub(super) fn split_members<M: Send, C: Send, R: Send>(
        &self,
        items: &mut [M],
        contexts: &mut [C],
        work: &(dyn Fn(usize, &mut M, &mut C) -> R + Sync),
    ) -> Vec<R> {
        let chunk = items.len().div_ceil(contexts.len().max(1)).max(1);
        let slots: Vec<_> = items
            .chunks_mut(chunk)
            .zip(contexts.iter_mut())
            .map(std::sync::Mutex::new)
            .collect();
        let run = |i: usize| -> Vec<R> {
            let Some(slot) = slots.get(i) else {
                return Vec::new();
            };
            let mut slot = slot.lock().expect("one thread per chunk");
            let (items, context) = &mut *slot;
            let context = &mut **context;
            items
                .iter_mut()
                .enumerate()
                .map(|(j, item)| work(i * chunk + j, item, context))
                .collect()
        };
        if slots.len() <= 1 {
            return run(0);
        }
        assert!(slots.len() <= self.threads, "a crew thread per chunk");
        self.broadcast(run).into_iter().flatten().collect()
    }
}

/// Runs `work` on every piece, the pieces taken in turn by the crew's threads (at most one per
/// workspace), each thread with its own workspace. What a piece computes must not depend on
/// which thread runs it or when.
pub(super) fn run_pieces<P: Send>(
    pieces: Vec<P>,
    workspaces: &mut [Workspace],
    crew: &Crew,
    work: &(dyn Fn(P, &mut Workspace) + Sync),
) {
    let threads = crew
        .threads()
        .min(workspaces.len())
        .clamp(1, pieces.len().max(1));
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
    let slots: Vec<std::sync::Mutex<&mut Workspace>> = workspaces[..threads]
        .iter_mut()
        .map(std::sync::Mutex::new)
        .collect();
    crew.broadcast(|i| {
        if let Some(slot) = slots.get(i) {
            let mut ws = slot.lock().expect("one thread per workspace");
            while let Some(piece) = take() {
                work(piece, &mut ws);
            }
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
pub(super) fn bounds(n: usize, parts: usize, group: usize) -> Vec<(usize, usize)> {
    let per = n.div_ceil(parts.max(1)).div_ceil(group).max(1) * group;
    (0..n)
        .step_by(per)
        .map(|r0| (r0, (r0 + per).min(n)))
        .collect()
}

/// `pub(super) fn $name(path, args…)`: `$body(path, args…)` compiled for the vector width of
/// the kernel's path (AVX-512, AVX2, or as built), so that its element-wise loops vectorize on
/// the path the products run on: plain IEEE arithmetic (Rust never fuses a multiply and an add
/// by itself), so the bits do not depend on the width.
macro_rules! on_path_width {
    ($(#[$doc:meta])* fn $name:ident($($arg:ident: $ty:ty),*) => $body:ident) => {
        $(#[$doc])*
        pub(super) fn $name(path: KernelPath, $($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,avx512dq")]
            unsafe fn avx512(path: KernelPath, $($arg: $ty),*) {
                $body(path, $($arg),*)
            }
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2,fma")]
            unsafe fn avx2(path: KernelPath, $($arg: $ty),*) {
                $body(path, $($arg),*)
            }
            match path {
                #[cfg(target_arch = "x86_64")]
                // SAFETY: the training path is one this CPU runs (checked when it was chosen).
                KernelPath::Avx512 => unsafe { avx512(path, $($arg),*) },
                #[cfg(target_arch = "x86_64")]
                // SAFETY: as above.
                KernelPath::Avx2 => unsafe { avx2(path, $($arg),*) },
                _ => $body(path, $($arg),*),
            }
        }
    };
}

on_path_width! {
    /// Adam on the vector width of the kernel's path.
    fn adam(values: &mut [f32], grads: &[f32], m: &mut [f32], v: &mut [f32], lr: f32, t: i32)
        => adam_body
}

on_path_width! {
    /// [`validation_terms_body`] on the kernel's vector width.
    fn validation_terms(out: &[f32], stride: usize, y: &[f32], max_lv: &[f32], min_lv: &[f32],
        terms: &mut [Vec<f32>; 2]) => validation_terms_body
}

/// Each value's squared error and Gaussian NLL term of a member's predictions `out` (rows of
/// `stride`: means, then raw log-variances) against `y`: `terms[0]` and `terms[1]`, row after
/// row. Value by value across a row, so that the bounds' exps and lns vectorize.
#[inline(always)]
fn validation_terms_body(
    _path: KernelPath,
    out: &[f32],
    stride: usize,
    y: &[f32],
    max_lv: &[f32],
    min_lv: &[f32],
    terms: &mut [Vec<f32>; 2],
) {
    let s = max_lv.len();
    let rows = y.len() / s.max(1);
    let [sq, nll] = terms;
    for v in [&mut *sq, &mut *nll] {
        v.clear();
        v.resize(rows * s, 0.0);
    }
    let ln_tau = std::f32::consts::TAU.ln();
    for r in 0..rows {
        let (mean, raw) = out[r * stride..r * stride + 2 * s].split_at(s);
        let values = mean.iter().zip(raw).zip(&y[r * s..(r + 1) * s]);
        let bounds = max_lv.iter().zip(min_lv);
        let outs = sq[r * s..(r + 1) * s]
            .iter_mut()
            .zip(&mut nll[r * s..(r + 1) * s]);
        for (((q, t), ((m, raw), y)), (hi, lo)) in outs.zip(values).zip(bounds) {
            let d = m - y;
            let (lv, _, _) = bounded(*raw, *hi, *lo);
            *q = d * d;
            *t = 0.5 * (d * d * fastmath::exp(-lv) + lv + ln_tau);
        }
    }
}

#[inline(always)]
fn adam_body(
    _: KernelPath,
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
pub(super) fn prepare(
    path: KernelPath,
    step: &MemberStep,
    net: &PackedMember,
    rows: &[usize],
    batch: &mut Batch,
) {
    let s = step.data.header.state_dim;
    let n = rows.len();
    batch.rows = n;
    batch.bound_grads = (step.cfg.loss == Loss::Nll).then(|| [Vec::new(), Vec::new()]);
    step.normalized.gather(rows, &mut batch.x, &mut batch.y);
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
                path,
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
pub(super) struct RowsPiece<'a> {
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
pub(super) fn row_pieces<'a>(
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

on_path_width! {
    /// [`rows_piece_body`] on the kernel's vector width (its element-wise work: SiLU, the loss).
    fn rows_piece(step: &MemberStep, piece: RowsPiece, ws: &mut Workspace) => rows_piece_body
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
    if ws.zeros.len() < net.max_padded() {
        ws.zeros.resize(net.max_padded(), 0.0);
    }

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
                bias: &ws.zeros[..below],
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
pub(super) enum GradientPiece<'a> {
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
pub(super) struct SumsOf<'a> {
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
pub(super) fn gradient_pieces<'a>(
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
pub(super) fn gradient_piece(path: KernelPath, piece: GradientPiece, ws: &mut Workspace) {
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
            if ws.zeros.len() < padded {
                ws.zeros.resize(padded, 0.0);
            }
            kernel::gemm_t(
                path,
                &Gemm {
                    inputs: rows,
                    padded,
                    weights: dz,
                    bias: &ws.zeros[..padded],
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The blocked transpose (8 × 8 in AVX2 registers, the edges one by one) against the
    /// definition on every path this CPU runs, on sizes that end inside a block both ways and
    /// strides wider than the rows.
    #[test]
    fn the_transpose_moves_every_value_to_its_place() {
        for (rows, cols) in [
            (0, 5),
            (1, 1),
            (7, 9),
            (8, 8),
            (16, 24),
            (57, 200),
            (200, 90),
            (13, 3),
        ] {
            let (from_stride, to_stride) = (cols + 3, rows + 5);
            let from: Vec<f32> = (0..rows * from_stride).map(|i| i as f32 + 0.5).collect();
            for path in KernelPath::ALL.into_iter().filter(|p| p.supported()) {
                let mut to = vec![-1.0f32; cols * to_stride];
                transpose(path, &from, from_stride, rows, cols, &mut to, to_stride);
                for c in 0..cols {
                    for r in 0..to_stride {
                        let want = if r < rows {
                            from[r * from_stride + c]
                        } else {
                            -1.0
                        };
                        let at = format!("{}: {rows} × {cols}: ({r}, {c})", path.name());
                        assert_eq!(to[c * to_stride + r], want, "{at}");
                    }
                }
            }
        }
    }
}
