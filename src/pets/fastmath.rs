//! Branch-free `exp`, `ln` and softplus for f32 (Cephes' polynomials) over whole slices, so the
//! loops vectorize: the soft bound of the log-variance (two softplus) and the particle's spread
//! (an exp) per predicted value, and SiLU per hidden unit, were most of a planning step when
//! they called the scalar maths library value by value. Pure IEEE f32 arithmetic, so the results
//! are the same on every platform. Relative error below 1e-6 over the ranges used (tested
//! against `libm`).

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
    // floor(y) for |y| < 2²³ without calling floorf.
    let t = y as i32;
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

/// ln(1 + e^x) (x itself above 20, where they agree in f32).
#[inline(always)]
pub fn softplus(x: f32) -> f32 {
    let s = ln(1.0 + exp(x));
    if x > 20.0 {
        x
    } else {
        s
    }
}

/// The standard deviation of each predicted value from its raw log-variance output:
/// `exp(½ · lv)` with `lv` soft-bounded to [lo, hi] as in PETS
/// (`lv = hi − softplus(hi − raw)`, then `lo + softplus(lv − lo)`). Inlined, so that it is
/// compiled for the instruction set of the caller.
#[inline(always)]
pub fn spread_from_logvar(raw: &[f32], lo: &[f32], hi: &[f32], out: &mut [f32]) {
    for (((o, r), l), h) in out.iter_mut().zip(raw).zip(lo).zip(hi) {
        let lv = h - softplus(h - r);
        let lv = l + softplus(lv - l);
        *o = exp(0.5 * lv);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        let mut got = vec![0.0; raw.len()];
        spread_from_logvar(&raw, &lo, &hi, &mut got);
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
}
