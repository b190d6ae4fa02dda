//! The numeric layer under PETS, which knows nothing of PETS: the networks' weights (`mlp`), the
//! fixed-order matrix kernels that compute them with the same bits on every x86-64 path
//! (`kernel` row-major, `lanes` with the rows in lanes; scalar, AVX2, AVX-512), bf16 on AMX
//! (`amx`), the fast math functions with their exact vector twins (`fastmath`, `simd`), and the
//! machine (`cpu`: threads, model, features). `pets` imports it; it never imports `pets`.

pub mod amx;
pub mod cpu;
pub mod fastmath;
pub mod kernel;
pub mod lanes;
pub mod mlp;
#[cfg(target_arch = "x86_64")]
mod simd;
