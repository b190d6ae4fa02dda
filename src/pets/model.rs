//! The dynamics model: an ensemble of B probabilistic MLPs (SiLU hidden layers, `nn::mlp`) that
//! predict the mean and log-variance of the normalized state delta from the normalized state and
//! the action (thesis §3.3.2, PETS): its shape, normalizers, weights, how it was trained
//! ([`TrainConfig`]) and its file. Training itself is `pets::trainer`.

use super::dataset::Normalizer;
use crate::nn::mlp::{Layer, Member};
use crate::scenario::Scenario;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The format name of model files (safetensors with this header).
pub const MODEL_FORMAT: &str = "skyhaul-ensemble-3";

/// The models embedded in the binary, by scenario name.
const SHIPPED: &[(&str, &[u8])] = &[
    (
        "default",
        include_bytes!("../../assets/models/default.safetensors"),
    ),
    (
        "single_payload",
        include_bytes!("../../assets/models/single_payload.safetensors"),
    ),
    (
        "single",
        include_bytes!("../../assets/models/single.safetensors"),
    ),
    (
        "quad",
        include_bytes!("../../assets/models/quad.safetensors"),
    ),
];

/// The training loss.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Loss {
    /// Gaussian negative log-likelihood with bounded log-variance (PETS).
    Nll,
    /// Mean squared error of the mean (the thesis).
    Mse,
}

/// What computes the members' gradients.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Trainer {
    /// Forward, backward and Adam written out on the planner's fixed-order kernel
    /// (`pets::trainer`): the same bits for any thread count and kernel path.
    #[default]
    Kernel,
    /// dfdx's autograd: the reference, and what the shipped models were trained with.
    Dfdx,
}

impl Trainer {
    fn dfdx() -> Trainer {
        Trainer::Dfdx
    }

    fn is_dfdx(&self) -> bool {
        *self == Trainer::Dfdx
    }
}

/// How to train.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Ensemble members.
    pub ensemble: usize,
    /// Hidden layers.
    pub hidden_layers: usize,
    /// Units per hidden layer.
    pub hidden_units: usize,
    /// Loss.
    pub loss: Loss,
    /// Adam learning rate.
    pub learning_rate: f32,
    /// Rows per gradient step and member.
    pub batch_size: usize,
    /// Passes over the training rows.
    pub epochs: usize,
    /// Fraction of rows held out for validation.
    pub holdout_fraction: f32,
    /// Seed of initialization, bootstraps and batches.
    pub seed: u64,
    /// What computes the gradients (files from before it existed were trained with dfdx, and
    /// dfdx-trained models leave it out, so their files stay byte for byte as they were).
    #[serde(default = "Trainer::dfdx", skip_serializing_if = "Trainer::is_dfdx")]
    pub trainer: Trainer,
    /// The kernel trainer's path (None: `SKYHAUL_KERNEL` or the widest). Not saved: every path
    /// gives the same bits.
    #[serde(skip)]
    pub kernel: Option<crate::nn::kernel::KernelPath>,
    /// Threads the members are trained on (0: every core). Not saved: the model is the same
    /// bits for any count.
    #[serde(skip)]
    pub threads: usize,
    /// Gradient steps per member that raise `epochs` for a small dataset (0: none; the CLI's
    /// default without `--epochs` is [`MIN_GRADIENT_STEPS`]). Not saved: the file keeps the
    /// epochs it was trained for.
    #[serde(skip)]
    pub min_steps: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            ensemble: 5,
            hidden_layers: 3,
            hidden_units: 128,
            loss: Loss::Nll,
            learning_rate: 1e-3,
            batch_size: 256,
            epochs: 40,
            holdout_fraction: 0.1,
            seed: 1,
            trainer: Trainer::default(),
            kernel: None,
            threads: 0,
            min_steps: 0,
        }
    }
}

/// Gradient steps per member that `learn`, `train` and the dashboard's `l` give a small dataset
/// at least (when `--epochs` is not given): 40 epochs of 2,400 keyboard rows are 340 steps, far
/// from the 20,000 of the shipped models' 130,000 rows (docs/experiments.md, 2026-12-25).
pub const MIN_GRADIENT_STEPS: usize = 4000;

impl TrainConfig {
    /// The rows of `rows` held out for validation.
    pub(crate) fn holdout_rows(&self, rows: usize) -> usize {
        ((rows as f32 * self.holdout_fraction).round() as usize).clamp(1, rows / 2)
    }

    /// The batch size and batches per epoch over `train_rows` training rows (full batches).
    pub(crate) fn batches(&self, train_rows: usize) -> (usize, usize) {
        let batch = self.batch_size.min(train_rows).max(1);
        (batch, (train_rows / batch).max(1))
    }

    /// These settings for `rows` rows of data, with at least `min_steps` gradient steps per
    /// member (0: the epochs as they are): the epochs raised to reach them, never lowered.
    pub fn for_rows(&self, rows: usize, min_steps: usize) -> TrainConfig {
        if rows == 0 {
            return self.clone();
        }
        let (_, per_epoch) = self.batches(rows - self.holdout_rows(rows));
        TrainConfig {
            epochs: self.epochs.max(min_steps.div_ceil(per_epoch)),
            min_steps: 0,
            ..self.clone()
        }
    }
}

/// A trained ensemble with everything needed to use it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ensemble {
    /// Format name and version.
    pub format: String,
    /// Scenario it was trained for.
    pub scenario: String,
    /// Hash of that scenario's text.
    pub scenario_hash: u64,
    /// Drones and payload (the state layout).
    pub drones: usize,
    /// Whether there is a payload.
    pub payload: bool,
    /// The leader (positions are taken relative to it).
    #[serde(default)]
    pub leader: usize,
    /// State length.
    pub state_dim: usize,
    /// Action length.
    pub action_dim: usize,
    /// Normalizer of states (inputs).
    pub state_norm: Normalizer,
    /// Normalizer of actions (inputs).
    pub action_norm: Normalizer,
    /// Normalizer of deltas (outputs).
    pub delta_norm: Normalizer,
    /// Upper log-variance bound per output (learned).
    pub max_logvar: Vec<f32>,
    /// Lower log-variance bound per output (learned).
    pub min_logvar: Vec<f32>,
    /// The members.
    pub members: Vec<Member>,
    /// How it was trained.
    pub train: TrainConfig,
}

#[cfg(test)]
impl Ensemble {
    /// A test model of two members whose mean prediction is `delta` whatever the input: the
    /// last layer's weights and bias are zero, so every normalized output is 0, which the delta
    /// normalizer turns into its mean.
    pub(crate) fn constant(delta: &[f32]) -> Ensemble {
        let mut model = Ensemble::random(delta.len(), 12, 3, true, &[8], 2, 7);
        for member in &mut model.members {
            let last = member.layers.last_mut().expect("a member has layers");
            last.weights.iter_mut().for_each(|w| *w = 0.0);
            last.bias.iter_mut().for_each(|b| *b = 0.0);
        }
        model.delta_norm.mean = delta.to_vec();
        model
    }
}

impl Ensemble {
    /// Input length (state and action).
    pub fn input_dim(&self) -> usize {
        self.state_dim + self.action_dim
    }

    /// The team's shape, as the model's input needs it.
    pub fn layout(&self) -> super::dataset::TeamLayout {
        super::dataset::TeamLayout {
            drones: self.drones,
            payload: self.payload,
            leader: self.leader,
        }
    }

    /// An untrained ensemble with uniform random weights (for benchmarks and tests).
    pub fn random(
        state_dim: usize,
        action_dim: usize,
        drones: usize,
        payload: bool,
        hidden: &[usize],
        members: usize,
        seed: u64,
    ) -> Ensemble {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut dims = vec![state_dim + action_dim];
        dims.extend_from_slice(hidden);
        dims.push(2 * state_dim);
        let members = (0..members)
            .map(|_| Member {
                layers: dims
                    .windows(2)
                    .map(|d| Layer {
                        inputs: d[0],
                        outputs: d[1],
                        weights: (0..d[0] * d[1])
                            .map(|_| rng.random_range(-0.3..0.3))
                            .collect(),
                        bias: (0..d[1]).map(|_| rng.random_range(-0.1..0.1)).collect(),
                    })
                    .collect(),
            })
            .collect();
        Ensemble {
            format: MODEL_FORMAT.into(),
            scenario: "random".into(),
            scenario_hash: 0,
            drones,
            payload,
            leader: 0,
            state_dim,
            action_dim,
            state_norm: Normalizer::identity(state_dim),
            action_norm: Normalizer::identity(action_dim),
            delta_norm: Normalizer::identity(state_dim),
            max_logvar: vec![0.5; state_dim],
            min_logvar: vec![-10.0; state_dim],
            members,
            train: TrainConfig::default(),
        }
    }

    /// Saves the model: a safetensors file (`member<m>.layer<l>.weight`, `inputs × outputs`,
    /// and `.bias`), everything else in its `skyhaul` header.
    pub fn save(&self, path: &Path) -> super::Result<()> {
        let (header, tensors) = self.split();
        let named: Vec<(String, Vec<usize>, &[f32])> = tensors
            .iter()
            .map(|(n, shape, d)| (n.clone(), shape.clone(), d.as_slice()))
            .collect();
        super::tensors::write(path, &header, &named)?;
        Ok(())
    }

    /// The header (the model without its weights) and the weight tensors.
    #[allow(clippy::type_complexity)]
    fn split(&self) -> (Ensemble, Vec<(String, Vec<usize>, Vec<f32>)>) {
        let mut header = self.clone();
        header.format = MODEL_FORMAT.into();
        let mut tensors = Vec::new();
        for (m, member) in header.members.iter_mut().enumerate() {
            for (l, layer) in member.layers.iter_mut().enumerate() {
                let weights = std::mem::take(&mut layer.weights);
                let bias = std::mem::take(&mut layer.bias);
                tensors.push((
                    format!("member{m}.layer{l}.weight"),
                    vec![layer.inputs, layer.outputs],
                    weights,
                ));
                tensors.push((
                    format!("member{m}.layer{l}.bias"),
                    vec![layer.outputs],
                    bias,
                ));
            }
        }
        (header, tensors)
    }

    /// Loads a model file (safetensors; a file of the old JSON format is refused, naming it).
    pub fn load(path: &Path) -> super::Result<Ensemble> {
        let bytes = std::fs::read(path)
            .map_err(|e| super::PetsError::Invalid(format!("{}: {e}", path.display())))?;
        Self::from_safetensors(&bytes, &path.display().to_string())
    }

    /// Reads a model from a safetensors file's bytes; `origin` names it in errors.
    pub fn from_safetensors(bytes: &[u8], origin: &str) -> super::Result<Ensemble> {
        let (mut model, mut tensors): (Ensemble, _) =
            super::tensors::decode(bytes, origin, MODEL_FORMAT)?;
        for (m, member) in model.members.iter_mut().enumerate() {
            for (l, layer) in member.layers.iter_mut().enumerate() {
                let (i, o) = (layer.inputs, layer.outputs);
                let mut take = |name: String, shape: &[usize]| {
                    super::tensors::take(&mut tensors, &name, shape, origin)
                };
                layer.weights = take(format!("member{m}.layer{l}.weight"), &[i, o])?;
                layer.bias = take(format!("member{m}.layer{l}.bias"), &[o])?;
            }
        }
        Ok(model)
    }

    /// The model shipped inside the binary for the scenario named `scenario`, if there is one
    /// (`assets/models/<name>.json`, embedded at build time so an installed binary has it).
    pub fn shipped(scenario: &str) -> Option<super::Result<Ensemble>> {
        SHIPPED
            .iter()
            .find(|(name, _)| *name == scenario)
            .map(|(name, bytes)| {
                Self::from_safetensors(bytes, &format!("the shipped model `{name}`"))
            })
    }

    /// Checks that the model fits a scenario (same state layout; warns via the error text when the
    /// scenario text differs but the layout fits is not an error).
    pub fn check_fits(&self, s: &Scenario) -> super::Result<()> {
        let dim = crate::sim::state::state_dim(s.team.drones, s.payload.enabled);
        super::ensure!(
            self.drones == s.team.drones && self.payload == s.payload.enabled && self.state_dim == dim,
            "the model was trained for scenario `{}` ({} drones, payload {}, state {} values); scenario `{}` has {} drones, payload {}, state {} values",
            self.scenario,
            self.drones,
            self.payload,
            self.state_dim,
            s.name,
            s.team.drones,
            s.payload.enabled,
            dim
        );
        Ok(())
    }

    /// Whether the model was trained on this scenario's world (its text but the reward and
    /// the episode length; [`super::dataset::same_world`]).
    pub fn same_scenario(&self, s: &Scenario) -> bool {
        super::dataset::same_world(self.scenario_hash, s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_datasets_get_more_epochs_and_large_ones_keep_theirs() {
        let cfg = TrainConfig::default();
        // 2,400 rows: 240 held out, 2,160 in 8 batches of 256 → 500 epochs for 4,000 steps.
        assert_eq!(cfg.for_rows(2400, 4000).epochs, 500);
        // 130,000 rows: 457 batches, 40 epochs are 18,280 steps already.
        assert_eq!(cfg.for_rows(130_000, 4000).epochs, 40);
        assert_eq!(cfg.for_rows(2400, 0).epochs, 40);
        assert_eq!(cfg.for_rows(2400, 4000).batch_size, cfg.batch_size);
    }
}
