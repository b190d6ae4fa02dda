//! The planner's network in bf16 on AMX (`--precision bf16`): weights and activations rounded
//! to bfloat16 (round to nearest even), products summed in f32 by the tile unit
//! (`tdpbf16ps`), bias and SiLU in f32. On the Xeon this was written on, one thread's tile unit
//! ran ≈ 2,400 GFLOP/s of bf16 products against ≈ 190 for f32 FMA, where AVX512_BF16's
//! `vdpbf16ps` ran at half the f32 rate (`docs/experiments.md`): AMX is the only bf16 path here
//! that is faster than f32.
//!
//! The tile unit's rounding is its own (it matches neither order of two f32 FMAs per pair), so a
//! bf16 plan is re-made bit for bit only on a CPU with AMX: every row's sums depend on that row
//! alone and one fixed order of the 32-wide input chunks, never on the rows beside it, the tile
//! or the thread. Where AMX is missing a bf16 planner is refused with that reason.
//!
//! Layout: inputs padded to multiples of 32 (a tile row is 32 bf16), outputs to multiples of 32
//! (two tiles of 16 columns), rows to multiples of 32 (two tiles of 16 rows): every block is
//! 2 × 2 result tiles, two row tiles and two weight tiles, the eight tile registers.

use super::mlp::Member;

/// Rows, inputs and outputs are padded to multiples of this.
const PAD: usize = 32;

/// bf16 bits of `x`, rounded to nearest even (a NaN stays a NaN).
#[inline(always)]
pub fn to_bf16(x: f32) -> u16 {
    let b = x.to_bits();
    if x.is_nan() {
        return ((b >> 16) | 0x40) as u16;
    }
    ((b + 0x7fff + ((b >> 16) & 1)) >> 16) as u16
}

/// The f32 value of bf16 bits.
#[inline(always)]
pub fn from_bf16(x: u16) -> f32 {
    f32::from_bits((x as u32) << 16)
}

/// Whether this CPU and OS run the AMX bf16 path (checked once: the CPU reports AMX-TILE and
/// AMX-BF16, and Linux grants this process the tile data state).
pub fn available() -> bool {
    static AVAILABLE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *AVAILABLE.get_or_init(detect)
}

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
fn detect() -> bool {
    // `unsafe` for the MSRV (1.89), where cpuid was not yet a safe function.
    #[allow(unused_unsafe)]
    // SAFETY: cpuid is present on every x86-64 CPU.
    let max = unsafe { std::arch::x86_64::__cpuid(0) }.eax;
    if max < 7 {
        return false;
    }
    #[allow(unused_unsafe)]
    // SAFETY: leaf 7 exists (max ≥ 7).
    let edx = unsafe { std::arch::x86_64::__cpuid_count(7, 0) }.edx;
    let (bf16, tile) = (edx & (1 << 22) != 0, edx & (1 << 24) != 0);
    if !(bf16 && tile && std::arch::is_x86_feature_detected!("avx512f")) {
        return false;
    }
    const ARCH_REQ_XCOMP_PERM: libc::c_long = 0x1023;
    const XFEATURE_XTILEDATA: libc::c_long = 18;
    // SAFETY: arch_prctl with this request only asks the kernel for a permission.
    let granted = unsafe {
        libc::syscall(
            libc::SYS_arch_prctl,
            ARCH_REQ_XCOMP_PERM,
            XFEATURE_XTILEDATA,
        )
    };
    granted == 0
}

#[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
fn detect() -> bool {
    false
}

/// One layer, packed for the tile unit.
#[derive(Debug, Clone)]
pub struct Bf16Layer {
    /// Real inputs and outputs.
    pub inputs: usize,
    /// Real outputs.
    pub outputs: usize,
    /// Inputs padded to [`PAD`].
    pub k_pad: usize,
    /// Outputs padded to [`PAD`]: the row stride of the layer's result.
    pub n_pad: usize,
    /// Weight tiles: for each 16-column block and each 32-input chunk, 16 rows of 16 column
    /// pairs (input 2p and 2p + 1 of the chunk side by side, the tile unit's layout).
    tiles: Vec<u16>,
    /// Biases, `n_pad`, zero in the padding.
    bias: Vec<f32>,
    /// SiLU after the sum (hidden layers).
    silu: bool,
}

/// One ensemble member, packed for the tile unit.
#[derive(Debug, Clone)]
pub struct Bf16Member {
    /// Layers, input first.
    pub layers: Vec<Bf16Layer>,
}

impl Bf16Member {
    /// Packs a member: its weights rounded to bf16 (hidden layers SiLU, the last linear).
    pub fn pack(member: &Member) -> Bf16Member {
        let last = member.layers.len().saturating_sub(1);
        let layers = member
            .layers
            .iter()
            .enumerate()
            .map(|(i, l)| {
                let k_pad = l.inputs.div_ceil(PAD) * PAD;
                let n_pad = l.outputs.div_ceil(PAD) * PAD;
                let (blocks, chunks) = (n_pad / 16, k_pad / 32);
                let mut tiles = vec![0u16; blocks * chunks * 512];
                for nb in 0..blocks {
                    for kc in 0..chunks {
                        let tile = &mut tiles[(nb * chunks + kc) * 512..][..512];
                        for p in 0..16 {
                            for n in 0..16 {
                                for e in 0..2 {
                                    let (k, col) = (kc * 32 + 2 * p + e, nb * 16 + n);
                                    if k < l.inputs && col < l.outputs {
                                        tile[p * 32 + n * 2 + e] =
                                            to_bf16(l.weights[k * l.outputs + col]);
                                    }
                                }
                            }
                        }
                    }
                }
                let mut bias = vec![0.0f32; n_pad];
                bias[..l.outputs].copy_from_slice(&l.bias);
                Bf16Layer {
                    inputs: l.inputs,
                    outputs: l.outputs,
                    k_pad,
                    n_pad,
                    tiles,
                    bias,
                    silu: i < last,
                }
            })
            .collect();
        Bf16Member { layers }
    }

    /// Row stride of the output.
    pub fn output_stride(&self) -> usize {
        self.layers.last().map(|l| l.n_pad).unwrap_or(0)
    }
}

/// Working buffers of [`forward`].
#[derive(Debug, Default, Clone)]
pub struct Bf16Buffers {
    /// The layer's input in bf16, `rows × k_pad`.
    act: Vec<u16>,
    /// The layer's sums in f32, `rows × n_pad`.
    acc: Vec<f32>,
}

/// The member's output for `rows` rows of `x` (row stride `x_stride`): `rows × output_stride()`
/// values, of which the first `outputs` of each row are real. Panics where AMX is not
/// [`available`] (a planner checks that first).
pub fn forward<'b>(
    member: &Bf16Member,
    x: &[f32],
    x_stride: usize,
    rows: usize,
    buffers: &'b mut Bf16Buffers,
) -> &'b [f32] {
    assert!(available(), "the bf16 path needs AMX");
    let Some(first) = member.layers.first() else {
        return &[];
    };
    assert!(rows == 0 || x.len() >= (rows - 1) * x_stride + first.inputs);
    #[cfg(target_arch = "x86_64")]
    // SAFETY: AMX and AVX-512F are present (checked above); the sizes are checked in the
    // function.
    unsafe {
        x86::forward(member, x, x_stride, rows, buffers)
    };
    &buffers.acc[..rows * member.output_stride()]
}

/// Runs `iters` rounds of four tile products on tiles held in registers (the bench's bf16 peak,
/// like its FMA loop); returns the floating-point operations done (a multiply-add counts two).
/// Panics where AMX is not [`available`].
pub fn peak_loop(iters: u64) -> f64 {
    assert!(available(), "the bf16 peak needs AMX");
    #[cfg(target_arch = "x86_64")]
    // SAFETY: AMX is present (checked above); the loop only touches tile registers and the
    // two zeroed source buffers.
    unsafe {
        x86::peak_loop(iters)
    };
    iters as f64 * 4.0 * (16 * 16 * 32 * 2) as f64
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::*;
    use std::arch::asm;

    /// The tile configuration: palette 1, eight tiles of 16 rows × 64 bytes.
    #[repr(C, align(64))]
    struct TileConfig {
        palette: u8,
        start_row: u8,
        reserved: [u8; 14],
        colsb: [u16; 16],
        rows: [u8; 16],
    }

    const CONFIG: TileConfig = TileConfig {
        palette: 1,
        start_row: 0,
        reserved: [0; 14],
        colsb: [64, 64, 64, 64, 64, 64, 64, 64, 0, 0, 0, 0, 0, 0, 0, 0],
        rows: [16, 16, 16, 16, 16, 16, 16, 16, 0, 0, 0, 0, 0, 0, 0, 0],
    };

    pub unsafe fn peak_loop(iters: u64) {
        let src = [0u16; 16 * 32];
        asm!("ldtilecfg [{}]", in(reg) &CONFIG, options(nostack, readonly));
        asm!(
            "tilezero tmm0",
            "tilezero tmm1",
            "tilezero tmm2",
            "tilezero tmm3",
            "tileloadd tmm4, [{a} + {s}]",
            "tileloadd tmm5, [{a} + {s}]",
            "tileloadd tmm6, [{a} + {s}]",
            "tileloadd tmm7, [{a} + {s}]",
            "2:",
            "tdpbf16ps tmm0, tmm4, tmm6",
            "tdpbf16ps tmm1, tmm4, tmm7",
            "tdpbf16ps tmm2, tmm5, tmm6",
            "tdpbf16ps tmm3, tmm5, tmm7",
            "dec {n}",
            "jnz 2b",
            "tilerelease",
            a = in(reg) src.as_ptr(),
            s = in(reg) 64usize,
            n = inout(reg) iters.max(1) => _,
            options(nostack, readonly)
        );
    }

    #[target_feature(enable = "avx512f")]
    pub unsafe fn forward(
        member: &Bf16Member,
        x: &[f32],
        x_stride: usize,
        rows: usize,
        buffers: &mut Bf16Buffers,
    ) {
        let padded_rows = rows.div_ceil(PAD) * PAD;
        let Bf16Buffers { act, acc } = buffers;
        // The input rows in bf16; the padding rows and columns are zeros.
        let first = &member.layers[0];
        act.clear();
        act.resize(padded_rows * first.k_pad, 0);
        for r in 0..rows {
            let src = &x[r * x_stride..r * x_stride + first.inputs];
            for (d, v) in act[r * first.k_pad..].iter_mut().zip(src) {
                *d = to_bf16(*v);
            }
        }
        asm!("ldtilecfg [{}]", in(reg) &CONFIG, options(nostack, readonly));
        for (i, l) in member.layers.iter().enumerate() {
            // Every value of the sums is written by the tiles.
            if acc.len() < padded_rows * l.n_pad {
                acc.resize(padded_rows * l.n_pad, 0.0);
            }
            layer(l, act, padded_rows, acc);
            match member.layers.get(i + 1) {
                Some(next) => {
                    // Bias, SiLU and bf16 rounding into the next layer's input; its padding
                    // columns stay zero (they meet zero weights, and 0 · NaN would not be 0).
                    act.clear();
                    act.resize(padded_rows * next.k_pad, 0);
                    for r in 0..padded_rows {
                        epilogue(
                            acc.as_ptr().add(r * l.n_pad),
                            l.bias.as_ptr(),
                            act.as_mut_ptr().add(r * next.k_pad),
                            l.outputs,
                            l.silu,
                        );
                    }
                }
                None => {
                    for r in 0..padded_rows {
                        for (s, b) in acc[r * l.n_pad..(r + 1) * l.n_pad].iter_mut().zip(&l.bias) {
                            *s += b;
                        }
                    }
                }
            }
        }
        asm!("tilerelease", options(nostack, nomem));
    }

    /// `out[j] = bf16(act(sums[j] + bias[j]))` for j < n, 16 at a time. SiLU here is computed
    /// for bf16 (its result is rounded to 8 significant bits next): e^−z from Cephes'
    /// polynomial with fused multiply-adds and `vscalefps`, and 1/(1 + e^−z) from `vrcp14ps`
    /// (relative error < 2⁻¹⁴): the f32 kernel's exact division made this epilogue most of a
    /// bf16 layer.
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vl")]
    unsafe fn epilogue(sums: *const f32, bias: *const f32, out: *mut u16, n: usize, silu: bool) {
        use crate::nn::fastmath::{EXP_POLY, LN2_HI, LN2_LO, LOG2E};
        use std::arch::x86_64::*;
        for c in (0..n).step_by(16) {
            let m: __mmask16 = if n - c >= 16 {
                0xffff
            } else {
                (1u16 << (n - c)) - 1
            };
            let z = _mm512_add_ps(
                _mm512_maskz_loadu_ps(m, sums.add(c)),
                _mm512_maskz_loadu_ps(m, bias.add(c)),
            );
            let v = if silu {
                // −z clamped to [−87, 30]: below z = −30 SiLU is below 10⁻¹¹ in magnitude either
                // way, and a larger e^−z would make subnormal products (slow microcode assists).
                let x = _mm512_min_ps(
                    _mm512_max_ps(_mm512_sub_ps(_mm512_setzero_ps(), z), _mm512_set1_ps(-87.0)),
                    _mm512_set1_ps(30.0),
                );
                let k = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(
                    _mm512_mul_ps(x, _mm512_set1_ps(LOG2E)),
                );
                let r = _mm512_fnmadd_ps(k, _mm512_set1_ps(LN2_HI), x);
                let r = _mm512_fnmadd_ps(k, _mm512_set1_ps(LN2_LO), r);
                let mut p = _mm512_set1_ps(EXP_POLY[0]);
                for coefficient in &EXP_POLY[1..] {
                    p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(*coefficient));
                }
                let p = _mm512_fmadd_ps(
                    p,
                    _mm512_mul_ps(r, r),
                    _mm512_add_ps(r, _mm512_set1_ps(1.0)),
                );
                let e = _mm512_scalef_ps(p, k);
                _mm512_mul_ps(z, _mm512_rcp14_ps(_mm512_add_ps(_mm512_set1_ps(1.0), e)))
            } else {
                z
            };
            // Round to nearest even on the bits; a NaN stays a quiet NaN.
            let bits = _mm512_castps_si512(v);
            let odd = _mm512_and_si512(_mm512_srli_epi32::<16>(bits), _mm512_set1_epi32(1));
            let rounded = _mm512_srli_epi32::<16>(_mm512_add_epi32(
                _mm512_add_epi32(bits, _mm512_set1_epi32(0x7fff)),
                odd,
            ));
            let nan = _mm512_cmp_ps_mask::<_CMP_UNORD_Q>(v, v);
            let rounded = _mm512_mask_mov_epi32(rounded, nan, _mm512_set1_epi32(0x7fc0));
            _mm256_mask_storeu_epi16(out.add(c) as *mut i16, m, _mm512_cvtepi32_epi16(rounded));
        }
    }

    /// `acc (rows × n_pad) = act (rows × k_pad, bf16) · W`, in blocks of 32 rows × 32 columns.
    #[inline]
    unsafe fn layer(l: &Bf16Layer, act: &[u16], rows: usize, acc: &mut [f32]) {
        let chunks = l.k_pad / 32;
        let a_stride = l.k_pad * 2;
        let c_stride = l.n_pad * 4;
        for r0 in (0..rows).step_by(32) {
            let a0 = act.as_ptr().add(r0 * l.k_pad);
            let a1 = a0.add(16 * l.k_pad);
            for nb in (0..l.n_pad / 16).step_by(2) {
                asm!(
                    "tilezero tmm0",
                    "tilezero tmm1",
                    "tilezero tmm2",
                    "tilezero tmm3",
                    options(nostack, nomem)
                );
                let w0 = l.tiles.as_ptr().add(nb * chunks * 512);
                let w1 = w0.add(chunks * 512);
                for kc in 0..chunks {
                    asm!(
                        "tileloadd tmm4, [{a0} + {sa}]",
                        "tileloadd tmm5, [{a1} + {sa}]",
                        "tileloadd tmm6, [{w0} + {sw}]",
                        "tileloadd tmm7, [{w1} + {sw}]",
                        "tdpbf16ps tmm0, tmm4, tmm6",
                        "tdpbf16ps tmm1, tmm4, tmm7",
                        "tdpbf16ps tmm2, tmm5, tmm6",
                        "tdpbf16ps tmm3, tmm5, tmm7",
                        a0 = in(reg) a0.add(kc * 32),
                        a1 = in(reg) a1.add(kc * 32),
                        w0 = in(reg) w0.add(kc * 512),
                        w1 = in(reg) w1.add(kc * 512),
                        sa = in(reg) a_stride,
                        sw = in(reg) 64usize,
                        options(nostack, readonly)
                    );
                }
                let c0 = acc.as_mut_ptr().add(r0 * l.n_pad + nb * 16);
                let c1 = c0.add(16);
                let c2 = c0.add(16 * l.n_pad);
                let c3 = c2.add(16);
                asm!(
                    "tilestored [{c0} + {s}], tmm0",
                    "tilestored [{c1} + {s}], tmm1",
                    "tilestored [{c2} + {s}], tmm2",
                    "tilestored [{c3} + {s}], tmm3",
                    c0 = in(reg) c0,
                    c1 = in(reg) c1,
                    c2 = in(reg) c2,
                    c3 = in(reg) c3,
                    s = in(reg) c_stride,
                    options(nostack)
                );
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pets::model::Ensemble;

    #[test]
    fn bf16_rounds_to_nearest_even() {
        assert_eq!(to_bf16(1.0), 0x3f80);
        // 1 + 2⁻⁸ is halfway between 1 and 1 + 2⁻⁷: ties to the even one, 1.
        assert_eq!(to_bf16(1.0 + 1.0 / 256.0), 0x3f80);
        assert_eq!(to_bf16(1.0 + 3.0 / 256.0), 0x3f82);
        assert!(from_bf16(to_bf16(f32::NAN)).is_nan());
        for x in [0.1f32, -3.7, 1e-3, 250.0] {
            assert!((from_bf16(to_bf16(x)) - x).abs() <= x.abs() / 256.0);
        }
    }

    /// The bf16 forward against the f32 reference (dfdx), and the same bits for a row whatever
    /// rows share its call. Where the CPU has no AMX the path must say so.
    #[test]
    fn the_bf16_forward_follows_the_f32_one_where_amx_runs() {
        let model = Ensemble::random(45, 12, 3, true, &[64, 48], 2, 5);
        let member = Bf16Member::pack(&model.members[0]);
        let rows = 37;
        let x: Vec<f32> = (0..rows * 57)
            .map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0)
            .collect();
        if !available() {
            let caught = std::panic::catch_unwind(|| {
                forward(&member, &x, 57, rows, &mut Bf16Buffers::default()).to_vec()
            });
            assert!(caught.is_err(), "the bf16 path ran without AMX");
            return;
        }
        let mut buffers = Bf16Buffers::default();
        let got = forward(&member, &x, 57, rows, &mut buffers).to_vec();
        let want = crate::pets::trainer::dfdx_forward(&model, 0, &x, rows);
        let outputs = 90;
        let stride = member.output_stride();
        let scale = want.iter().map(|v| v.abs()).fold(0.0f32, f32::max);
        for r in 0..rows {
            for j in 0..outputs {
                let (g, w) = (got[r * stride + j], want[r * outputs + j]);
                assert!(
                    (g - w).abs() <= 0.03 * scale,
                    "row {r} output {j}: {g} vs {w}"
                );
            }
        }
        // Row 5 alone gives the same bits as row 5 among 37.
        let alone = forward(&member, &x[5 * 57..], 57, 1, &mut buffers).to_vec();
        assert_eq!(
            alone[..outputs]
                .iter()
                .map(|v| v.to_bits())
                .collect::<Vec<_>>(),
            got[5 * stride..5 * stride + outputs]
                .iter()
                .map(|v| v.to_bits())
                .collect::<Vec<_>>()
        );
    }
}
