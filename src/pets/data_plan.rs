//! A data plan (TOML): the PID flights a dataset is made of, as segments that each fly a run of
//! seeds with their own scenario overrides and exploration noise. One file says how a shipped
//! model's data was made (`collect --plan assets/data/default_model.toml`), so the data is
//! re-made by one command instead of a list of `collect`s and a join.

use super::dataset::{Dataset, DatasetBuilder};
use crate::control::modal::ModalController;
use crate::control::{Explore, Mode, OperatorInput};
use crate::scenario::Scenario;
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

    /// The data a swing-planner model of any team starts from (what `learn` flies when it is
    /// given no data): `assets/data/default_model.toml`'s recipe, scaled to the scenario. The
    /// team's own PID with noise 0.2 on the leader's stick (96 episodes), then four PID
    /// references faster than its own (the swing planner plans the reference: the model must
    /// have seen the team answer one), two other winds and two heavier payloads with masses and
    /// cables randomized (24 episodes each). For `default.toml` it is that file's plan.
    pub fn recipe(s: &Scenario) -> DataPlan {
        // Reference speed and acceleration multiples of the scenario's own (default: 1 m/s,
        // 0.4 m/s² → 1.5/1.2, 2.0/0.8, 2.5/1.5, 1.5/0.6), within what the swing planner plans.
        const REFERENCES: [(f32, f32); 4] = [(1.5, 3.0), (2.0, 2.0), (2.5, 3.75), (1.5, 1.5)];
        let plan_limits = super::planner::SWING_REFERENCE_PLAN;
        // Two winds: the mean moved by these, m/s, with the gusts × this.
        const WINDS: [([f32; 2], f32); 2] = [([1.5, -1.5], 1.5), ([-2.5, 1.5], 1.25)];
        // Two payloads: × 13/9 and × 35/18 (default: 1.3 and 1.75 kg), to 10 g.
        const PAYLOADS: [f32; 2] = [13.0 / 9.0, 35.0 / 18.0];
        // Divided by the count per unit (not × the step): the nearest f32 to the decimal, as a plan
        // file's TOML would give it (2.89, not 2.8899999).
        let round = |x: f32, per_unit: f32| (x * per_unit).round() / per_unit;
        // A segment at the plan's noise.
        let segment = |label: String, seed: u64, episodes: u64, set: Vec<String>| PlanSegment {
            label,
            seed,
            episodes,
            set,
            action_noise: None,
        };
        let mut segments = vec![segment("the scenario's PID".into(), 1000, 96, Vec::new())];
        let (v0, a0) = (s.pid.reference_speed_m_s, s.pid.reference_accel_m_s2);
        for (k, (fv, fa)) in REFERENCES.into_iter().enumerate() {
            let v = round((fv * v0).min(plan_limits.max_speed_m_s), 10.0);
            let a = round((fa * a0).min(plan_limits.max_accel_m_s2), 10.0);
            segments.push(segment(
                format!("reference {v} m/s, {a} m/s²"),
                2000 + 100 * k as u64,
                24,
                vec![
                    format!("pid.reference_speed_m_s={v}"),
                    format!("pid.reference_accel_m_s2={a}"),
                ],
            ));
        }
        let w = &s.wind;
        for (k, (shift, gusts)) in WINDS.into_iter().enumerate() {
            let mean = [
                round(w.mean_m_s[0] + shift[0], 10.0),
                round(w.mean_m_s[1] + shift[1], 10.0),
                w.mean_m_s[2],
            ];
            let std = round(w.gust_std_m_s * gusts, 10.0);
            segments.push(segment(
                format!("wind {mean:?} m/s, gusts {std}"),
                2400 + 100 * k as u64,
                24,
                vec![
                    "wind.enabled=true".into(),
                    format!("wind.mean_m_s=[{:?},{:?},{:?}]", mean[0], mean[1], mean[2]),
                    format!("wind.gust_std_m_s={std}"),
                ],
            ));
        }
        if s.payload.enabled {
            for (k, factor) in PAYLOADS.into_iter().enumerate() {
                let m = round(s.payload.mass_kg * factor, 100.0);
                segments.push(segment(
                    format!("payload {m} kg, masses and cables randomized"),
                    2600 + 100 * k as u64,
                    24,
                    vec![
                        format!("payload.mass_kg={m}"),
                        "randomization.enabled=true".into(),
                    ],
                ));
            }
        }
        DataPlan {
            description: format!("the swing planner's data recipe for scenario `{}`", s.name),
            action_noise: 0.2,
            segments,
        }
    }

    /// Flies the plan into one dataset: each segment is `base` with the segment's overrides,
    /// flown by `mode` (pid, or teleop with `inputs`) with the segment's noise on the leader's
    /// stick, from its seeds; the segments are joined in order. `on_segment` hears of each one
    /// flown (its index and the dataset's rows), `on_step` of every control step.
    pub fn fly(
        &self,
        base: &Scenario,
        mode: Mode,
        inputs: &dyn Fn(u64, u64) -> Vec<OperatorInput>,
        on_segment: &mut dyn FnMut(usize, &PlanSegment, &Dataset),
        on_step: &mut dyn FnMut(),
    ) -> super::Result<Dataset> {
        let mut all: Option<Dataset> = None;
        for (n, segment) in self.segments.iter().enumerate() {
            let s = base.with_overrides(&segment.set).map_err(|e| {
                super::PetsError::Invalid(format!("segment {} ({}): {e}", n + 1, segment.label))
            })?;
            let modal = ModalController::new(&s, mode);
            let noise = self.noise_of(segment);
            let mut controller = Explore::new(modal, s.team.leader, noise, segment.seed);
            let mut builder = DatasetBuilder::new(&s);
            let seeds = segment.seed..segment.seed + segment.episodes;
            builder.fly(&s, &mut controller, seeds, inputs, on_step)?;
            let d = builder.finish();
            on_segment(n, segment, &d);
            match all.as_mut() {
                Some(a) => a.extend(&d)?,
                None => all = Some(d),
            }
        }
        all.ok_or_else(|| super::PetsError::Invalid("a data plan without segments".into()))
    }

    /// Control steps the plan flies in scenario `base` (for a progress bar).
    pub fn steps(&self, base: &Scenario) -> u64 {
        let per_episode = base.control_steps_per_episode();
        self.segments.iter().map(|s| s.episodes * per_episode).sum()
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
    fn the_recipe_for_the_default_scenario_is_the_shipped_models_plan() {
        let shipped = DataPlan::from_str(
            include_str!("../../assets/data/default_model.toml"),
            "default_model.toml",
        )
        .unwrap();
        let recipe = DataPlan::recipe(&Scenario::default());
        assert_eq!(recipe.action_noise, shipped.action_noise);
        assert_eq!(recipe.segments.len(), shipped.segments.len());
        for (r, s) in recipe.segments.iter().zip(&shipped.segments) {
            assert_eq!(
                (r.seed, r.episodes, r.action_noise),
                (s.seed, s.episodes, s.action_noise)
            );
            // The same scenario, whether the winds are written with their `enabled` or not.
            let base = Scenario::default();
            assert_eq!(
                base.with_overrides(&r.set).unwrap(),
                base.with_overrides(&s.set).unwrap(),
                "{}",
                r.label
            );
        }
        // A team without a payload has no payload segments; every recipe's scenario loads.
        let single =
            Scenario::from_toml_str(include_str!("../../scenarios/single.toml"), "single.toml")
                .unwrap();
        let recipe = DataPlan::recipe(&single);
        assert_eq!(recipe.segments.len(), 7);
        for seg in &recipe.segments {
            let s = single.with_overrides(&seg.set).unwrap();
            assert!(s.pid.reference_speed_m_s <= 3.0, "{}", seg.label);
        }
        // Rounded values are the nearest f32 to their decimal (regression: the quad's heavier
        // payload was written `payload.mass_kg=2.8899999`).
        let quad = Scenario::from_toml_str(include_str!("../../scenarios/quad.toml"), "quad.toml")
            .unwrap();
        let sets: Vec<String> = DataPlan::recipe(&quad)
            .segments
            .into_iter()
            .flat_map(|seg| seg.set)
            .collect();
        assert!(
            sets.contains(&"payload.mass_kg=2.89".to_string()),
            "{sets:?}"
        );
        assert!(sets.iter().all(|s| !s.contains("99999")), "{sets:?}");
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
