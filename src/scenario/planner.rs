//! The `[planner]` section: which planner the MPC flies in this scenario — a named preset and
//! the fields that differ from it. The same fields are `fly`'s planner flags (`--horizon 30` is
//! `--set planner.horizon=30`), so a setting is written once, as data; `pets::planner` turns
//! the preset and the fields into the planner's settings (`PlannerConfig::resolve`). A field
//! left out keeps the preset's value.

use serde::{Deserialize, Serialize};

/// A planner by name: the settings a comparison was measured with, one flag away.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum PlannerPreset {
    /// The swing planner (the default): iCEM over the leader's reference, tracked by the PID
    /// team's law (its own profile injected), 2 s horizon in knots of 5 steps, 1.5 s within
    /// 0.5 m of the goal, mean rollouts over 3 particles, the disturbance observer, the soft
    /// pendulum limit above the wind's lean. It plans against the scenario's `[reward]`, whose
    /// pendulum, approach, precision and terminal terms it was tuned with
    /// (`sweeps/swing_planner_near_goal.toml`, docs/experiments.md sessions 22–26).
    #[default]
    Swing,
    /// The planner before the swing planner (the default until 2026-12-25): CEM 40 × 2 over
    /// small corrections of the PID leader's stick, H = 15, P = 5, scored against the PID's
    /// moving reference.
    Residual,
    /// The thesis's planner: random shooting with uniform samples of the leader's stick itself,
    /// scored against the goal.
    Thesis,
}

impl PlannerPreset {
    /// The name as files and flags spell it.
    pub fn name(self) -> &'static str {
        match self {
            PlannerPreset::Swing => "swing",
            PlannerPreset::Residual => "residual",
            PlannerPreset::Thesis => "thesis",
        }
    }
}

/// How sequences are searched.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Optimizer {
    /// N uniform random sequences, keep the best (the thesis).
    Random,
    /// Cross-entropy method: a Gaussian refined towards its elites (the PETS paper).
    Cem,
    /// Improved CEM (Pinneri et al. 2020): colored noise along the horizon, elites kept across
    /// iterations and shifted into the next plan, a shrinking population, the mean tried in the
    /// last iteration, and the best sequence seen flown.
    Icem,
}

/// How particles move through the ensemble.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Propagation {
    /// A member drawn at random per particle and step.
    Ts1,
    /// A member fixed per particle for the whole horizon.
    TsInf,
}

/// The arithmetic of the network in the rollouts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Precision {
    /// f32 on the fixed-order kernel: the same bits on every x86-64 path.
    #[default]
    F32,
    /// bf16 weights and activations, f32 sums, on AMX (`pets::amx`): re-made bit for bit only
    /// on a CPU with AMX.
    Bf16,
}

/// The planner of a scenario (`[planner]`) or of a command line (the planner flags): a preset
/// and the fields that differ from it. Every field is optional; a command line's fields are laid
/// over the scenario's, and those over the preset's settings.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, clap::Args)]
#[serde(deny_unknown_fields)]
pub struct PlannerSection {
    /// The planner: swing (the default), residual (CEM corrections of the PID's stick, the
    /// default until 2026-12-25) or thesis (random shooting on the stick); the other fields
    /// change one setting of it.
    #[arg(long = "planner", value_enum)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preset: Option<PlannerPreset>,
    /// Optimizer.
    #[arg(long, value_enum)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub optimizer: Option<Optimizer>,
    /// Horizon H, control steps.
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub horizon: Option<usize>,
    /// Sequences N (random shooting) or population (CEM).
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sequences: Option<usize>,
    /// Particles P.
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub particles: Option<usize>,
    /// Trajectory sampling.
    #[arg(long, value_enum)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub propagation: Option<Propagation>,
    /// CEM elites.
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cem_elites: Option<usize>,
    /// CEM iterations.
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cem_iterations: Option<usize>,
    /// CEM smoothing α: each iteration's new mean and spread are α × the old plus (1 − α) ×
    /// the elites'.
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cem_alpha: Option<f32>,
    /// Score plans against a reference that moves from the payload toward the goal at this
    /// speed, m/s, as the PID leader follows one (residual and its presets: the scenario's
    /// `pid.reference_speed_m_s`); 0 scores against the goal itself (swing, thesis).
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference_speed: Option<f32>,
    /// The reference's acceleration limit, m/s² (default: the scenario's
    /// `pid.reference_accel_m_s2`).
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference_accel: Option<f32>,
    /// Integral action on the payload's error near the goal, 1/s, like the PID team's (clipped
    /// at the scenario's `pid.payload_correction_limit_m`); 0: none (every preset).
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub payload_ki: Option<f32>,
    /// The network's arithmetic in the rollouts: f32 (the same bits on every x86-64 CPU) or
    /// bf16 on AMX (faster; needs a CPU with AMX to make or re-make the plans).
    #[arg(long, value_enum)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub precision: Option<Precision>,
    /// Plan corrections on top of the PID team's leader law (its integrators held, its
    /// reference continued), starting with this spread of roll and pitch, stick units
    /// (residual: 0.01); 0 plans the leader's stick itself.
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub residual_tilt: Option<f32>,
    /// The starting spread of the throttle correction (residual: 0.01).
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub residual_throttle: Option<f32>,
    /// CEM/iCEM: draw the perturbations every this many control steps and interpolate between
    /// (1: every step; swing: 5).
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub knot_steps: Option<usize>,
    /// iCEM: exponent β of the noise's spectrum along the horizon (0 white, 2 smooth).
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub icem_beta: Option<f32>,
    /// iCEM: share of an iteration's elites kept into the next.
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub icem_keep: Option<f32>,
    /// iCEM: share of the last plan's elites shifted into the next plan.
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub icem_shift: Option<f32>,
    /// iCEM: the population shrinks by this factor per iteration.
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub icem_decay: Option<f32>,
    /// Put the PID team's own closed loop (no correction, or its own reference profile) into
    /// every population, so the plan is never worse than the PID under the model (swing: on).
    #[arg(long, num_args = 0..=1, default_missing_value = "true")]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inject_pid: Option<bool>,
    /// Score a sequence by its particles' mean return less this many standard deviations of
    /// them (0: the mean).
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub risk: Option<f32>,
    /// With corrections: their cost per unit of squared stick, summed over the horizon.
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub correction_weight: Option<f32>,
    /// With a planned reference: the cost per (m/s²)² of its accelerations' squared distance
    /// from the PID's own reference profile, summed over the horizon.
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference_weight: Option<f32>,
    /// Rollouts without the model's predicted spread: each particle follows its member's mean
    /// prediction (the particles differ only in their members; swing: on).
    #[arg(long, num_args = 0..=1, default_missing_value = "true")]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_rollouts: Option<bool>,
    /// Common random numbers: every sequence of a plan meets the same draws per particle.
    #[arg(long, num_args = 0..=1, default_missing_value = "true")]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub common_noise: Option<bool>,
    /// Plan the leader's reference (its acceleration, within this spread of m/s² to start
    /// with) instead of its stick; the PID team's law tracks it (swing: 0.5; 0: off).
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plan_reference: Option<f32>,
    /// With a planned reference: the vertical spread, m/s² (default: half the horizontal).
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plan_reference_vertical: Option<f32>,
    /// With a planned reference: planned accelerations are clipped to ± this, m/s² (2).
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plan_reference_max_accel: Option<f32>,
    /// With a planned reference: the planned reference's top speed, m/s (3).
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plan_reference_max_speed: Option<f32>,
    /// Offset-free MPC: estimate what the model misses (the gust of the moment) from each
    /// step's prediction error, averaged with this weight per step, and add it to the imagined
    /// velocities (swing: 0.1; 0: off).
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub disturbance_gain: Option<f32>,
    /// With the observer: the estimate fades along the horizon with this time constant, s
    /// (0: held constant; 2).
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub disturbance_hold_s: Option<f32>,
    /// Within `near_goal_radius` of the goal, roll out only this many steps of the horizon
    /// (swing: 30; 0: off, the whole horizon always).
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub near_goal_horizon: Option<usize>,
    /// With the near-goal horizon: the carried point's distance from the goal within which it
    /// applies, m (swing: 0.5; 1 when only the horizon is given).
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub near_goal_radius: Option<f32>,
    /// Raise the soft pendulum limit by the payload's static lean in the wind, averaged with
    /// this weight per step while it holds near the goal (swing: 0.01; 0: off).
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lean_limit: Option<f32>,
    /// Planner version: 3 (the plans of recordings made before version 4), 4 (before version
    /// 5), 5 (the default: the f32 network's SiLU with a shorter exp and fused multiply-adds).
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub planner_version: Option<u32>,
}

/// Lays `top`'s fields over `base`'s, field by field (`None` keeps `base`'s).
macro_rules! lay_fields {
    ($base:ident, $top:ident: $($field:ident),* $(,)?) => {
        PlannerSection { $($field: $top.$field.or($base.$field)),* }
    };
}

impl PlannerSection {
    /// Whether no field is set (the section is left out of a stored scenario then).
    pub fn is_empty(&self) -> bool {
        *self == PlannerSection::default()
    }

    /// The preset named here, or the default (swing).
    pub fn preset_or_default(&self) -> PlannerPreset {
        self.preset.unwrap_or_default()
    }

    /// This section with `top`'s fields laid over it: a command line over a scenario's section.
    pub fn overlaid_with(&self, top: &PlannerSection) -> PlannerSection {
        let base = self;
        lay_fields!(base, top: preset, optimizer, horizon, sequences, particles, propagation,
            cem_elites, cem_iterations, cem_alpha, reference_speed, reference_accel, payload_ki,
            precision, residual_tilt, residual_throttle, knot_steps, icem_beta, icem_keep,
            icem_shift, icem_decay, inject_pid, risk, correction_weight, reference_weight,
            mean_rollouts, common_noise, plan_reference, plan_reference_vertical,
            plan_reference_max_accel, plan_reference_max_speed, disturbance_gain,
            disturbance_hold_s, near_goal_horizon, near_goal_radius, lean_limit, planner_version)
    }

    /// The ranges a field can be checked in alone (how fields combine is the planner's to
    /// check when it is built); on failure (dotted field, message).
    pub fn validate(&self) -> Result<(), (String, String)> {
        let err = |field: &str, message: String| Err((format!("planner.{field}"), message));
        let counts = [
            ("horizon", self.horizon),
            ("sequences", self.sequences),
            ("particles", self.particles),
            ("cem_elites", self.cem_elites),
            ("cem_iterations", self.cem_iterations),
            ("knot_steps", self.knot_steps),
        ];
        for (field, v) in counts {
            if v == Some(0) {
                return err(field, "must be at least 1".into());
            }
        }
        let non_negative = [
            ("cem_alpha", self.cem_alpha),
            ("reference_speed", self.reference_speed),
            ("reference_accel", self.reference_accel),
            ("payload_ki", self.payload_ki),
            ("residual_tilt", self.residual_tilt),
            ("residual_throttle", self.residual_throttle),
            ("risk", self.risk),
            ("correction_weight", self.correction_weight),
            ("reference_weight", self.reference_weight),
            ("plan_reference", self.plan_reference),
            ("plan_reference_vertical", self.plan_reference_vertical),
            ("disturbance_gain", self.disturbance_gain),
            ("disturbance_hold_s", self.disturbance_hold_s),
            ("lean_limit", self.lean_limit),
        ];
        for (field, v) in non_negative {
            if let Some(v) = v {
                if !(v.is_finite() && v >= 0.0) {
                    return err(field, format!("must be zero or positive, got {v}"));
                }
            }
        }
        let positive = [
            ("plan_reference_max_accel", self.plan_reference_max_accel),
            ("plan_reference_max_speed", self.plan_reference_max_speed),
            ("near_goal_radius", self.near_goal_radius),
            ("icem_decay", self.icem_decay),
        ];
        for (field, v) in positive {
            if let Some(v) = v {
                if !(v.is_finite() && v > 0.0) {
                    return err(field, format!("must be a positive number, got {v}"));
                }
            }
        }
        if let Some(a) = self.cem_alpha.filter(|a| *a >= 1.0) {
            return err("cem_alpha", format!("must be below 1, got {a}"));
        }
        for (field, v) in [
            ("icem_keep", self.icem_keep),
            ("icem_shift", self.icem_shift),
        ] {
            if let Some(v) = v.filter(|v| !(0.0..=1.0).contains(v)) {
                return err(field, format!("must be a share in [0, 1], got {v}"));
            }
        }
        if let Some(b) = self.icem_beta.filter(|b| !b.is_finite()) {
            return err("icem_beta", format!("must be finite, got {b}"));
        }
        if let Some(g) = self.disturbance_gain.filter(|g| *g > 1.0) {
            return err("disturbance_gain", format!("must be in [0, 1], got {g}"));
        }
        if let Some(g) = self.lean_limit.filter(|g| *g > 1.0) {
            return err("lean_limit", format!("must be in [0, 1], got {g}"));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_command_line_is_laid_over_a_scenario_field_by_field() {
        let scenario = PlannerSection {
            preset: Some(PlannerPreset::Swing),
            horizon: Some(50),
            lean_limit: Some(0.02),
            ..PlannerSection::default()
        };
        let flags = PlannerSection {
            horizon: Some(20),
            mean_rollouts: Some(false),
            ..PlannerSection::default()
        };
        let both = scenario.overlaid_with(&flags);
        assert_eq!(both.preset, Some(PlannerPreset::Swing));
        assert_eq!(both.horizon, Some(20));
        assert_eq!(both.lean_limit, Some(0.02));
        assert_eq!(both.mean_rollouts, Some(false));
        assert_eq!(both.particles, None);
        assert!(PlannerSection::default().is_empty() && !both.is_empty());
        assert_eq!(
            PlannerSection::default().preset_or_default(),
            PlannerPreset::Swing
        );
    }

    #[test]
    fn a_field_out_of_range_is_named() {
        let bad = |s: PlannerSection| s.validate().unwrap_err();
        let e = bad(PlannerSection {
            horizon: Some(0),
            ..PlannerSection::default()
        });
        assert_eq!(e.0, "planner.horizon");
        let e = bad(PlannerSection {
            disturbance_gain: Some(-0.1),
            ..PlannerSection::default()
        });
        assert_eq!(e.0, "planner.disturbance_gain");
        assert!(e.1.contains("-0.1"), "{}", e.1);
        let e = bad(PlannerSection {
            icem_keep: Some(1.5),
            ..PlannerSection::default()
        });
        assert_eq!(e.0, "planner.icem_keep");
        let e = bad(PlannerSection {
            near_goal_radius: Some(0.0),
            ..PlannerSection::default()
        });
        assert_eq!(e.0, "planner.near_goal_radius");
        assert!(PlannerSection::default().validate().is_ok());
    }
}
