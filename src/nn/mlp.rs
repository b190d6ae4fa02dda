//! The network an ensemble member is: dense layers, SiLU between them, the last linear — its
//! weights as plain row-major arrays (what a model file stores; the kernels pack them).

use serde::{Deserialize, Serialize};

/// One dense layer, `y = x W + b`, W row-major `inputs × outputs`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Layer {
    /// Inputs.
    pub inputs: usize,
    /// Outputs.
    pub outputs: usize,
    /// Weights, `inputs × outputs`.
    pub weights: Vec<f32>,
    /// Biases.
    pub bias: Vec<f32>,
}

/// One network (an ensemble member): hidden layers with SiLU, then a linear layer (for PETS,
/// to `2 × state_dim`: mean and raw log-variance).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Member {
    /// The layers, input first.
    pub layers: Vec<Layer>,
}
