//! Branch-free `exp`, `ln`, sine, cosine, `atan2` and `acos` for f32 (Cephes' polynomials),
//! written so that loops over slices or lanes vectorize: SiLU per hidden unit, the particle's
//! spread per predicted value, Box–Muller's normals, and the formation law and reward of the
//! imagined team were most of a planning step when they called the scalar maths library value by
//! value. Pure IEEE f32 arithmetic with selects for branches, so the results are the same bits on
//! every platform and vector width. Errors below 1e-6 over the ranges used (tested against
//! `libm`).

// The coefficients are written as Cephes publishes them; each rounds to the f32 it names.
#![allow(clippy::excessive_precision)]

pub(crate) const LOG2E: f32 = std::f32::consts::LOG2_E;
// ln 2 split in two, so that n·ln 2 is subtracted without rounding error.
pub(crate) const LN2_HI: f32 = 0.693_359_375;
pub(crate) const LN2_LO: f32 = -2.121_944_4e-4;
/// Cephes' expf polynomial, highest power first.
pub(crate) const EXP_POLY: [f32; 6] = [
    1.987_569_1e-4,
    1.398_199_9e-3,
    8.333_452e-3,
    4.166_579_6e-2,
    1.666_666_5e-1,
    5.000_000_1e-1,
];

/// e^x, x clamped to [-87, 88] (the normal range of f32) the way `max`/`min` instructions do it
/// (a NaN becomes −87), so that the planner kernel's vector copies of it
/// (`kernel::x86::silu16`/`silu8`) give the same bits.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    let x = if x > -87.0 { x } else { -87.0 };
    let x = if x < 88.0 { x } else { 88.0 };
    let y = x * LOG2E + 0.5;
    // floor(y) for |y| < 2²³ without calling floorf. y is finite and within ±128 (x is
    // clamped above, a NaN included), so the plain conversion is exact; `as i32`'s saturating
    // one gives the same value but kept loops over lanes from vectorizing (scalar `vcvttss2si`).
    // SAFETY: y is finite and far inside i32's range.
    let t: i32 = unsafe { y.to_int_unchecked() };
    let n = t - i32::from((t as f32) > y);
    let nf = n as f32;
    let r = x - nf * LN2_HI - nf * LN2_LO;
    let z = r * r;
    let mut p = EXP_POLY[0];
    for c in &EXP_POLY[1..] {
        p = p * r + c;
    }
    let p = p * z + r + 1.0;
    p * f32::from_bits(((n + 127) as u32) << 23)
}

/// SiLU, `z / (1 + e^−z)`, one IEEE division.
#[inline(always)]
pub fn silu(z: f32) -> f32 {
    z / (1.0 + exp(-z))
}

/// The last four of Cephes' expf coefficients: [`silu_fma`]'s shorter polynomial (SiLU within
/// 3.3·10⁻⁶ of the exact value, relative, for |z| ≤ 20).
pub(crate) const EXP_POLY_SHORT: [f32; 4] =
    [8.333_452e-3, 4.166_579_6e-2, 1.666_666_5e-1, 5.000_000_1e-1];

/// SiLU for planner version 5: `z / (1 + e^−z)` with e^−z from [`EXP_POLY_SHORT`] and fused
/// multiply-adds (`mul_add`: the one rounding a vector FMA makes, so the same bits as
/// `simd::silu8_fma`/`silu16_fma`). The range reduction works on z itself (no negation), and
/// the division stays IEEE (it runs beside the FMA pipes; what costs is the polynomial and the
/// reduction: 17 operations per vector instead of 28).
#[inline(always)]
pub fn silu_fma(z: f32) -> f32 {
    // z clamped to [−88, 87] the way `max`/`min` instructions do it (a NaN becomes −88).
    let zc = if z > -88.0 { z } else { -88.0 };
    let zc = if zc < 87.0 { zc } else { 87.0 };
    let y = zc.mul_add(-LOG2E, 0.5);
    // floor(y), as in `exp` (y is finite and within ±128).
    // SAFETY: y is finite and far inside i32's range.
    let t: i32 = unsafe { y.to_int_unchecked() };
    let n = t - i32::from((t as f32) > y);
    let nf = n as f32;
    let r = (-nf).mul_add(LN2_HI, -zc);
    let r = (-nf).mul_add(LN2_LO, r);
    let rr = r * r;
    let mut p = EXP_POLY_SHORT[0];
    for c in &EXP_POLY_SHORT[1..] {
        p = p.mul_add(r, *c);
    }
    let q = p.mul_add(rr, r) + 1.0;
    let e = q * f32::from_bits(((n + 127) as u32) << 23);
    z / (1.0 + e)
}

/// ln x for finite normal x > 0.
#[inline(always)]
pub fn ln(x: f32) -> f32 {
    let bits = x.to_bits();
    // x = m · 2^e with m in [0.5, 1), then m folded into [√½, √2) − 1.
    let e = ((bits >> 23) & 0xff) as i32 - 126;
    let m = f32::from_bits((bits & 0x007f_ffff) | 0x3f00_0000);
    let small = m < std::f32::consts::FRAC_1_SQRT_2;
    let ef = (e - i32::from(small)) as f32;
    let m = if small { m + m - 1.0 } else { m - 1.0 };
    let z = m * m;
    let mut y = ((((((((7.037_683_6e-2 * m - 1.151_461e-1) * m + 1.167_699_9e-1) * m
        - 1.242_014_1e-1)
        * m
        + 1.424_932_3e-1)
        * m
        - 1.666_805_8e-1)
        * m
        + 2.000_071_4e-1)
        * m
        - 2.499_999_4e-1)
        * m
        + 3.333_333_1e-1)
        * m
        * z;
    y += LN2_LO * ef;
    y -= 0.5 * z;
    m + y + LN2_HI * ef
}

/// The PETS soft bound of the log-variance, turned into the standard deviation of each
/// predicted value: `lv = hi − softplus(hi − raw)`, then `lo + softplus(lv − lo)`, and
/// `σ = exp(½ · lv)`. With `L = eˡᵒ` and `H = eʰⁱ` that is exactly
/// `σ = √(L + 1 / (1/H + e^−raw))`: one exp per value instead of three exps and two logs
/// (they were most of the work around the network in a planning step).
#[derive(Debug, Clone, PartialEq)]
pub struct LogVarBound {
    /// `eˡᵒ` per value.
    low: Vec<f32>,
    /// `e^−hi` per value.
    high_inv: Vec<f32>,
}

impl LogVarBound {
    /// The bound of `lo` and `hi` (log-variances, per value).
    pub fn new(lo: &[f32], hi: &[f32]) -> LogVarBound {
        LogVarBound {
            low: lo.iter().map(|l| libm::expf(*l)).collect(),
            high_inv: hi.iter().map(|h| libm::expf(-h)).collect(),
        }
    }

    /// `eˡᵒ` and `e^−hi` of value `j` (what [`sigma`] takes beside the raw output).
    #[inline(always)]
    pub fn of(&self, j: usize) -> (f32, f32) {
        (self.low[j], self.high_inv[j])
    }
}

/// σ of one raw log-variance under a bound of `low = eˡᵒ`, `high_inv = e^−hi`:
/// `√(low + 1 / (high_inv + e^−raw))`. `e^−raw` is cut at `e^80`: beyond it the division's
/// result falls below f32's normal range, and subnormal results cost a microcode assist per
/// lane on Intel cores (a random 4 × 200 model's rollouts drove 15 % of the planner's tile
/// there). The cut gives the same bits wherever `low > 10⁻²⁷` (the quotient is then below half
/// an ulp of `low` either way; a learned `lo` is above −62) and a NaN raw gives what it gave.
#[inline(always)]
pub fn sigma(low: f32, high_inv: f32, raw: f32) -> f32 {
    let x = -raw;
    let x = if x > -87.0 { x } else { -87.0 };
    let x = if x < 80.0 { x } else { 80.0 };
    (low + 1.0 / (high_inv + exp(x))).sqrt()
}

/// 4/π and π/4 split in three (Cephes' DP1..3), for the reduction of sine and cosine.
const FOUR_OVER_PI: f32 = 1.273_239_5;
const PI4_A: f32 = 0.785_156_25;
const PI4_B: f32 = 2.418_756_5e-4;
const PI4_C: f32 = 3.774_895e-8;

/// `q as i32` for q ≥ 0 (or NaN), written out: Rust's saturating conversion kept loops over
/// lanes scalar (`vcvttss2si`). The same value for every such input: in range it truncates,
/// NaN gives 0, beyond i32 it saturates.
#[inline(always)]
fn truncate_non_negative(q: f32) -> i32 {
    let in_range = q < 2_147_483_648.0;
    // SAFETY: what is converted is finite, ≥ 0 and below 2³¹ (at most 2³¹ − 128).
    let truncated: i32 = unsafe { (if in_range { q } else { 0.0 }).to_int_unchecked() };
    let beyond = if q.is_nan() { 0 } else { i32::MAX };
    if in_range {
        truncated
    } else {
        beyond
    }
}

/// (sin x, cos x) for |x| below about 8,000 (Cephes' sinf/cosf, the quadrant chosen by selects
/// instead of branches, so that a loop over lanes vectorizes).
#[inline(always)]
pub fn sin_cos(x: f32) -> (f32, f32) {
    let ax = x.abs();
    let j = truncate_non_negative(ax * FOUR_OVER_PI);
    let j = j + (j & 1);
    let y = j as f32;
    let r = ((ax - y * PI4_A) - y * PI4_B) - y * PI4_C;
    let z = r * r;
    let ps = ((-1.951_529_6e-4 * z + 8.332_161e-3) * z - 1.666_665_5e-1) * z * r + r;
    let pc = ((2.443_315_7e-5 * z - 1.388_731_6e-3) * z + 4.166_664_6e-2) * z * z - 0.5 * z + 1.0;
    // j is even; j/2 mod 4 is the quadrant of |x|.
    let swap = j & 2 != 0;
    let (s, c) = if swap { (pc, ps) } else { (ps, pc) };
    let s = if j & 4 != 0 { -s } else { s };
    let c = if (j + 2) & 4 != 0 { -c } else { c };
    (if x < 0.0 { -s } else { s }, c)
}

/// atan2(y, x) in [−π, π] (Cephes' atanf on [0, 1] after folding the octant; 0 for (0, 0)).
#[inline(always)]
pub fn atan2(y: f32, x: f32) -> f32 {
    let (ax, ay) = (x.abs(), y.abs());
    let hi = if ax > ay { ax } else { ay };
    let lo = if ax > ay { ay } else { ax };
    let a = lo / if hi > 0.0 { hi } else { 1.0 };
    let big = a > 0.414_213_57;
    let t = if big { (a - 1.0) / (a + 1.0) } else { a };
    let z = t * t;
    let r =
        (((8.053_744_5e-2 * z - 1.387_768_6e-1) * z + 1.997_771_1e-1) * z - 3.333_295e-1) * z * t
            + t;
    let r = if big {
        r + std::f32::consts::FRAC_PI_4
    } else {
        r
    };
    let r = if ay > ax {
        std::f32::consts::FRAC_PI_2 - r
    } else {
        r
    };
    let r = if x < 0.0 { std::f32::consts::PI - r } else { r };
    if y < 0.0 {
        -r
    } else {
        r
    }
}

/// acos x for x in [−1, 1], as atan2(√(1 − x²), x).
#[inline(always)]
pub fn acos(x: f32) -> f32 {
    let s = (1.0 - x) * (1.0 + x);
    atan2(if s > 0.0 { s } else { 0.0 }.sqrt(), x)
}

/// An angle wrapped to [−π, π] by the nearest whole turn (round half to even with the 1.5·2²³
/// trick, valid for |a| below 2²² turns): no fmod, no branch.
#[inline(always)]
pub fn wrap_angle(a: f32) -> f32 {
    const ROUND: f32 = 12_582_912.0;
    let turns = (a * (1.0 / std::f32::consts::TAU) + ROUND) - ROUND;
    a - turns * std::f32::consts::TAU
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_written_out_truncation_is_rusts_saturating_one() {
        let mut values = vec![
            0.0,
            0.49,
            1.0,
            7.999,
            8192.5,
            1e9,
            2_147_483_520.0,
            2_147_483_648.0,
            3e9,
            f32::MAX,
            f32::INFINITY,
            f32::NAN,
        ];
        values.extend((0..1000).map(|i| (i as f32 * 0.731).powf(2.3)));
        for q in values {
            assert_eq!(truncate_non_negative(q), q as i32, "{q}");
        }
    }

    fn close(got: f32, want: f32, abs: f32) -> bool {
        ((got - want) / want.abs().max(1e-30)).abs() < 1e-6 || (got - want).abs() < abs
    }

    fn grid(lo: f32, hi: f32, n: usize) -> impl Iterator<Item = f32> {
        (0..=n).map(move |i| lo + (hi - lo) * i as f32 / n as f32)
    }

    #[test]
    fn exp_and_ln_match_libm() {
        for x in grid(-80.0, 80.0, 200_001) {
            assert!(close(exp(x), libm::expf(x), 0.0), "exp({x})");
            let y = libm::expf(x / 3.0);
            assert!(close(ln(y), libm::logf(y), 1e-7), "ln({y})");
        }
    }

    #[test]
    fn the_cut_spread_is_the_uncut_one_where_low_is_not_tiny() {
        let uncut = |low: f32, high_inv: f32, raw: f32| (low + 1.0 / (high_inv + exp(-raw))).sqrt();
        for low in [-60.0f32, -20.0, -10.0, 0.0].map(libm::expf) {
            for raw in grid(-120.0, 120.0, 48_001).chain([f32::NAN, f32::INFINITY, -f32::INFINITY])
            {
                let high_inv = libm::expf(-0.5);
                let (a, b) = (sigma(low, high_inv, raw), uncut(low, high_inv, raw));
                assert!(
                    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()),
                    "low {low}, raw {raw}: {a} vs {b}"
                );
            }
        }
    }

    /// Planner version 5's SiLU: within 4·10⁻⁶ of the exact value where it is not tiny, within
    /// 10⁻⁹ absolute where it is, 0 at 0, z for large z, NaN for NaN, and the same bits as
    /// the vector copies on every path this CPU runs.
    #[test]
    fn the_fma_silu_is_close_to_the_exact_one_on_every_path() {
        let xs: Vec<f32> = grid(-100.0, 100.0, 400_001).collect();
        for &x in &xs {
            let (got, want) = (silu_fma(x), (x as f64 / (1.0 + (-(x as f64)).exp())) as f32);
            let err = (got - want).abs();
            assert!(
                err <= 4e-6 * want.abs() || err <= 1e-9,
                "silu_fma({x}) = {got}, exact {want}"
            );
        }
        assert_eq!(silu_fma(0.0), 0.0);
        assert_eq!(silu_fma(200.0), 200.0);
        assert!(silu_fma(-200.0).abs() < 1e-30);
        assert!(silu_fma(f32::NAN).is_nan());
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::x86_64::*;
            let specials = [
                f32::INFINITY,
                f32::NEG_INFINITY,
                f32::MAX,
                f32::MIN,
                1e-40,
                -1e-40,
            ];
            let all: Vec<f32> = xs.iter().copied().chain(specials).collect();
            let scalar: Vec<u32> = all.iter().map(|x| silu_fma(*x).to_bits()).collect();
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                for (chunk, want) in all.chunks_exact(8).zip(scalar.chunks_exact(8)) {
                    let mut out = [0.0f32; 8];
                    // SAFETY: the CPU runs AVX2 and FMA (checked above).
                    unsafe {
                        let v = crate::nn::simd::silu8_fma(_mm256_loadu_ps(chunk.as_ptr()));
                        _mm256_storeu_ps(out.as_mut_ptr(), v);
                    }
                    for ((x, o), w) in chunk.iter().zip(out).zip(want) {
                        assert!(
                            o.to_bits() == *w || (o.is_nan() && f32::from_bits(*w).is_nan()),
                            "avx2 silu_fma({x})"
                        );
                    }
                }
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                for (chunk, want) in all.chunks_exact(16).zip(scalar.chunks_exact(16)) {
                    let mut out = [0.0f32; 16];
                    // SAFETY: the CPU runs AVX-512F (checked above).
                    unsafe {
                        let v = crate::nn::simd::silu16_fma(_mm512_loadu_ps(chunk.as_ptr()));
                        _mm512_storeu_ps(out.as_mut_ptr(), v);
                    }
                    for ((x, o), w) in chunk.iter().zip(out).zip(want) {
                        assert!(
                            o.to_bits() == *w || (o.is_nan() && f32::from_bits(*w).is_nan()),
                            "avx-512 silu_fma({x})"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn spread_and_silu_match_libm() {
        let softplus_libm = |x: f32| {
            if x > 20.0 {
                x
            } else {
                libm::log1pf(libm::expf(x))
            }
        };
        let raw: Vec<f32> = grid(-30.0, 30.0, 100_001).collect();
        let (lo, hi) = (vec![-10.0f32; raw.len()], vec![0.5f32; raw.len()]);
        let bound = LogVarBound::new(&lo, &hi);
        let got: Vec<f32> = raw
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let (low, high_inv) = bound.of(i);
                sigma(low, high_inv, *r)
            })
            .collect();
        for (i, r) in raw.iter().enumerate() {
            let lv = hi[i] - softplus_libm(hi[i] - r);
            let want = libm::expf(0.5 * (lo[i] + softplus_libm(lv - lo[i])));
            assert!(
                close(got[i], want, 1e-7),
                "spread({r}): {} vs {want}",
                got[i]
            );
        }
        for x in &raw {
            assert!(
                close(silu(*x), x / (1.0 + libm::expf(-x)), 1e-12),
                "silu({x})"
            );
        }
    }

    #[test]
    fn trigonometry_matches_libm() {
        for x in grid(-20.0, 20.0, 400_001) {
            let (s, c) = sin_cos(x);
            assert!((s - libm::sinf(x)).abs() < 2e-7, "sin({x}): {s}");
            assert!((c - libm::cosf(x)).abs() < 2e-7, "cos({x}): {c}");
            let w = wrap_angle(x);
            assert!(w.abs() <= std::f32::consts::PI + 1e-6, "wrap({x}) = {w}");
            assert!(
                (libm::sinf(w) - libm::sinf(x)).abs() < 1e-5,
                "wrap({x}) = {w}"
            );
        }
        for y in grid(-3.0, 3.0, 301) {
            for x in grid(-3.0, 3.0, 301) {
                let got = atan2(y, x);
                let want = libm::atan2f(y, x);
                assert!(
                    (got - want).abs() < 1e-6,
                    "atan2({y}, {x}): {got} vs {want}"
                );
            }
        }
        assert_eq!(atan2(0.0, 0.0), 0.0);
        for x in grid(-1.0, 1.0, 200_001) {
            let (got, want) = (acos(x), libm::acosf(x));
            // Near ±1 acos is steep; its input there carries rounding of its own.
            assert!(
                (got - want).abs() < 1e-3 * (1.0 - x.abs()).sqrt() + 3e-7,
                "acos({x})"
            );
        }
    }
}
