//! The machine: how many threads this process may use, and the CPU's model and vector
//! features (recorded with MPC sessions, printed by the bench).

use serde::Serialize;

/// Every core this process may use.
pub fn default_threads() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}

/// The CPU a plan or a measurement ran on (recorded with MPC sessions, printed by the bench).
#[derive(Debug, Clone, Serialize)]
pub struct CpuInfo {
    /// `model name` of /proc/cpuinfo.
    pub model: String,
    /// Logical CPUs this process may use.
    pub logical_cpus: usize,
    /// Vector features that matter to the planner, as the CPU reports them.
    pub features: Vec<String>,
}

impl CpuInfo {
    /// Reads the CPU's model and features (at run time: the CPU changes between machines).
    pub fn detect() -> CpuInfo {
        let text = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let field = |name: &str| {
            text.lines()
                .find(|l| l.starts_with(name))
                .and_then(|l| l.split(':').nth(1))
                .map(|v| v.trim().to_string())
        };
        let flags = field("flags").unwrap_or_default();
        let wanted = ["fma", "avx2", "avx512f", "avx512_bf16", "amx_bf16"];
        CpuInfo {
            model: field("model name").unwrap_or_else(|| "unknown".into()),
            logical_cpus: default_threads(),
            features: wanted
                .iter()
                .filter(|f| flags.split_whitespace().any(|x| x == **f))
                .map(|f| f.to_string())
                .collect(),
        }
    }
}
