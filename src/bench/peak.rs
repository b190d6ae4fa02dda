//! The machine's peaks, measured: f32 FMA on the widest vectors, and bf16 on AMX.

use super::*;

/// The f32 FMA peak, measured: `threads` threads each run 16 independent register-only FMA
/// chains on the widest vectors the CPU has, for about `seconds`. GFLOP/s over all threads.
pub fn measure_fma_peak(threads: usize, seconds: f64) -> f64 {
    peak_on_threads(threads, seconds, 1 << 16, fma_chains)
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

/// Runs `iters` rounds of 16 FMA chains; returns the floating-point operations done.
fn fma_chains(iters: u64) -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::*;
        #[target_feature(enable = "avx512f")]
        fn chains512(iters: u64) -> f32 {
            let (a, b) = (_mm512_set1_ps(0.999_999), _mm512_set1_ps(1e-7));
            let mut acc = [_mm512_set1_ps(1.0); 16];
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
        fn chains256(iters: u64) -> f32 {
            let (a, b) = (_mm256_set1_ps(0.999_999), _mm256_set1_ps(1e-7));
            let mut acc = [_mm256_set1_ps(1.0); 16];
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
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F.
            std::hint::black_box(unsafe { chains512(std::hint::black_box(iters)) });
            return iters as f64 * 16.0 * 16.0 * 2.0;
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has AVX2 and FMA.
            std::hint::black_box(unsafe { chains256(std::hint::black_box(iters)) });
            return iters as f64 * 16.0 * 8.0 * 2.0;
        }
    }
    let mut acc = [1.0f32; 16];
    for _ in 0..std::hint::black_box(iters) {
        for v in acc.iter_mut() {
            *v = v.mul_add(0.999_999, 1e-7);
        }
    }
    std::hint::black_box(acc);
    iters as f64 * 16.0 * 2.0
}

/// The measured bf16 AMX peak of `threads` threads running at once, GFLOP/s.
pub fn measure_amx_peak(threads: usize, seconds: f64) -> f64 {
    peak_on_threads(threads, seconds, 1 << 12, crate::nn::amx::peak_loop)
}
