//! Input scripts: operator inputs at given control steps (`[[input]]` tables in TOML), the
//! stand-in for an operator in `fly`, `collect` and the tests. See `assets/teleop_script.toml`.

use super::OperatorInput;
use serde::{Deserialize, Serialize};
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScriptEntry {
    /// Episode it applies to (all when absent).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub episode: Option<u64>,
    /// Control step at whose start it takes effect.
    pub step: u64,
    /// The input (`kind = "sticks" | "hover" | "waypoint" | "mode"` and its fields).
    #[serde(flatten)]
    pub input: OperatorInput,
}

/// A script of operator inputs (`[[input]]` tables).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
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

    /// The script as TOML (`[[input]]` tables), with a comment on top.
    pub fn to_toml_string(&self, comment: &str) -> Result<String, toml::ser::Error> {
        let mut out: String = comment.lines().map(|l| format!("# {l}\n")).collect();
        out.push('\n');
        out.push_str(&toml::to_string(self)?);
        Ok(out)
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
