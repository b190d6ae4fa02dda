//! The planner's hot loop: the ensemble's forward for many rows at once, on the `gemm` crate
//! (runtime AVX-512 / AVX2 / scalar dispatch) with the bias folded into the product (the
//! destination starts as the bias) and SiLU applied in the same pass over the output.
//! Single-threaded, so results do not depend on the thread count.

use super::model::Ensemble;

/// Working buffers, reused across calls.
#[derive(Debug, Default, Clone)]
pub struct Scratch {
    a: Vec<f32>,
    b: Vec<f32>,
}

/// `dst (rows × n) = bias + x (rows × k) · w (k × n)`, row-major.
fn affine(x: &[f32], rows: usize, k: usize, w: &[f32], bias: &[f32], n: usize, dst: &mut Vec<f32>) {
    dst.clear();
    for _ in 0..rows {
        dst.extend_from_slice(bias);
    }
    if rows == 0 {
        return;
    }
    assert!(x.len() >= rows * k && w.len() == k * n && dst.len() == rows * n);
    // SAFETY: the slices hold rows×k, k×n and rows×n values, with the strides given (row-major).
    unsafe {
        gemm::gemm(
            rows,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            true,
            x.as_ptr(),
            1,
            k as isize,
            w.as_ptr(),
            1,
            n as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// Member `member`'s raw output (rows × 2·state_dim: mean, raw log-variance; normalized units)
/// for normalized inputs `x` (rows × input_dim).
pub fn forward<'s>(
    model: &Ensemble,
    member: usize,
    x: &[f32],
    rows: usize,
    scratch: &'s mut Scratch,
) -> &'s [f32] {
    let layers = &model.members[member].layers;
    let Scratch { a, b } = scratch;
    for (i, l) in layers.iter().enumerate() {
        if i == 0 {
            affine(x, rows, l.inputs, &l.weights, &l.bias, l.outputs, a);
        } else {
            affine(a, rows, l.inputs, &l.weights, &l.bias, l.outputs, b);
            std::mem::swap(a, b);
        }
        if i + 1 < layers.len() {
            super::fastmath::silu_in_place(a);
        }
    }
    &a[..]
}

/// Floating-point operations of one member's forward per row (multiply-adds count two).
pub fn flops_per_row(model: &Ensemble) -> f64 {
    model.members[0]
        .layers
        .iter()
        .map(|l| 2.0 * (l.inputs * l.outputs) as f64)
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pets::model::dfdx_forward;
    use rand::{Rng, SeedableRng};

    fn random_model(s: usize, a: usize, hidden: &[usize], seed: u64) -> Ensemble {
        Ensemble::random(s, a, 3, true, hidden, 2, seed)
    }

    #[test]
    fn fast_forward_matches_dfdx_within_1e_5() {
        let model = random_model(45, 12, &[200, 200, 200, 200], 3);
        let rows = 64;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let x: Vec<f32> = (0..rows * 57)
            .map(|_| rng.random_range(-2.0..2.0))
            .collect();
        let mut scratch = Scratch::default();
        for member in 0..2 {
            let fast = forward(&model, member, &x, rows, &mut scratch).to_vec();
            let reference = dfdx_forward(&model, member, &x, rows);
            assert_eq!(fast.len(), reference.len());
            let scale = reference
                .iter()
                .map(|v| v.abs())
                .fold(0.0f32, f32::max)
                .max(1e-6);
            let worst = fast
                .iter()
                .zip(&reference)
                .map(|(f, r)| (f - r).abs() / scale)
                .fold(0.0f32, f32::max);
            assert!(worst <= 1e-5, "relative error {worst}");
        }
    }

    #[test]
    fn fast_forward_is_deterministic() {
        let model = random_model(9, 4, &[32, 32], 1);
        let x: Vec<f32> = (0..10 * 13).map(|i| (i as f32 * 0.37).sin()).collect();
        let mut s1 = Scratch::default();
        let mut s2 = Scratch::default();
        let a = forward(&model, 1, &x, 10, &mut s1).to_vec();
        let b = forward(&model, 1, &x, 10, &mut s2).to_vec();
        assert_eq!(
            a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            b.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
    }
}
