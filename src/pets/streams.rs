//! Counter-based random streams for the planner's rollouts: every draw of a row is a pure
//! function of (planner seed, plan, iteration, time step, row, word), so a row gets the same
//! numbers whichever thread computes it and in whatever order — a plan is the same bits on 1 or
//! 16 threads. A word is SplitMix64's finalizer of its key and counter; normals come from one word
//! per pair by Box–Muller in f32 with branch-free polynomials (pure IEEE arithmetic, the same on
//! every CPU).

// The coefficients are written as Cephes publishes them.
#![allow(clippy::excessive_precision)]

const GOLDEN: u64 = 0x9e37_79b9_7f4a_7c15;

/// SplitMix64's output function: a bijective 64-bit mixer.
#[inline(always)]
pub fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A key from a list of counters (seed, plan, iteration, step, …), order-sensitive.
pub fn key(parts: &[u64]) -> u64 {
    parts
        .iter()
        .fold(GOLDEN, |k, p| mix(k ^ mix(p.wrapping_add(GOLDEN))))
}

/// The words of one row under one key.
#[derive(Debug, Clone, Copy)]
pub struct RowStream {
    base: u64,
}

impl RowStream {
    /// Row `row`'s stream under `key`.
    pub fn new(key: u64, row: u64) -> RowStream {
        RowStream {
            base: mix(key ^ mix(row.wrapping_mul(GOLDEN))),
        }
    }

    /// Word `i` of the stream.
    #[inline(always)]
    pub fn word(&self, i: u64) -> u64 {
        mix(self.base.wrapping_add(i.wrapping_mul(GOLDEN)))
    }

    /// A uniform index in `0..n` from word `i` (multiply-shift of its high half).
    pub fn index(&self, i: u64, n: usize) -> usize {
        (((self.word(i) >> 32) * n as u64) >> 32) as usize
    }
}

/// Standard normals of `N` rows at once, value by value: `out[j][i]` is value `j` of row `i`
/// (stream `rows[i]`). Two per word from word `first` on: word j gives value j of the first
/// half and value j of the second (an odd length leaves the last word's second value unused).
/// Every loop runs across the rows, so that it vectorizes without a remainder.
#[inline(always)]
pub fn fill_normal_lanes<const N: usize>(rows: &[RowStream; N], first: u64, out: &mut [[f32; N]]) {
    let half = out.len().div_ceil(2);
    let (front, back) = out.split_at_mut(half);
    for (j, (a, b)) in front.iter_mut().zip(back.iter_mut()).enumerate() {
        for i in 0..N {
            (a[i], b[i]) = normal_pair(rows[i].word(first + j as u64));
        }
    }
    if front.len() > back.len() {
        let word = first + back.len() as u64;
        if let Some(last) = front.last_mut() {
            for i in 0..N {
                last[i] = normal_pair(rows[i].word(word)).0;
            }
        }
    }
}

/// Two independent standard normals from 64 random bits (Box–Muller): 24 bits for the radius's
/// uniform in (0, 1], 2 for the quadrant and 24 for the angle within it. Tails end at 5.8 σ.
#[inline(always)]
pub fn normal_pair(w: u64) -> (f32, f32) {
    const SCALE: f32 = 1.0 / (1u32 << 24) as f32;
    let u1 = ((w >> 40) + 1) as f32 * SCALE;
    let quadrant = (w >> 38) & 3;
    let f = ((w >> 14) & 0xff_ffff) as f32 * SCALE;
    let radius = (-2.0 * crate::nn::fastmath::ln(u1)).sqrt();
    // An angle uniform in [−π/4, π/4), turned by a uniform number of quarter turns: uniform on
    // the circle.
    let r = (f - 0.5) * std::f32::consts::FRAC_PI_2;
    let z = r * r;
    let sin = ((-1.951_529_6e-4 * z + 8.332_161e-3) * z - 1.666_665_5e-1) * z * r + r;
    let cos = ((2.443_315_7e-5 * z - 1.388_731_6e-3) * z + 4.166_664_6e-2) * z * z - 0.5 * z + 1.0;
    // Quarter turns without branches (so that a loop of pairs vectorizes): an odd count swaps
    // the two, and the signs follow the quadrant.
    let odd = quadrant & 1 == 1;
    let (c, s) = if odd { (sin, cos) } else { (cos, sin) };
    let c_sign = if quadrant == 1 || quadrant == 2 {
        -1.0
    } else {
        1.0
    };
    let s_sign = if quadrant >= 2 { -1.0 } else { 1.0 };
    (radius * (c_sign * c), radius * (s_sign * s))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn words_depend_on_every_counter() {
        let k = key(&[1, 2, 3, 4]);
        assert_ne!(k, key(&[1, 2, 4, 3]));
        assert_ne!(k, key(&[1, 2, 3, 5]));
        let a = RowStream::new(k, 7);
        assert_eq!(a.word(3), RowStream::new(k, 7).word(3));
        assert_ne!(a.word(3), RowStream::new(k, 8).word(3));
        assert_ne!(a.word(3), a.word(4));
    }

    /// `n` normals of one row's stream from word `first` on.
    fn row_normals(s: RowStream, first: u64, n: usize) -> Vec<f32> {
        let mut lanes = vec![[0.0f32; 1]; n];
        fill_normal_lanes(&[s], first, &mut lanes);
        lanes.iter().map(|v| v[0]).collect()
    }

    #[test]
    fn normals_have_unit_moments_and_no_correlation() {
        let s = RowStream::new(key(&[9]), 0);
        let xs = row_normals(s, 0, 200_000);
        let n = xs.len() as f64;
        let mean = xs.iter().map(|x| *x as f64).sum::<f64>() / n;
        let var = xs.iter().map(|x| (*x as f64 - mean).powi(2)).sum::<f64>() / n;
        let kurt = xs.iter().map(|x| (*x as f64 - mean).powi(4)).sum::<f64>() / n / var.powi(2);
        let (front, back) = xs.split_at(xs.len() / 2);
        let pair_corr = front
            .iter()
            .zip(back)
            .map(|(a, b)| (*a as f64 - mean) * (*b as f64 - mean))
            .sum::<f64>()
            / (n / 2.0)
            / var;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.01, "var {var}");
        assert!((kurt - 3.0).abs() < 0.05, "kurtosis {kurt}");
        assert!(pair_corr.abs() < 0.01, "pair correlation {pair_corr}");
        assert!(xs.iter().all(|x| x.is_finite() && x.abs() < 6.0));
    }

    #[test]
    fn an_odd_count_fills_every_value() {
        let s = RowStream::new(key(&[4]), 2);
        let odd = row_normals(s, 0, 45);
        assert!(odd.iter().all(|x| x.is_finite()));
        let even = row_normals(s, 0, 46);
        // The same words: the odd fill is the even one without the last word's second value.
        assert_eq!(&odd[..23], &even[..23]);
        assert_eq!(&odd[23..], &even[23..45]);
    }

    #[test]
    fn normals_in_lanes_are_each_rows_normals() {
        let k = key(&[5, 6]);
        let rows: [RowStream; 8] = std::array::from_fn(|i| RowStream::new(k, 3 * i as u64));
        for n in [45, 46, 1] {
            let mut lanes = vec![[f32::NAN; 8]; n];
            fill_normal_lanes(&rows, 7, &mut lanes);
            for (i, row) in rows.iter().enumerate() {
                // Row i alone, by the rule: word j gives values j and ⌈n/2⌉ + j.
                let half = n.div_ceil(2);
                let each: Vec<f32> = (0..n)
                    .map(|j| {
                        let (a, b) = normal_pair(row.word(7 + (j % half) as u64));
                        if j < half {
                            a
                        } else {
                            b
                        }
                    })
                    .collect();
                for (j, v) in each.iter().enumerate() {
                    assert_eq!(
                        v.to_bits(),
                        lanes[j][i].to_bits(),
                        "{n} values: row {i} value {j}"
                    );
                }
            }
        }
    }

    #[test]
    fn indices_are_uniform() {
        let s = RowStream::new(key(&[3]), 1);
        let mut counts = [0usize; 5];
        for i in 0..50_000 {
            counts[s.index(i, 5)] += 1;
        }
        for c in counts {
            assert!((c as f64 - 10_000.0).abs() < 400.0, "{counts:?}");
        }
    }
}
