//! The planner's kernel with the rows in lanes ([`forward_lanes`]): input `k` of row `r` at
//! `x_t[k · stride + r]`, vectorized along the rows, every output the same fused multiply-add
//! chain as the row-major kernel's ([`super::kernel::forward`]), so the same bits. A planner
//! tile's states are already in this layout, so it needs no transposition and no padding.

use super::fastmath::{silu, silu_fma};
use super::kernel::{Aligned, Buffers, KernelPath, PackedLayer, PackedMember};

#[cfg(target_arch = "x86_64")]
mod x86;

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
    /// SiLU by `fastmath::silu_fma` (planner version 5) instead of `fastmath::silu`.
    fma_silu: bool,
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
            fma_silu: false,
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

    /// The same member with its hidden layers' SiLU by `fastmath::silu_fma` (planner version
    /// 5), or by `fastmath::silu` (before).
    pub fn with_fma_silu(mut self, fma_silu: bool) -> LanesMember {
        for l in &mut self.layers {
            l.fma_silu = fma_silu;
        }
        self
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
    let len = stride * member.max_outputs();
    let out = buffers.chain(len, member.layers.len(), x_t, |i, input, output| {
        gemm_lanes(path, &member.layers[i], input, stride, rows, output);
    });
    let outputs = member.layers.last().map(|l| l.outputs).unwrap_or(0);
    &out[..outputs * stride]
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
                    y_t[o * stride + r] = match (l.silu, l.fma_silu) {
                        (false, _) => acc,
                        (true, false) => silu(acc),
                        (true, true) => silu_fma(acc),
                    };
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::kernel::forward;
    use crate::pets::model::Ensemble;
    use rand::{Rng, SeedableRng};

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
}
