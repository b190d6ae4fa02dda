//! The lanes kernel's AVX-512 and AVX2 code ([`super::gemm_lanes`]).

use super::{input_passes, LanesLayer, LANE_OUTPUTS};
use std::arch::x86_64::*;

/// A block of the lanes kernel for one vector width: `NO` outputs from `o0` × `RV` vectors
/// of `$w` rows from `r0`, inputs `k0..k1`. The sums start from the bias (first pass) or the
/// partial sums in `y_t`, and SiLU is applied after the last pass.
macro_rules! lanes_block {
    ($name:ident, $feature:literal, $w:literal, $zero:ident, $set1:ident, $load:ident,
     $fmadd:ident, $store:ident, $silu:path, $silu_fma:path) => {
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
                    let v = match (silu, l.fma_silu) {
                        (false, _) => *v,
                        (true, false) => $silu(*v),
                        (true, true) => $silu_fma(*v),
                    };
                    $store(y_t.add((o0 + j) * stride + r0 + $w * i), v);
                }
            }
        }
    };
}

crate::nn::simd::for_both_widths!(lanes_block, lanes_block512, lanes_block256);

/// `$block::<$rv, NO>` over a layer: for each pass over the inputs, its outputs in blocks
/// of `LANE_OUTPUTS`, then the rest in one block (so that its chains still fill the pipes).
macro_rules! lanes_layer {
    // One pass; whether it is the first is a constant of the block, so that its
    // accumulators stay in registers (with a run-time choice LLVM kept the 4 × 6 block's in
    // memory, a store after every FMA: half the speed).
    (@pass $block:ident, $rv:literal, $first:literal, $l:expr, $pass:expr, $x:expr, $s:expr, $y:expr, $r0:expr) => {{
        let mut o0 = 0;
        while o0 + LANE_OUTPUTS <= $l.outputs {
            $block::<$rv, { LANE_OUTPUTS }, $first>($l, $pass, $x, $s, $y, o0, $r0);
            o0 += LANE_OUTPUTS;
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
        for pass in input_passes($l.inputs) {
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
pub unsafe fn lanes_avx2(l: &LanesLayer, x_t: &[f32], stride: usize, rows: usize, y_t: &mut [f32]) {
    let (x, y) = (x_t.as_ptr(), y_t.as_mut_ptr());
    for r0 in (0..rows).step_by(16) {
        lanes_layer!(lanes_block256, 2, l, x, stride, y, r0);
    }
}
