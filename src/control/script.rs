//! Input scripts: operator inputs at given control steps (`[[input]]` tables in TOML), the
//! stand-in for an operator in `fly`, `collect` and the tests. See `assets/teleop_script.toml`.

use super::OperatorInput;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// A script that cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum ScriptError {
    /// The file could not be read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not a valid script (the message names the line and the field).
    #[error("{}: not a valid input script: {source}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Why.
        source: toml::de::Error,
    },
}

/// One scripted operator input: at control step `step` of episode `episode` (every episode when
/// left out).
#[derive(Debug, Clone, Deserialize)]
pub struct ScriptEntry {
    /// Episode it applies to (all when absent).
    pub episode: Option<u64>,
    /// Control step at whose start it takes effect.
    pub step: u64,
    /// The input (`kind = "sticks" | "hover" | "waypoint" | "mode"` and its fields).
    #[serde(flatten)]
    pub input: OperatorInput,
}

/// A script of operator inputs (`[[input]]` tables).
#[derive(Debug, Clone, Default, Deserialize)]
pub struct InputScript {
    /// The inputs.
    #[serde(default)]
    pub input: Vec<ScriptEntry>,
}

impl InputScript {
    /// Reads a script file.
    pub fn from_file(path: &Path) -> Result<InputScript, ScriptError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScriptError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        toml::from_str(&text).map_err(|source| ScriptError::Invalid {
            path: path.to_path_buf(),
            source,
        })
    }

    /// The inputs that take effect at `step` of `episode`.
    pub fn at(&self, episode: u64, step: u64) -> Vec<OperatorInput> {
        self.input
            .iter()
            .filter(|e| e.step == step && e.episode.is_none_or(|x| x == episode))
            .map(|e| e.input.clone())
            .collect()
    }
}
