//! What a recording attaches for an MPC, from which `replay --replan` rebuilds it.

use super::*;

/// What a recording attaches for an MPC (`schema::MODEL_ATTACHMENT`, JSON): the model and the
/// planner settings, from which `replay --replan` rebuilds the same controller. Beside them, for
/// the reader, the engine it ran on (kernel path, threads, CPU): none of it changes a plan.
/// Written and read through this one type (a test checks every weight reads back bit for bit).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ModelAttachment {
    /// Planner settings.
    pub planner: PlannerConfig,
    /// The learned model; none where the plans were made with the simulator as the model
    /// (`fly --oracle`: the recorded scenario is all `--replan` needs to re-make them).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<Ensemble>,
    /// Where the plans were made (absent in recordings made before it was written).
    #[serde(default)]
    pub engine: Option<Engine>,
}

/// The machine side of an MPC session, for the reader of a recording.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Engine {
    /// The network's kernel path (`scalar`, `avx2`, `avx512`, `amx_bf16`).
    pub kernel: String,
    /// Threads the rollouts were split over.
    pub threads: usize,
    /// The CPU model.
    pub cpu: String,
}

impl ModelAttachment {
    /// The attachment of an MPC flying `model` with `cfg` on this machine.
    pub fn new(model: &Ensemble, cfg: &PlannerConfig) -> ModelAttachment {
        ModelAttachment {
            model: Some(model.clone()),
            ..Self::planned_with(cfg, None)
        }
    }

    /// The attachment of an MPC planning with the simulator (`fly --oracle`) with `cfg`.
    pub fn simulator(cfg: &PlannerConfig) -> ModelAttachment {
        Self::planned_with(cfg, Some("simulator"))
    }

    /// No model; the engine's kernel `kernel`, or the network's path.
    fn planned_with(cfg: &PlannerConfig, kernel: Option<&str>) -> ModelAttachment {
        let threads = if cfg.threads == 0 {
            default_threads()
        } else {
            cfg.threads
        };
        let kernel = kernel.unwrap_or(match cfg.precision {
            Precision::F32 => KernelPath::from_env().unwrap_or(KernelPath::Scalar).name(),
            Precision::Bf16 => "amx_bf16",
        });
        ModelAttachment {
            planner: cfg.clone(),
            model: None,
            engine: Some(Engine {
                kernel: kernel.to_string(),
                threads,
                cpu: crate::nn::cpu::CpuInfo::detect().model,
            }),
        }
    }

    /// The attachment's bytes. Through a `serde_json::Value` on purpose: it holds each f32
    /// weight as its exact f64, which reads back to the same bits, where the f32's own shortest
    /// decimal, read as f64 and narrowed, could round differently.
    pub fn to_bytes(&self) -> Vec<u8> {
        let value = serde_json::to_value(self).expect("attachments serialize");
        serde_json::to_vec(&value).expect("attachments serialize")
    }

    /// Reads an attachment.
    pub fn from_bytes(bytes: &[u8]) -> serde_json::Result<ModelAttachment> {
        serde_json::from_slice(bytes)
    }
}
