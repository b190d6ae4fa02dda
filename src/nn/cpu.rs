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
    /// `model name` of /proc/cpuinfo (a virtual machine may give only "AMD EPYC").
    pub model: String,
    /// `vendor_id`, `cpu family`, `model` and `stepping`: which generation it is where the
    /// name does not say (AMD family 23: Zen 1/2, 25 model 0–15: Zen 3, 25 model 16+: Zen 4).
    pub vendor: Option<String>,
    pub family: Option<u32>,
    pub model_number: Option<u32>,
    pub stepping: Option<u32>,
    /// Logical CPUs this process may use.
    pub logical_cpus: usize,
    /// Vector features that matter to the planner, as the CPU reports them.
    pub features: Vec<String>,
}

impl CpuInfo {
    /// Reads the CPU's model and features (at run time: the CPU changes between machines).
    pub fn detect() -> CpuInfo {
        Self::from_cpuinfo(&std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default())
    }

    /// The same from the text of /proc/cpuinfo.
    pub fn from_cpuinfo(text: &str) -> CpuInfo {
        // The first processor's `name : value` line whose name is exactly `name`.
        let field = |name: &str| {
            text.lines()
                .filter_map(|l| l.split_once(':'))
                .find(|(k, _)| k.trim() == name)
                .map(|(_, v)| v.trim().to_string())
        };
        let number = |name: &str| field(name).and_then(|v| v.parse().ok());
        let flags = field("flags").unwrap_or_default();
        let wanted = ["fma", "avx2", "avx512f", "avx512_bf16", "amx_bf16"];
        CpuInfo {
            model: field("model name").unwrap_or_else(|| "unknown".into()),
            vendor: field("vendor_id"),
            family: number("cpu family"),
            model_number: number("model"),
            stepping: number("stepping"),
            logical_cpus: default_threads(),
            features: wanted
                .iter()
                .filter(|f| flags.split_whitespace().any(|x| x == **f))
                .map(|f| f.to_string())
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_generation_is_read_from_its_own_lines_not_from_the_name() {
        let text = "processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 25\n\
                    model\t\t: 1\nmodel name\t: AMD EPYC\nstepping\t: 1\n\
                    flags\t\t: fpu fma avx2 sse4_2\n\nprocessor\t: 1\nmodel\t\t: 7\n";
        let cpu = CpuInfo::from_cpuinfo(text);
        assert_eq!(cpu.model, "AMD EPYC");
        assert_eq!(cpu.vendor.as_deref(), Some("AuthenticAMD"));
        assert_eq!(
            (cpu.family, cpu.model_number, cpu.stepping),
            (Some(25), Some(1), Some(1))
        );
        assert_eq!(cpu.features, ["fma", "avx2"]);
        let empty = CpuInfo::from_cpuinfo("");
        assert_eq!((empty.model.as_str(), empty.family), ("unknown", None));
    }
}
