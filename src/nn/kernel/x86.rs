//! The row-major kernel's AVX-512 and AVX2 code ([`super::gemm`]): one block function per
//! width from one macro, so the two widths cannot drift apart.

use super::{x_index, Gemm};
use std::arch::x86_64::*;

/// A block of the row-major kernel for one vector width: `MR` rows × `NV` vectors of `$w`
/// outputs, starting at row `x`/`y` and column `col`.
macro_rules! rows_block_fn {
    ($name:ident, $feature:literal, $w:literal, $zero:ident, $set1:ident, $load:ident,
     $fmadd:ident, $store:ident, $silu:path, $_silu_fma:path) => {
        #[inline]
        #[target_feature(enable = $feature)]
        unsafe fn $name<const MR: usize, const NV: usize, const XT: bool>(
            l: &Gemm,
            x: *const f32,
            x_stride: usize,
            y: *mut f32,
            col: usize,
        ) {
            let w = l.weights.as_ptr().add(col);
            let mut acc = [[$zero(); NV]; MR];
            for j in 0..NV {
                let b = $load(l.bias.as_ptr().add(col + $w * j));
                for row in acc.iter_mut() {
                    row[j] = b;
                }
            }
            for k in 0..l.inputs {
                let wk = w.add(k * l.padded);
                let mut wv = [$zero(); NV];
                for (j, v) in wv.iter_mut().enumerate() {
                    *v = $load(wk.add($w * j));
                }
                for (i, row) in acc.iter_mut().enumerate() {
                    let xv = $set1(*x.add(x_index::<XT>(i, k, x_stride)));
                    for j in 0..NV {
                        row[j] = $fmadd(xv, wv[j], row[j]);
                    }
                }
            }
            for (i, row) in acc.iter().enumerate() {
                for (j, v) in row.iter().enumerate() {
                    let v = if l.silu { $silu(*v) } else { *v };
                    $store(y.add(i * l.padded + col + $w * j), v);
                }
            }
        }
    };
}

crate::nn::simd::for_both_widths!(rows_block_fn, block512, block256);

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
            x.as_ptr().add(x_index::<XT>(r0, 0, x_stride)),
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
            x.as_ptr().add(x_index::<XT>(r0, 0, x_stride)),
            y.as_mut_ptr().add(r0 * l.padded),
        );
        for col in (0..l.padded).step_by(16) {
            rows_block!(block256, 2, XT, n, l, xp, x_stride, yp, col);
        }
    }
}
