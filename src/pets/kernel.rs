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

use super::fastmath::silu;
use super::model::Member;
use serde::{Deserialize, Serialize};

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

/// The CPU a plan or a measurement ran on (recorded with MPC sessions, printed by the bench).
#[derive(Debug, Clone, Serialize)]
pub struct CpuInfo {
    /// `model name` of /proc/cpuinfo.
    pub model: String,
    /// Logical CPUs this process may use.
    pub logical_cpus: usize,
    /// Vector features that matter to the planner, as the CPU reports them.
    pub features: Vec<String>,
}

impl CpuInfo {
    /// Reads the CPU's model and features (at run time: the CPU changes between machines).
    pub fn detect() -> CpuInfo {
        let text = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let field = |name: &str| {
            text.lines()
                .find(|l| l.starts_with(name))
                .and_then(|l| l.split(':').nth(1))
                .map(|v| v.trim().to_string())
        };
        let flags = field("flags").unwrap_or_default();
        let wanted = ["fma", "avx2", "avx512f", "avx512_bf16", "amx_bf16"];
        CpuInfo {
            model: field("model name").unwrap_or_else(|| "unknown".into()),
            logical_cpus: super::planner::default_threads(),
            features: wanted
                .iter()
                .filter(|f| flags.split_whitespace().any(|x| x == **f))
                .map(|f| f.to_string())
                .collect(),
        }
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

/// Working buffers of [`forward`].
#[derive(Debug, Default, Clone)]
pub struct Buffers {
    a: Aligned,
    b: Aligned,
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
    let width = member.max_padded();
    let Buffers { a, b } = buffers;
    if a.len() < rows * width {
        *a = Aligned::zeros(rows * width);
        *b = Aligned::zeros(rows * width);
    }
    for (i, l) in member.layers.iter().enumerate() {
        if i == 0 {
            layer(path, l, x, x_stride, rows, a.as_mut_slice());
        } else {
            let stride = member.layers[i - 1].padded;
            layer(path, l, a.as_slice(), stride, rows, b.as_mut_slice());
            std::mem::swap(a, b);
        }
    }
    &a.as_slice()[..rows * member.output_stride()]
}

/// Rows are computed in lanes of this many (a vector of the widest path).
pub const LANE_BLOCK: usize = 16;
/// Outputs computed side by side by the lanes kernel (the last block of a layer holds the rest).
const LANE_OUTPUTS: usize = 6;
/// Inputs summed per pass of the lanes kernel: a pass's inputs of 64 rows (25 KB) stay in L1
/// while every block of outputs reads them; the partial sums wait in the output between passes
/// (stored exactly, so the chains and their bits are those of one pass).
const LANE_INPUTS_PER_PASS: usize = 128;

/// One layer packed for [`forward_lanes`]: the weights of each block of [`LANE_OUTPUTS`]
/// outputs side by side, input after input, so that a block reads them in one stream.
#[derive(Debug, Clone)]
pub struct LanesLayer {
    /// Inputs.
    pub inputs: usize,
    /// Outputs.
    pub outputs: usize,
    /// Block `o0` (width `w`) holds weight (k, o0 + j) at `o0 · inputs + k · w + j`.
    panels: Aligned,
    bias: Vec<f32>,
    silu: bool,
}

impl LanesLayer {
    fn pack(l: &PackedLayer) -> LanesLayer {
        let mut panels = vec![0.0f32; l.inputs * l.outputs];
        for o0 in (0..l.outputs).step_by(LANE_OUTPUTS) {
            let width = LANE_OUTPUTS.min(l.outputs - o0);
            for k in 0..l.inputs {
                for j in 0..width {
                    panels[o0 * l.inputs + k * width + j] =
                        l.weights.as_slice()[k * l.padded + o0 + j];
                }
            }
        }
        LanesLayer {
            inputs: l.inputs,
            outputs: l.outputs,
            panels: Aligned::from_slice(&panels),
            bias: l.bias.as_slice()[..l.outputs].to_vec(),
            silu: l.silu,
        }
    }

    /// The weight of input `k` in output `o`.
    fn weight(&self, k: usize, o: usize) -> f32 {
        let o0 = o - o % LANE_OUTPUTS;
        let width = LANE_OUTPUTS.min(self.outputs - o0);
        self.panels.as_slice()[o0 * self.inputs + k * width + (o - o0)]
    }
}

/// One ensemble member packed for [`forward_lanes`].
#[derive(Debug, Clone)]
pub struct LanesMember {
    /// Layers, input first.
    pub layers: Vec<LanesLayer>,
}

impl LanesMember {
    /// The same member in the lanes kernel's layout.
    pub fn pack(member: &PackedMember) -> LanesMember {
        LanesMember {
            layers: member.layers.iter().map(LanesLayer::pack).collect(),
        }
    }

    /// The widest layer.
    pub fn max_outputs(&self) -> usize {
        self.layers.iter().map(|l| l.outputs).max().unwrap_or(0)
    }
}

/// [`forward`] with the rows in lanes: input `k` of row `r` is `x_t[k · stride + r]` and output
/// `o` of row `r` comes back at `[o · stride + r]`, for `r < rows` rounded up to
/// [`LANE_BLOCK`] (at most `stride`, a multiple of it). Every output is the same fused
/// multiply-add chain as in [`forward`], so the same bits; vectorized along the rows instead of
/// the outputs, it needs no padded outputs and no transposition of a planner tile's lanes.
pub fn forward_lanes<'b>(
    path: KernelPath,
    member: &LanesMember,
    x_t: &[f32],
    stride: usize,
    rows: usize,
    buffers: &'b mut Buffers,
) -> &'b [f32] {
    let width = member.max_outputs();
    let Buffers { a, b } = buffers;
    if a.len() < stride * width {
        *a = Aligned::zeros(stride * width);
        *b = Aligned::zeros(stride * width);
    }
    for (i, l) in member.layers.iter().enumerate() {
        if i == 0 {
            gemm_lanes(path, l, x_t, stride, rows, a.as_mut_slice());
        } else {
            gemm_lanes(path, l, a.as_slice(), stride, rows, b.as_mut_slice());
            std::mem::swap(a, b);
        }
    }
    let outputs = member.layers.last().map(|l| l.outputs).unwrap_or(0);
    &a.as_slice()[..outputs * stride]
}

/// One layer of [`forward_lanes`]: `y_t[o · stride + r] = act(bias_o + Σ_k x_t[k · stride + r] ·
/// w_ko)`, the sum in the order k = 0, 1, ….
pub fn gemm_lanes(
    path: KernelPath,
    l: &LanesLayer,
    x_t: &[f32],
    stride: usize,
    rows: usize,
    y_t: &mut [f32],
) {
    let rows = rows.div_ceil(LANE_BLOCK) * LANE_BLOCK;
    if rows == 0 {
        return;
    }
    assert!(rows <= stride && stride.is_multiple_of(LANE_BLOCK));
    assert!(x_t.len() >= l.inputs * stride && y_t.len() >= l.outputs * stride);
    assert!(
        path.supported(),
        "kernel path {} not supported here",
        path.name()
    );
    match path {
        KernelPath::Scalar => {
            for o in 0..l.outputs {
                for r in 0..rows {
                    let mut acc = l.bias[o];
                    for k in 0..l.inputs {
                        acc = x_t[k * stride + r].mul_add(l.weight(k, o), acc);
                    }
                    y_t[o * stride + r] = if l.silu { silu(acc) } else { acc };
                }
            }
        }
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU runs the path (asserted) and the sizes are checked above.
        KernelPath::Avx2 => unsafe { x86::lanes_avx2(l, x_t, stride, rows, y_t) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        KernelPath::Avx512 => unsafe { x86::lanes_avx512(l, x_t, stride, rows, y_t) },
        #[cfg(not(target_arch = "x86_64"))]
        _ => unreachable!("vector paths exist on x86-64 only"),
    }
}

/// The passes over the inputs: `(first, end)` of each, of equal size, at most
/// [`LANE_INPUTS_PER_PASS`] each.
fn input_passes(inputs: usize) -> impl Iterator<Item = (usize, usize)> {
    let passes = inputs.div_ceil(LANE_INPUTS_PER_PASS).max(1);
    let per = inputs.div_ceil(passes).max(1);
    (0..inputs)
        .step_by(per)
        .map(move |k0| (k0, (k0 + per).min(inputs)))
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

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::super::fastmath::{EXP_POLY, LN2_HI, LN2_LO, LOG2E};
    use super::{Gemm, LanesLayer};
    use std::arch::x86_64::*;

    /// `fastmath::silu` on 16 lanes, the same bits: `floor(y)` in one rounding instruction
    /// where `fastmath::exp` truncates and corrects (the same integer for |y| < 2²³), and
    /// `p · 2ⁿ` by `vscalefps` where it multiplies by the power of two built from n's bits (both
    /// are the exact product, rounded once).
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn silu16(z: __m512) -> __m512 {
        let sign = _mm512_set1_epi32(i32::MIN);
        let x = _mm512_castsi512_ps(_mm512_xor_si512(_mm512_castps_si512(z), sign));
        let x = _mm512_max_ps(x, _mm512_set1_ps(-87.0));
        let x = _mm512_min_ps(x, _mm512_set1_ps(88.0));
        let y = _mm512_add_ps(_mm512_mul_ps(x, _mm512_set1_ps(LOG2E)), _mm512_set1_ps(0.5));
        let nf = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC }>(y);
        let r = _mm512_sub_ps(
            _mm512_sub_ps(x, _mm512_mul_ps(nf, _mm512_set1_ps(LN2_HI))),
            _mm512_mul_ps(nf, _mm512_set1_ps(LN2_LO)),
        );
        let zz = _mm512_mul_ps(r, r);
        let mut p = _mm512_set1_ps(EXP_POLY[0]);
        for c in &EXP_POLY[1..] {
            p = _mm512_add_ps(_mm512_mul_ps(p, r), _mm512_set1_ps(*c));
        }
        let p = _mm512_add_ps(_mm512_add_ps(_mm512_mul_ps(p, zz), r), _mm512_set1_ps(1.0));
        let e = _mm512_scalef_ps(p, nf);
        _mm512_div_ps(z, _mm512_add_ps(_mm512_set1_ps(1.0), e))
    }

    /// `fastmath::silu` on 8 lanes, the same bits (floor as in [`silu16`]).
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn silu8(z: __m256) -> __m256 {
        let x = _mm256_xor_ps(z, _mm256_set1_ps(-0.0));
        let x = _mm256_max_ps(x, _mm256_set1_ps(-87.0));
        let x = _mm256_min_ps(x, _mm256_set1_ps(88.0));
        let y = _mm256_add_ps(_mm256_mul_ps(x, _mm256_set1_ps(LOG2E)), _mm256_set1_ps(0.5));
        // floor(y) in one rounding instruction (the integer `fastmath::exp` makes).
        let nf = _mm256_floor_ps(y);
        let n = _mm256_cvttps_epi32(nf);
        let r = _mm256_sub_ps(
            _mm256_sub_ps(x, _mm256_mul_ps(nf, _mm256_set1_ps(LN2_HI))),
            _mm256_mul_ps(nf, _mm256_set1_ps(LN2_LO)),
        );
        let zz = _mm256_mul_ps(r, r);
        let mut p = _mm256_set1_ps(EXP_POLY[0]);
        for c in &EXP_POLY[1..] {
            p = _mm256_add_ps(_mm256_mul_ps(p, r), _mm256_set1_ps(*c));
        }
        let p = _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(p, zz), r), _mm256_set1_ps(1.0));
        let scale = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_add_epi32(
            n,
            _mm256_set1_epi32(127),
        )));
        let e = _mm256_mul_ps(p, scale);
        _mm256_div_ps(z, _mm256_add_ps(_mm256_set1_ps(1.0), e))
    }

    /// `MR` rows × `NV` vectors of 16 outputs, starting at row `x`/`y` and column `col`.
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn block512<const MR: usize, const NV: usize, const XT: bool>(
        l: &Gemm,
        x: *const f32,
        x_stride: usize,
        y: *mut f32,
        col: usize,
    ) {
        let w = l.weights.as_ptr().add(col);
        let mut acc = [[_mm512_setzero_ps(); NV]; MR];
        for j in 0..NV {
            let b = _mm512_loadu_ps(l.bias.as_ptr().add(col + 16 * j));
            for row in acc.iter_mut() {
                row[j] = b;
            }
        }
        for k in 0..l.inputs {
            let wk = w.add(k * l.padded);
            let mut wv = [_mm512_setzero_ps(); NV];
            for (j, v) in wv.iter_mut().enumerate() {
                *v = _mm512_loadu_ps(wk.add(16 * j));
            }
            for (i, row) in acc.iter_mut().enumerate() {
                let xv = _mm512_set1_ps(*x.add(super::x_index::<XT>(i, k, x_stride)));
                for j in 0..NV {
                    row[j] = _mm512_fmadd_ps(xv, wv[j], row[j]);
                }
            }
        }
        for (i, row) in acc.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                let v = if l.silu { silu16(*v) } else { *v };
                _mm512_storeu_ps(y.add(i * l.padded + col + 16 * j), v);
            }
        }
    }

    /// `MR` rows × `NV` vectors of 8 outputs.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn block256<const MR: usize, const NV: usize, const XT: bool>(
        l: &Gemm,
        x: *const f32,
        x_stride: usize,
        y: *mut f32,
        col: usize,
    ) {
        let w = l.weights.as_ptr().add(col);
        let mut acc = [[_mm256_setzero_ps(); NV]; MR];
        for j in 0..NV {
            let b = _mm256_loadu_ps(l.bias.as_ptr().add(col + 8 * j));
            for row in acc.iter_mut() {
                row[j] = b;
            }
        }
        for k in 0..l.inputs {
            let wk = w.add(k * l.padded);
            let mut wv = [_mm256_setzero_ps(); NV];
            for (j, v) in wv.iter_mut().enumerate() {
                *v = _mm256_loadu_ps(wk.add(8 * j));
            }
            for (i, row) in acc.iter_mut().enumerate() {
                let xv = _mm256_set1_ps(*x.add(super::x_index::<XT>(i, k, x_stride)));
                for j in 0..NV {
                    row[j] = _mm256_fmadd_ps(xv, wv[j], row[j]);
                }
            }
        }
        for (i, row) in acc.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                let v = if l.silu { silu8(*v) } else { *v };
                _mm256_storeu_ps(y.add(i * l.padded + col + 8 * j), v);
            }
        }
    }

    /// `$block::<n, $nv>` for a group of `n` (1 to 8) rows: the row count is a constant of the
    /// block, so that its accumulators stay in registers (checked in the assembly).
    macro_rules! rows_block {
        ($block:ident, $nv:literal, $xt:ident, $n:expr, $l:expr, $x:expr, $xs:expr, $y:expr, $col:expr) => {
            match $n {
                1 => $block::<1, $nv, $xt>($l, $x, $xs, $y, $col),
                2 => $block::<2, $nv, $xt>($l, $x, $xs, $y, $col),
                3 => $block::<3, $nv, $xt>($l, $x, $xs, $y, $col),
                4 => $block::<4, $nv, $xt>($l, $x, $xs, $y, $col),
                5 => $block::<5, $nv, $xt>($l, $x, $xs, $y, $col),
                6 => $block::<6, $nv, $xt>($l, $x, $xs, $y, $col),
                7 => $block::<7, $nv, $xt>($l, $x, $xs, $y, $col),
                8 => $block::<8, $nv, $xt>($l, $x, $xs, $y, $col),
                _ => unreachable!("row groups hold 1 to 8 rows"),
            }
        };
    }

    /// The AVX-512 layer: rows in groups of 8, and for each group the columns in blocks of 48
    /// (then 32 or 16), so that 24 accumulators stay in registers. The row group is the outer
    /// loop: its inputs stay in L1 while the weights stream from L2 (the other order, weights
    /// resident and rows streaming, measured 10–20 % slower on a 64-row tile).
    #[target_feature(enable = "avx512f")]
    pub unsafe fn gemm_avx512<const XT: bool>(
        l: &Gemm,
        x: &[f32],
        x_stride: usize,
        rows: usize,
        y: &mut [f32],
    ) {
        for r0 in (0..rows).step_by(8) {
            let n = 8.min(rows - r0);
            let (xp, yp) = (
                x.as_ptr().add(super::x_index::<XT>(r0, 0, x_stride)),
                y.as_mut_ptr().add(r0 * l.padded),
            );
            for col in (0..l.padded).step_by(48) {
                match (l.padded - col) / 16 {
                    1 => rows_block!(block512, 1, XT, n, l, xp, x_stride, yp, col),
                    2 => rows_block!(block512, 2, XT, n, l, xp, x_stride, yp, col),
                    _ => rows_block!(block512, 3, XT, n, l, xp, x_stride, yp, col),
                }
            }
        }
    }

    /// A block of the lanes kernel for one vector width: `NO` outputs from `o0` × `RV` vectors
    /// of `$w` rows from `r0`, inputs `k0..k1`. The sums start from the bias (first pass) or the
    /// partial sums in `y_t`, and SiLU is applied after the last pass.
    macro_rules! lanes_block {
        ($name:ident, $feature:literal, $w:literal, $zero:ident, $set1:ident, $load:ident,
         $fmadd:ident, $store:ident, $silu:ident) => {
            #[inline]
            #[target_feature(enable = $feature)]
            unsafe fn $name<const RV: usize, const NO: usize, const FIRST: bool>(
                l: &LanesLayer,
                (k0, k1): (usize, usize),
                x_t: *const f32,
                stride: usize,
                y_t: *mut f32,
                o0: usize,
                r0: usize,
            ) {
                let mut acc = [[$zero(); RV]; NO];
                if FIRST {
                    for (j, outs) in acc.iter_mut().enumerate() {
                        let b = $set1(l.bias[o0 + j]);
                        for v in outs.iter_mut() {
                            *v = b;
                        }
                    }
                } else {
                    for (j, outs) in acc.iter_mut().enumerate() {
                        for (i, v) in outs.iter_mut().enumerate() {
                            *v = $load(y_t.add((o0 + j) * stride + r0 + $w * i));
                        }
                    }
                }
                let w = l.panels.as_slice().as_ptr().add(o0 * l.inputs);
                for k in k0..k1 {
                    let mut xv = [$zero(); RV];
                    for (i, v) in xv.iter_mut().enumerate() {
                        *v = $load(x_t.add(k * stride + r0 + $w * i));
                    }
                    let wk = w.add(k * NO);
                    for (j, outs) in acc.iter_mut().enumerate() {
                        let wv = $set1(*wk.add(j));
                        for i in 0..RV {
                            outs[i] = $fmadd(xv[i], wv, outs[i]);
                        }
                    }
                }
                let silu = l.silu && k1 == l.inputs;
                for (j, outs) in acc.iter().enumerate() {
                    for (i, v) in outs.iter().enumerate() {
                        let v = if silu { $silu(*v) } else { *v };
                        $store(y_t.add((o0 + j) * stride + r0 + $w * i), v);
                    }
                }
            }
        };
    }

    lanes_block!(
        lanes_block512,
        "avx512f",
        16,
        _mm512_setzero_ps,
        _mm512_set1_ps,
        _mm512_loadu_ps,
        _mm512_fmadd_ps,
        _mm512_storeu_ps,
        silu16
    );
    lanes_block!(
        lanes_block256,
        "avx2,fma",
        8,
        _mm256_setzero_ps,
        _mm256_set1_ps,
        _mm256_loadu_ps,
        _mm256_fmadd_ps,
        _mm256_storeu_ps,
        silu8
    );

    /// `$block::<$rv, NO>` over a layer: for each pass over the inputs, its outputs in blocks
    /// of `LANE_OUTPUTS`, then the rest in one block (so that its chains still fill the pipes).
    macro_rules! lanes_layer {
        // One pass; whether it is the first is a constant of the block, so that its
        // accumulators stay in registers (with a run-time choice LLVM kept the 4 × 6 block's in
        // memory, a store after every FMA: half the speed).
        (@pass $block:ident, $rv:literal, $first:literal, $l:expr, $pass:expr, $x:expr, $s:expr, $y:expr, $r0:expr) => {{
            let mut o0 = 0;
            while o0 + super::LANE_OUTPUTS <= $l.outputs {
                $block::<$rv, { super::LANE_OUTPUTS }, $first>($l, $pass, $x, $s, $y, o0, $r0);
                o0 += super::LANE_OUTPUTS;
            }
            match $l.outputs - o0 {
                0 => {}
                1 => $block::<$rv, 1, $first>($l, $pass, $x, $s, $y, o0, $r0),
                2 => $block::<$rv, 2, $first>($l, $pass, $x, $s, $y, o0, $r0),
                3 => $block::<$rv, 3, $first>($l, $pass, $x, $s, $y, o0, $r0),
                4 => $block::<$rv, 4, $first>($l, $pass, $x, $s, $y, o0, $r0),
                _ => $block::<$rv, 5, $first>($l, $pass, $x, $s, $y, o0, $r0),
            }
        }};
        ($block:ident, $rv:literal, $l:expr, $x:expr, $s:expr, $y:expr, $r0:expr) => {{
            for pass in super::input_passes($l.inputs) {
                if pass.0 == 0 {
                    lanes_layer!(@pass $block, $rv, true, $l, pass, $x, $s, $y, $r0);
                } else {
                    lanes_layer!(@pass $block, $rv, false, $l, pass, $x, $s, $y, $r0);
                }
            }
        }};
    }

    /// The AVX-512 layer with rows in lanes: up to 64 rows (4 vectors) × 6 outputs at a time,
    /// 24 accumulators in registers; per input 4 row loads and 6 broadcast weights.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn lanes_avx512(
        l: &LanesLayer,
        x_t: &[f32],
        stride: usize,
        rows: usize,
        y_t: &mut [f32],
    ) {
        let (x, y) = (x_t.as_ptr(), y_t.as_mut_ptr());
        for r0 in (0..rows).step_by(64) {
            match (rows - r0) / 16 {
                1 => lanes_layer!(lanes_block512, 1, l, x, stride, y, r0),
                2 => lanes_layer!(lanes_block512, 2, l, x, stride, y, r0),
                3 => lanes_layer!(lanes_block512, 3, l, x, stride, y, r0),
                _ => lanes_layer!(lanes_block512, 4, l, x, stride, y, r0),
            }
        }
    }

    /// The AVX2 layer with rows in lanes: 16 rows (2 vectors) × 6 outputs at a time.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn lanes_avx2(
        l: &LanesLayer,
        x_t: &[f32],
        stride: usize,
        rows: usize,
        y_t: &mut [f32],
    ) {
        let (x, y) = (x_t.as_ptr(), y_t.as_mut_ptr());
        for r0 in (0..rows).step_by(16) {
            lanes_layer!(lanes_block256, 2, l, x, stride, y, r0);
        }
    }

    /// The AVX2 layer: rows in groups of 6, columns in blocks of 16 (12 accumulators).
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn gemm_avx2<const XT: bool>(
        l: &Gemm,
        x: &[f32],
        x_stride: usize,
        rows: usize,
        y: &mut [f32],
    ) {
        for r0 in (0..rows).step_by(6) {
            let n = 6.min(rows - r0);
            let (xp, yp) = (
                x.as_ptr().add(super::x_index::<XT>(r0, 0, x_stride)),
                y.as_mut_ptr().add(r0 * l.padded),
            );
            for col in (0..l.padded).step_by(16) {
                rows_block!(block256, 2, XT, n, l, xp, x_stride, yp, col);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pets::model::{dfdx_forward, Ensemble};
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
    fn the_lanes_kernel_gives_the_rows_kernels_bits_on_every_path() {
        // 150 inputs take two passes of the lanes kernel; 37 and 50 outputs leave blocks of
        // 1 and 2 beside the blocks of 6; 23 and 40 rows end inside a vector of 16.
        let model = Ensemble::random(140, 5, 2, true, &[37, 150, 50], 2, 9);
        let in_dim = 145;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for rows in [23, 40, 64] {
            let stride = 64;
            let x: Vec<f32> = (0..rows * in_dim)
                .map(|_| rng.random_range(-3.0..3.0))
                .collect();
            let mut x_t = vec![0.0f32; in_dim * stride];
            for r in 0..rows {
                for k in 0..in_dim {
                    x_t[k * stride + r] = x[r * in_dim + k];
                }
            }
            for member in 0..2 {
                let packed = PackedMember::pack(&model.members[member]);
                let lanes = LanesMember::pack(&packed);
                let mut buffers = Buffers::default();
                let rows_out =
                    forward(KernelPath::Scalar, &packed, &x, in_dim, rows, &mut buffers).to_vec();
                let outputs = packed.layers.last().unwrap().outputs;
                for path in KernelPath::supported_paths() {
                    let mut buffers = Buffers::default();
                    let out = forward_lanes(path, &lanes, &x_t, stride, rows, &mut buffers);
                    for r in 0..rows {
                        for o in 0..outputs {
                            let (a, b) = (
                                rows_out[r * packed.output_stride() + o],
                                out[o * stride + r],
                            );
                            assert_eq!(
                                a.to_bits(),
                                b.to_bits(),
                                "{}: {rows} rows, row {r} output {o}: {a} vs {b}",
                                path.name()
                            );
                        }
                    }
                }
            }
        }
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
