//! The planner's matrix kernel: one dense layer `y = act(bias + x · W)` for a block of rows, in
//! one fixed arithmetic order. Every output is a single chain over its inputs, `k = 0, 1, …`,
//! each step one fused multiply-add (`acc = x[k]·w[k] + acc`, rounded once) starting from the
//! bias; SiLU is applied to the finished sum with the same IEEE operations on every path. The
//! scalar path (`f32::mul_add`), the AVX2+FMA path (8 lanes) and the AVX-512 path (16 lanes) only
//! differ in how many outputs they carry side by side, so they give the same bits — which is
//! what lets a plan made on one x86-64 machine be re-made on another. `SKYHAUL_KERNEL=scalar|
//! avx2|avx512` forces a path (tests do); otherwise the widest the CPU runs is chosen.
//!
//! Weights are packed once per model: `k × n_pad` row-major, the outputs padded with zero
//! columns to a multiple of 16 so that both vector widths tile them without a remainder.
//!
//! This file holds the row-major kernel (a row's values side by side: training, the rows'
//! reference); [`super::lanes`] holds the one the planner's tiles use (rows side by side), and
//! `kernel/x86.rs` the vector code of this one.

use super::fastmath::silu;
use super::mlp::Member;
use serde::{Deserialize, Serialize};

#[cfg(target_arch = "x86_64")]
mod x86;

/// Output columns are padded to a multiple of this.
pub const COLUMN_PAD: usize = 16;

/// A way of computing the same layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum KernelPath {
    /// One output at a time with `f32::mul_add`: any CPU.
    Scalar,
    /// 8 outputs side by side (x86-64 with AVX2 and FMA).
    Avx2,
    /// 16 outputs side by side (x86-64 with AVX-512F and DQ).
    Avx512,
}

impl KernelPath {
    /// Every path, narrowest first.
    pub const ALL: [KernelPath; 3] = [KernelPath::Scalar, KernelPath::Avx2, KernelPath::Avx512];

    /// Its name, as `SKYHAUL_KERNEL` spells it.
    pub fn name(self) -> &'static str {
        match self {
            KernelPath::Scalar => "scalar",
            KernelPath::Avx2 => "avx2",
            KernelPath::Avx512 => "avx512",
        }
    }

    /// Whether this CPU runs it.
    pub fn supported(self) -> bool {
        match self {
            KernelPath::Scalar => true,
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx2 => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
            }
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx512 => {
                std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("avx512dq")
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// The paths this CPU runs.
    pub fn supported_paths() -> Vec<KernelPath> {
        KernelPath::ALL
            .into_iter()
            .filter(|p| p.supported())
            .collect()
    }

    /// The widest path this CPU runs.
    pub fn widest() -> KernelPath {
        *KernelPath::supported_paths()
            .last()
            .unwrap_or(&KernelPath::Scalar)
    }

    /// The path to use: `SKYHAUL_KERNEL` when set (an error when it names an unknown path or one
    /// this CPU cannot run), else the widest.
    pub fn from_env() -> Result<KernelPath, String> {
        match std::env::var("SKYHAUL_KERNEL") {
            Err(_) => Ok(KernelPath::widest()),
            Ok(v) => KernelPath::parse(&v).map_err(|e| format!("SKYHAUL_KERNEL={v}: {e}")),
        }
    }

    /// The path named `name`, if this CPU runs it.
    pub fn parse(name: &str) -> Result<KernelPath, String> {
        let path = KernelPath::ALL
            .into_iter()
            .find(|p| p.name() == name.trim())
            .ok_or_else(|| "expected one of scalar, avx2, avx512".to_string())?;
        if path.supported() {
            Ok(path)
        } else {
            Err(format!("this CPU does not run the {} path", path.name()))
        }
    }
}

/// f32 values whose first one sits on a 64-byte boundary, so that the kernel's vector loads and
/// stores never straddle two cache lines (every row stride is a multiple of 16 values too).
#[derive(Debug, Default)]
pub struct Aligned {
    buf: Vec<f32>,
    start: usize,
    len: usize,
}

impl Aligned {
    /// `len` zeros.
    pub fn zeros(len: usize) -> Aligned {
        let buf = vec![0.0f32; len + 16];
        let misalign = (buf.as_ptr() as usize % 64) / 4;
        let start = (16 - misalign) % 16;
        Aligned { buf, start, len }
    }

    /// A copy of `values`.
    pub fn from_slice(values: &[f32]) -> Aligned {
        let mut a = Aligned::zeros(values.len());
        a.as_mut_slice().copy_from_slice(values);
        a
    }

    /// The values.
    pub fn as_slice(&self) -> &[f32] {
        &self.buf[self.start..self.start + self.len]
    }

    /// The values, to write.
    pub fn as_mut_slice(&mut self) -> &mut [f32] {
        &mut self.buf[self.start..self.start + self.len]
    }

    /// How many values.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl Clone for Aligned {
    // A copy is aligned anew: its allocation may sit elsewhere.
    fn clone(&self) -> Aligned {
        Aligned::from_slice(self.as_slice())
    }
}

/// One layer, packed for the kernel.
#[derive(Debug, Clone)]
pub struct PackedLayer {
    /// Inputs.
    pub inputs: usize,
    /// Real outputs.
    pub outputs: usize,
    /// Outputs padded to [`COLUMN_PAD`]: the row stride of the layer's result.
    pub padded: usize,
    /// Weights, `inputs × padded`, zero in the padding.
    pub weights: Aligned,
    /// Biases, `padded`, zero in the padding.
    pub bias: Aligned,
    /// SiLU after the sum (hidden layers).
    pub silu: bool,
}

/// One ensemble member, packed.
#[derive(Debug, Clone)]
pub struct PackedMember {
    /// Layers, input first.
    pub layers: Vec<PackedLayer>,
}

impl PackedMember {
    /// Packs a member (hidden layers SiLU, the last linear).
    pub fn pack(member: &Member) -> PackedMember {
        let last = member.layers.len().saturating_sub(1);
        let layers = member
            .layers
            .iter()
            .enumerate()
            .map(|(i, l)| {
                let padded = l.outputs.div_ceil(COLUMN_PAD) * COLUMN_PAD;
                let mut weights = vec![0.0f32; l.inputs * padded];
                for k in 0..l.inputs {
                    weights[k * padded..k * padded + l.outputs]
                        .copy_from_slice(&l.weights[k * l.outputs..(k + 1) * l.outputs]);
                }
                let mut bias = vec![0.0f32; padded];
                bias[..l.outputs].copy_from_slice(&l.bias);
                PackedLayer {
                    inputs: l.inputs,
                    outputs: l.outputs,
                    padded,
                    weights: Aligned::from_slice(&weights),
                    bias: Aligned::from_slice(&bias),
                    silu: i < last,
                }
            })
            .collect();
        PackedMember { layers }
    }

    /// The widest padded layer (the size of a row of the working buffers).
    pub fn max_padded(&self) -> usize {
        self.layers.iter().map(|l| l.padded).max().unwrap_or(0)
    }

    /// Row stride of the output.
    pub fn output_stride(&self) -> usize {
        self.layers.last().map(|l| l.padded).unwrap_or(0)
    }

    /// Multiply-adds of one row's forward, counted as two operations each (padding excluded).
    pub fn flops_per_row(&self) -> f64 {
        self.layers
            .iter()
            .map(|l| 2.0 * (l.inputs * l.outputs) as f64)
            .sum()
    }
}

/// Working buffers of [`forward`] and [`super::lanes::forward_lanes`].
#[derive(Debug, Default, Clone)]
pub struct Buffers {
    a: Aligned,
    b: Aligned,
}

impl Buffers {
    /// A forward through `layers` layers in the two buffers (grown to `len` values each):
    /// `layer(i, input, output)` reads `x` for the first layer and the layer before's output
    /// after it. Returns the last layer's buffer.
    pub(super) fn chain(
        &mut self,
        len: usize,
        layers: usize,
        x: &[f32],
        mut layer: impl FnMut(usize, &[f32], &mut [f32]),
    ) -> &[f32] {
        let Buffers { a, b } = self;
        if a.len() < len {
            *a = Aligned::zeros(len);
            *b = Aligned::zeros(len);
        }
        for i in 0..layers {
            if i == 0 {
                layer(i, x, a.as_mut_slice());
            } else {
                layer(i, a.as_slice(), b.as_mut_slice());
                std::mem::swap(a, b);
            }
        }
        a.as_slice()
    }
}

/// The member's output for `rows` rows of `x` (row stride `x_stride`, at least the input
/// count): `rows × output_stride()` values, of which the first `outputs` of each row are real.
pub fn forward<'b>(
    path: KernelPath,
    member: &PackedMember,
    x: &[f32],
    x_stride: usize,
    rows: usize,
    buffers: &'b mut Buffers,
) -> &'b [f32] {
    let len = rows * member.max_padded();
    let out = buffers.chain(len, member.layers.len(), x, |i, input, output| {
        let stride = if i == 0 {
            x_stride
        } else {
            member.layers[i - 1].padded
        };
        layer(path, &member.layers[i], input, stride, rows, output);
    });
    &out[..rows * member.output_stride()]
}

/// `y (rows × l.padded) = act(bias + x · W)` for `rows` rows of `x` (stride `x_stride`).
pub fn layer(
    path: KernelPath,
    l: &PackedLayer,
    x: &[f32],
    x_stride: usize,
    rows: usize,
    y: &mut [f32],
) {
    gemm(path, &l.gemm(), x, x_stride, rows, y);
}

/// A product the kernel computes, `y = act(bias + x · W)`, over borrowed operands: a packed
/// layer's, or (in training) the backward pass's transposed activations and gradients.
#[derive(Debug, Clone, Copy)]
pub struct Gemm<'a> {
    /// The length of the sum (rows of `weights`).
    pub inputs: usize,
    /// Columns of `weights`, `bias` and `y`: a multiple of [`COLUMN_PAD`].
    pub padded: usize,
    /// `inputs × padded`, row-major.
    pub weights: &'a [f32],
    /// `padded` starting values of the sums.
    pub bias: &'a [f32],
    /// SiLU after the sum.
    pub silu: bool,
}

impl PackedLayer {
    /// A matrix in this layer's packed layout (`inputs × padded`) without its padding
    /// (`inputs × outputs`), the inverse of packing.
    pub fn unpad(&self, packed: &[f32]) -> Vec<f32> {
        (0..self.inputs)
            .flat_map(|k| {
                packed[k * self.padded..k * self.padded + self.outputs]
                    .iter()
                    .copied()
            })
            .collect()
    }

    /// The layer as a kernel product.
    pub fn gemm(&self) -> Gemm<'_> {
        Gemm {
            inputs: self.inputs,
            padded: self.padded,
            weights: self.weights.as_slice(),
            bias: self.bias.as_slice(),
            silu: self.silu,
        }
    }
}

/// `y (rows × g.padded) = act(bias + x · W)` for `rows` rows of `x` (stride `x_stride`), every
/// output one fused multiply-add chain over `k = 0, 1, …` from its bias, on any path.
pub fn gemm(path: KernelPath, g: &Gemm, x: &[f32], x_stride: usize, rows: usize, y: &mut [f32]) {
    gemm_any::<false>(path, g, x, x_stride, rows, y)
}

/// [`gemm`] with `x` given transposed: row `r`'s `k`-th value is `x_t[k · x_stride + r]` (for
/// training's `∂W = inputᵀ · ∂z` without copying the input). The same chains, the same bits.
pub fn gemm_t(
    path: KernelPath,
    g: &Gemm,
    x_t: &[f32],
    x_stride: usize,
    rows: usize,
    y: &mut [f32],
) {
    gemm_any::<true>(path, g, x_t, x_stride, rows, y)
}

/// Where row `i`'s `k`-th input is: `x[i · stride + k]`, or transposed `x[k · stride + i]`.
#[inline(always)]
fn x_index<const XT: bool>(i: usize, k: usize, stride: usize) -> usize {
    if XT {
        k * stride + i
    } else {
        i * stride + k
    }
}

fn gemm_any<const XT: bool>(
    path: KernelPath,
    g: &Gemm,
    x: &[f32],
    x_stride: usize,
    rows: usize,
    y: &mut [f32],
) {
    if rows == 0 {
        return;
    }
    if g.inputs > 0 {
        let (minor, major) = if XT {
            (rows, g.inputs)
        } else {
            (g.inputs, rows)
        };
        assert!(x_stride >= minor && x.len() >= (major - 1) * x_stride + minor);
    }
    assert!(y.len() >= rows * g.padded && g.padded.is_multiple_of(COLUMN_PAD));
    assert!(g.weights.len() >= g.inputs * g.padded && g.bias.len() >= g.padded);
    assert!(
        path.supported(),
        "kernel path {} not supported here",
        path.name()
    );
    match path {
        KernelPath::Scalar => gemm_scalar::<XT>(g, x, x_stride, rows, y),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU runs the path (asserted) and the sizes are checked above.
        KernelPath::Avx2 => unsafe { x86::gemm_avx2::<XT>(g, x, x_stride, rows, y) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        KernelPath::Avx512 => unsafe { x86::gemm_avx512::<XT>(g, x, x_stride, rows, y) },
        #[cfg(not(target_arch = "x86_64"))]
        _ => unreachable!("vector paths exist on x86-64 only"),
    }
}

fn gemm_scalar<const XT: bool>(g: &Gemm, x: &[f32], x_stride: usize, rows: usize, y: &mut [f32]) {
    for r in 0..rows {
        let yr = &mut y[r * g.padded..(r + 1) * g.padded];
        for (o, out) in yr.iter_mut().enumerate() {
            let mut acc = g.bias[o];
            for k in 0..g.inputs {
                acc = x[x_index::<XT>(r, k, x_stride)].mul_add(g.weights[k * g.padded + o], acc);
            }
            *out = if g.silu { silu(acc) } else { acc };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pets::model::Ensemble;
    use crate::pets::trainer::dfdx_forward;
    use rand::{Rng, SeedableRng};

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn silu_handles_extremes() {
        assert!(silu(f32::NAN).is_nan());
        assert_eq!(silu(f32::INFINITY), f32::INFINITY);
    }

    #[test]
    fn every_path_gives_the_same_bits_and_matches_dfdx() {
        // Odd sizes: rows not a multiple of any row group, outputs not of any vector width.
        let model = Ensemble::random(13, 5, 2, true, &[37, 50], 2, 4);
        let rows = 23;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let stride = 20;
        let mut x: Vec<f32> = (0..rows * stride)
            .map(|_| rng.random_range(-3.0..3.0))
            .collect();
        // Extremes reach SiLU's clamp; a NaN row stays NaN on every path.
        x[3] = 1e4;
        x[stride * 5] = -1e4;
        x[stride * 7 + 2] = f32::NAN;
        for member in 0..2 {
            let packed = PackedMember::pack(&model.members[member]);
            let mut outs = Vec::new();
            for path in KernelPath::supported_paths() {
                let mut buffers = Buffers::default();
                let out = forward(path, &packed, &x, stride, rows, &mut buffers).to_vec();
                outs.push((path, out));
            }
            let (_, scalar) = &outs[0];
            for (path, out) in &outs[1..] {
                for (i, (a, b)) in scalar.iter().zip(out).enumerate() {
                    assert!(
                        a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()),
                        "{}: value {i}: {a} vs {b}",
                        path.name()
                    );
                }
            }
            // Against dfdx, on rows without extremes.
            let clean: Vec<f32> = (0..rows)
                .filter(|r| ![0, 5, 7].contains(r))
                .flat_map(|r| x[r * stride..r * stride + 18].to_vec())
                .collect();
            let n = clean.len() / 18;
            let reference = dfdx_forward(&model, member, &clean, n);
            let mut buffers = Buffers::default();
            let out = forward(KernelPath::widest(), &packed, &clean, 18, n, &mut buffers);
            let scale = reference.iter().fold(1e-6f32, |m, v| m.max(v.abs()));
            for r in 0..n {
                for o in 0..26 {
                    let (a, b) = (out[r * packed.output_stride() + o], reference[r * 26 + o]);
                    assert!(
                        (a - b).abs() / scale <= 1e-5,
                        "row {r} output {o}: {a} vs {b}"
                    );
                }
            }
        }
    }

    /// `gemm_t` reads its input transposed in place: the same bits as `gemm` on a copy
    /// transposed by hand, on every path, for sizes that leave remainders everywhere.
    #[test]
    fn the_transposed_input_gives_the_same_bits() {
        let (rows, inputs, padded) = (19, 13, 32);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut values =
            |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-2.0..2.0)).collect() };
        let (weights, bias) = (values(inputs * padded), values(padded));
        let x_t_stride = rows + 3;
        let x_t = values(inputs * x_t_stride);
        let x: Vec<f32> = (0..rows)
            .flat_map(|r| (0..inputs).map(move |k| (r, k)))
            .map(|(r, k)| x_t[k * x_t_stride + r])
            .collect();
        let g = Gemm {
            inputs,
            padded,
            weights: &weights,
            bias: &bias,
            silu: true,
        };
        let mut reference = vec![0.0; rows * padded];
        gemm(KernelPath::Scalar, &g, &x, inputs, rows, &mut reference);
        for path in KernelPath::supported_paths() {
            let (mut plain, mut transposed) = (vec![0.0; rows * padded], vec![0.0; rows * padded]);
            gemm(path, &g, &x, inputs, rows, &mut plain);
            gemm_t(path, &g, &x_t, x_t_stride, rows, &mut transposed);
            assert_eq!(bits(&plain), bits(&reference), "{}", path.name());
            assert_eq!(
                bits(&transposed),
                bits(&reference),
                "{} transposed",
                path.name()
            );
        }
    }

    #[test]
    fn a_row_does_not_depend_on_its_neighbours() {
        let model = Ensemble::random(9, 4, 2, true, &[40, 40], 1, 8);
        let packed = PackedMember::pack(&model.members[0]);
        let x: Vec<f32> = (0..17 * 13).map(|i| (i as f32 * 0.31).sin()).collect();
        let mut buffers = Buffers::default();
        let all = forward(KernelPath::widest(), &packed, &x, 13, 17, &mut buffers).to_vec();
        let stride = packed.output_stride();
        for r in [0, 8, 16] {
            let one = forward(
                KernelPath::widest(),
                &packed,
                &x[r * 13..],
                13,
                1,
                &mut buffers,
            );
            assert_eq!(
                bits(&one[..stride]),
                bits(&all[r * stride..(r + 1) * stride])
            );
        }
    }

    #[test]
    fn kernel_names_parse_and_unknown_ones_are_refused() {
        assert_eq!(KernelPath::parse("scalar"), Ok(KernelPath::Scalar));
        assert!(KernelPath::parse("avx9")
            .unwrap_err()
            .contains("expected one of"));
        for path in KernelPath::ALL {
            assert_eq!(KernelPath::parse(path.name()).is_ok(), path.supported());
        }
    }
}
