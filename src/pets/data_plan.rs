//! A data plan (TOML): the PID flights a dataset is made of, as segments that each fly a run of
//! seeds with their own scenario overrides and exploration noise. One file says how a shipped
//! model's data was made (`collect --plan assets/data/default_model.toml`), so the data is
//! re-made by one command instead of a list of `collect`s and a join.

use serde::Deserialize;
use std::path::Path;

/// A data plan as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataPlan {
    /// What the data is for.
    #[serde(default)]
    pub description: String,
    /// Stick noise of every segment that does not give its own.
    #[serde(default)]
    pub action_noise: f32,
    /// The segments, flown and joined in this order.
    #[serde(rename = "segment")]
    pub segments: Vec<PlanSegment>,
}

/// One run of seeds under one set of overrides.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanSegment {
    /// What the segment covers (printed; not part of the data).
    #[serde(default)]
    pub label: String,
    /// First seed: the segment flies `seed .. seed + episodes`.
    pub seed: u64,
    /// Episodes to fly.
    pub episodes: u64,
    /// Scenario overrides, `FIELD=VALUE` as `--set` takes them, on top of the command's own.
    #[serde(default)]
    pub set: Vec<String>,
    /// Stick noise of this segment (default: the plan's `action_noise`).
    pub action_noise: Option<f32>,
}

/// A plan that cannot be read: the file and line, and what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum DataPlanError {
    /// The file could not be read.
    #[error("{file}: cannot read the data plan: {source}")]
    Io {
        /// The path as given.
        file: String,
        /// The underlying error.
        source: std::io::Error,
    },
    /// Not TOML, an unknown or missing field, or a value out of range.
    #[error("{file}:{line}: {message}")]
    Spec {
        /// The path as given.
        file: String,
        /// 1-based line of the problem.
        line: usize,
        /// What is wrong, naming the field.
        message: String,
    },
}

impl DataPlan {
    /// Reads and checks a plan.
    pub fn from_file(path: &Path) -> Result<DataPlan, DataPlanError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| DataPlanError::Io {
            file: file.clone(),
            source,
        })?;
        DataPlan::from_str(&text, &file)
    }

    /// Parses and checks plan text; `file` names it in errors.
    pub fn from_str(text: &str, file: &str) -> Result<DataPlan, DataPlanError> {
        let error = |line: usize, message: String| DataPlanError::Spec {
            file: file.into(),
            line,
            message,
        };
        let plan: DataPlan = toml::from_str(text).map_err(|e| {
            let line = e
                .span()
                .map(|s| crate::scenario::line_column(text, s.start).0)
                .unwrap_or(1);
            error(line, e.message().trim().to_string())
        })?;
        // The line of `key` in the n-th `[[segment]]` (its header's if the key is not written).
        let segment_line = |n: usize, key: &str| {
            let lines: Vec<&str> = text.lines().collect();
            let Some(start) = lines
                .iter()
                .enumerate()
                .filter(|(_, l)| l.trim_start().starts_with("[[segment]]"))
                .nth(n)
                .map(|(i, _)| i)
            else {
                return 1;
            };
            lines[start + 1..]
                .iter()
                .take_while(|l| !l.trim_start().starts_with('['))
                .position(|l| l.split_once('=').is_some_and(|(k, _)| k.trim() == key))
                .map(|i| start + 2 + i)
                .unwrap_or(start + 1)
        };
        if plan.segments.is_empty() {
            return Err(error(1, "no `[[segment]]`: nothing to fly".into()));
        }
        let noise_ok = |x: f32| x.is_finite() && x >= 0.0;
        if !noise_ok(plan.action_noise) {
            return Err(error(
                1,
                format!("field `action_noise`: {} is not ≥ 0", plan.action_noise),
            ));
        }
        for (n, s) in plan.segments.iter().enumerate() {
            if s.episodes == 0 {
                return Err(error(
                    segment_line(n, "episodes"),
                    format!("segment {}: field `episodes`: must be at least 1", n + 1),
                ));
            }
            if let Some(x) = s.action_noise.filter(|x| !noise_ok(*x)) {
                return Err(error(
                    segment_line(n, "action_noise"),
                    format!("segment {}: field `action_noise`: {x} is not ≥ 0", n + 1),
                ));
            }
        }
        Ok(plan)
    }

    /// The stick noise segment `s` flies with.
    pub fn noise_of(&self, s: &PlanSegment) -> f32 {
        s.action_noise.unwrap_or(self.action_noise)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PLAN: &str = r#"description = "two runs"
action_noise = 0.2

[[segment]]
seed = 10
episodes = 3

[[segment]]
label = "faster reference"
seed = 20
episodes = 2
action_noise = 0.0
set = ["pid.reference_speed_m_s=1.5"]
"#;

    #[test]
    fn a_plan_reads_its_segments_in_order_with_the_plan_noise_as_default() {
        let p = DataPlan::from_str(PLAN, "p.toml").unwrap();
        assert_eq!(p.segments.len(), 2);
        assert_eq!((p.segments[0].seed, p.segments[0].episodes), (10, 3));
        assert_eq!(p.noise_of(&p.segments[0]), 0.2);
        assert_eq!(p.noise_of(&p.segments[1]), 0.0);
        assert_eq!(p.segments[1].set, vec!["pid.reference_speed_m_s=1.5"]);
    }

    #[test]
    fn bad_plans_name_the_field_and_the_line() {
        let unknown = PLAN.replace("episodes = 2", "episode = 2");
        let e = DataPlan::from_str(&unknown, "p.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("p.toml:"), "{e}");
        assert!(e.contains("episode"), "{e}");
        let zero = PLAN.replace("episodes = 2", "episodes = 0");
        let e = DataPlan::from_str(&zero, "p.toml").unwrap_err().to_string();
        assert_eq!(
            e,
            "p.toml:11: segment 2: field `episodes`: must be at least 1"
        );
        let negative = PLAN.replace("action_noise = 0.0", "action_noise = -1.0");
        let e = DataPlan::from_str(&negative, "p.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("segment 2: field `action_noise`"), "{e}");
        let empty = "description = \"nothing\"\n";
        let e = DataPlan::from_str(empty, "p.toml").unwrap_err().to_string();
        assert!(e.contains("segment"), "{e}");
    }
}
