//! The machine's peaks, measured: f32 FMA per vector path (the best of a few chain counts, so
//! the loop is bound by the FMA units, not by their latency or by spilled registers), and bf16
//! on AMX.

use super::*;
use crate::nn::kernel::KernelPath;

/// The f32 FMA peak of one vector path, measured with enough independent chains for the
/// CPU's FMA latency and throughput: a few chain counts on one thread, the best of them, then
/// that count on every thread at once.
#[derive(Debug, Clone, Serialize)]
pub struct FmaPeak {
    /// `avx512`, `avx2` or `scalar` (the kernel paths' names).
    pub path: String,
    /// The chain count that gave the peak.
    pub chains: usize,
    /// One thread, GFLOP/s.
    pub gflops_one_thread: f64,
    /// Threads that ran at once for `gflops_all_threads`.
    pub threads: usize,
    /// `threads` threads together, GFLOP/s.
    pub gflops_all_threads: f64,
    /// One thread's GFLOP/s at each chain count tried.
    pub one_thread_by_chains: std::collections::BTreeMap<usize, f64>,
}

/// Chain counts tried per path: from what a 4-cycle FMA on two pipes needs (8) to what the
/// registers hold (16 ymm for AVX2, 32 zmm for AVX-512, two of them for the constants).
fn chain_counts(path: KernelPath) -> &'static [usize] {
    match path {
        KernelPath::Avx512 => &[8, 12, 16, 20, 24],
        KernelPath::Avx2 => &[6, 8, 10, 12, 14],
        KernelPath::Scalar => &[8, 12, 16],
    }
}

/// The FMA peak of `path` (None if this CPU does not run it), about `seconds` per measurement.
pub fn measure_fma_peak_on(path: KernelPath, threads: usize, seconds: f64) -> Option<FmaPeak> {
    if !path.supported() {
        return None;
    }
    let one_thread_by_chains: std::collections::BTreeMap<usize, f64> = chain_counts(path)
        .iter()
        .map(|&c| (c, fma_chains_peak(path, c, 1, seconds)))
        .collect();
    let (&chains, &gflops_one_thread) = one_thread_by_chains
        .iter()
        .max_by(|a, b| a.1.total_cmp(b.1))?;
    let threads = threads.max(1);
    let gflops_all_threads = if threads == 1 {
        gflops_one_thread
    } else {
        fma_chains_peak(path, chains, threads, seconds)
    };
    Some(FmaPeak {
        path: path.name().into(),
        chains,
        gflops_one_thread,
        threads,
        gflops_all_threads,
        one_thread_by_chains,
    })
}

/// The f32 FMA peak of `threads` threads on the widest path this CPU has, GFLOP/s.
pub fn measure_fma_peak(threads: usize, seconds: f64) -> f64 {
    measure_fma_peak_on(KernelPath::widest(), threads, seconds)
        .map(|p| p.gflops_all_threads)
        .unwrap_or(0.0)
}

/// GFLOP/s of `threads` threads each running `chains` register-only FMA chains on `path` (0
/// for a count not built).
pub fn fma_chains_peak(path: KernelPath, chains: usize, threads: usize, seconds: f64) -> f64 {
    let work: fn(u64) -> f64 = match (path, chains) {
        (KernelPath::Avx512, 8) => chains_on::<8, 16>,
        (KernelPath::Avx512, 12) => chains_on::<12, 16>,
        (KernelPath::Avx512, 16) => chains_on::<16, 16>,
        (KernelPath::Avx512, 20) => chains_on::<20, 16>,
        (KernelPath::Avx512, 24) => chains_on::<24, 16>,
        (KernelPath::Avx512, 32) => chains_on::<32, 16>,
        (KernelPath::Avx512, 40) => chains_on::<40, 16>,
        (KernelPath::Avx512, 48) => chains_on::<48, 16>,
        (KernelPath::Avx2, 6) => chains_on::<6, 8>,
        (KernelPath::Avx2, 8) => chains_on::<8, 8>,
        (KernelPath::Avx2, 10) => chains_on::<10, 8>,
        (KernelPath::Avx2, 12) => chains_on::<12, 8>,
        (KernelPath::Avx2, 14) => chains_on::<14, 8>,
        (KernelPath::Avx2, 16) => chains_on::<16, 8>,
        (KernelPath::Avx2, 20) => chains_on::<20, 8>,
        (KernelPath::Avx2, 24) => chains_on::<24, 8>,
        (KernelPath::Avx2, 28) => chains_on::<28, 8>,
        (KernelPath::Scalar, 8) => chains_on::<8, 1>,
        (KernelPath::Scalar, 12) => chains_on::<12, 1>,
        (KernelPath::Scalar, 16) => chains_on::<16, 1>,
        (KernelPath::Scalar, 24) => chains_on::<24, 1>,
        (KernelPath::Scalar, 32) => chains_on::<32, 1>,
        _ => return 0.0,
    };
    peak_on_threads(threads, seconds, 1 << 14, work)
}

/// `threads` threads each run `work(iters)` (it returns the operations done), doubling `iters`
/// from `first` until one run lasts `seconds`; that run's GFLOP/s, summed over the threads.
fn peak_on_threads(threads: usize, seconds: f64, first: u64, work: fn(u64) -> f64) -> f64 {
    let per_thread = || {
        let mut iters = first;
        loop {
            let t = Instant::now();
            let flops = work(iters);
            let wall = t.elapsed().as_secs_f64();
            if wall >= seconds || iters >= 1 << 40 {
                return flops / wall / 1e9;
            }
            iters *= 2;
        }
    };
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads.max(1))
            .map(|_| scope.spawn(per_thread))
            .collect();
        handles.into_iter().map(|h| h.join().unwrap_or(0.0)).sum()
    })
}

/// Runs `iters` rounds of `C` independent FMA chains on vectors of `W` floats (16: AVX-512,
/// 8: AVX2 and FMA, 1: scalar `mul_add`); returns the floating-point operations done. The
/// caller has checked that the CPU runs the width.
fn chains_on<const C: usize, const W: usize>(iters: u64) -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::*;
        #[target_feature(enable = "avx512f")]
        fn chains512<const C: usize>(iters: u64) -> f32 {
            let (a, b) = (_mm512_set1_ps(0.999_999), _mm512_set1_ps(1e-7));
            let mut acc = [_mm512_set1_ps(1.0); C];
            for _ in 0..iters {
                for v in acc.iter_mut() {
                    *v = _mm512_fmadd_ps(*v, a, b);
                }
            }
            let mut sum = _mm512_setzero_ps();
            for v in acc {
                sum = _mm512_add_ps(sum, v);
            }
            _mm512_reduce_add_ps(sum)
        }
        #[target_feature(enable = "avx2,fma")]
        fn chains256<const C: usize>(iters: u64) -> f32 {
            let (a, b) = (_mm256_set1_ps(0.999_999), _mm256_set1_ps(1e-7));
            let mut acc = [_mm256_set1_ps(1.0); C];
            for _ in 0..iters {
                for v in acc.iter_mut() {
                    *v = _mm256_fmadd_ps(*v, a, b);
                }
            }
            let mut out = [0.0f32; 8];
            let mut sum = _mm256_setzero_ps();
            for v in acc {
                sum = _mm256_add_ps(sum, v);
            }
            // SAFETY: `out` holds 8 floats.
            unsafe { _mm256_storeu_ps(out.as_mut_ptr(), sum) };
            out.iter().sum()
        }
        if W == 16 && std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F.
            std::hint::black_box(unsafe { chains512::<C>(std::hint::black_box(iters)) });
            return iters as f64 * C as f64 * 16.0 * 2.0;
        }
        if W == 8
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has AVX2 and FMA.
            std::hint::black_box(unsafe { chains256::<C>(std::hint::black_box(iters)) });
            return iters as f64 * C as f64 * 8.0 * 2.0;
        }
    }
    let mut acc = [1.0f32; C];
    for _ in 0..std::hint::black_box(iters) {
        for v in acc.iter_mut() {
            *v = v.mul_add(0.999_999, 1e-7);
        }
    }
    std::hint::black_box(acc);
    iters as f64 * C as f64 * 2.0
}

/// The measured bf16 AMX peak of `threads` threads running at once, GFLOP/s.
pub fn measure_amx_peak(threads: usize, seconds: f64) -> f64 {
    peak_on_threads(threads, seconds, 1 << 12, crate::nn::amx::peak_loop)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The peak loop is throughput-bound at its best chain count: twice the chains (as many
    /// operations in flight again) gives no more. The two counts are measured in turn, five
    /// times each, and their best compared with room for a shared machine's noise (a
    /// latency-bound loop, like the old 16-chain AVX2 one, gains 1.7× and more). A busy machine
    /// (other tests run beside this one) can only make a measurement low, so up to three tries
    /// are made: a latency-bound loop fails every one of them.
    #[test]
    fn the_peak_does_not_rise_with_twice_the_chains() {
        let path = KernelPath::widest();
        let mut last = String::new();
        for _ in 0..3 {
            let peak = measure_fma_peak_on(path, 1, 0.05).expect("the widest path runs here");
            let (mut at, mut doubled) = (peak.gflops_one_thread, 0.0f64);
            for _ in 0..5 {
                at = at.max(fma_chains_peak(path, peak.chains, 1, 0.05));
                doubled = doubled.max(fma_chains_peak(path, 2 * peak.chains, 1, 0.05));
            }
            assert!(
                doubled > 0.0,
                "{} chains not measured on {}",
                2 * peak.chains,
                peak.path
            );
            if doubled <= 1.25 * at {
                return;
            }
            last = format!(
                "{}: {} chains {at:.1} GFLOP/s, {} chains {doubled:.1}",
                peak.path,
                peak.chains,
                2 * peak.chains
            );
        }
        panic!("{last}: the loop is latency-bound (three tries)");
    }
}
