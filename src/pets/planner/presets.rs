//! The planner a scenario flies: a named preset ([`PlannerPreset`]) with the scenario's
//! `[planner]` fields laid over it, then a command line's (`PlannerConfig::resolve`). Every
//! field changes one setting, as `--set` changes one scenario field; those with an "off" value
//! (0) remove their part.

use super::config::*;
use crate::scenario::Scenario;

/// The swing planner's planned reference: the search's starting spread of 0.5 m/s²
/// horizontally, half that vertically, clipped at 2 m/s² and 3 m/s.
pub const SWING_REFERENCE_PLAN: ReferencePlan = ReferencePlan {
    spread_m_s2: 0.5,
    vertical_spread_m_s2: 0.25,
    max_accel_m_s2: 2.0,
    max_speed_m_s: 3.0,
};

/// What a planned reference is clipped to when a command line turns one on (as the flags did
/// before presets): the swing planner's 2 m/s², 3 m/s.
const PLANNED_REFERENCE_LIMITS: (f32, f32) = (
    SWING_REFERENCE_PLAN.max_accel_m_s2,
    SWING_REFERENCE_PLAN.max_speed_m_s,
);

/// The observer's hold when only its gain is given, s.
const DEFAULT_DISTURBANCE_HOLD_S: f32 = 2.0;

/// The near-goal radius when only the near-goal horizon is given, m.
const DEFAULT_NEAR_GOAL_RADIUS_M: f32 = 1.0;

impl PlannerConfig {
    /// A preset's settings for scenario `s`, before any field of a `[planner]` section or a
    /// command line.
    pub fn preset(preset: PlannerPreset, s: &Scenario, seed: u64) -> PlannerConfig {
        match preset {
            // `sweeps/swing_planner_near_goal.toml`'s planner flags, measured on 20 unseen seeds
            // of default, windy, heavy and single_payload (docs/experiments.md, session 25).
            PlannerPreset::Swing => PlannerConfig {
                seed,
                optimizer: Optimizer::Icem,
                horizon: 40,
                particles: 3,
                knot_steps: 5,
                inject_base: true,
                sample_noise: false,
                reference_plan: Some(SWING_REFERENCE_PLAN),
                disturbance: Some(DisturbanceObserver {
                    gain: 0.1,
                    hold_s: DEFAULT_DISTURBANCE_HOLD_S,
                }),
                near_goal: Some(NearGoalHorizon {
                    radius_m: 0.5,
                    horizon: 30,
                }),
                lean_limit: Some(LeanLimit { gain: 0.01 }),
                ..PlannerConfig::default()
            },
            PlannerPreset::Residual => PlannerConfig::for_scenario(s, seed),
            // Uniform random sequences of the stick (the thesis, §3.3.3), scored against the
            // goal; 200 sequences × 5 particles × 15 steps plans within the live period.
            PlannerPreset::Thesis => PlannerConfig {
                seed,
                optimizer: Optimizer::Random,
                sequences: 200,
                ..PlannerConfig::default()
            },
        }
    }

    /// The planner scenario `s` flies with `flags` (a command line's planner fields; empty for
    /// none): the preset named by the flags or else the scenario's `[planner]` (else swing),
    /// the scenario's fields laid over it, then the flags'.
    pub fn resolve(s: &Scenario, flags: &PlannerSection, seed: u64) -> PlannerConfig {
        let fields = s.planner.overlaid_with(flags);
        let mut cfg = PlannerConfig::preset(fields.preset_or_default(), s, seed);
        cfg.apply(&fields, s);
        cfg
    }

    /// Sets the fields `f` gives (each one setting; "off" values remove their part).
    pub fn apply(&mut self, f: &PlannerSection, s: &Scenario) {
        macro_rules! set {
            ($($field:ident => $target:ident),* $(,)?) => {
                $(if let Some(v) = f.$field { self.$target = v; })*
            };
        }
        set!(optimizer => optimizer, horizon => horizon, sequences => sequences,
            particles => particles, propagation => propagation, cem_elites => elites,
            cem_iterations => iterations, cem_alpha => alpha, precision => precision,
            knot_steps => knot_steps, inject_pid => inject_base, risk => risk,
            correction_weight => correction_weight, reference_weight => reference_weight,
            common_noise => common_noise, planner_version => version);
        if let Some(v) = f.mean_rollouts {
            self.sample_noise = !v;
        }
        macro_rules! set_icem {
            ($($field:ident => $target:ident),* $(,)?) => {
                $(if let Some(v) = f.$field { self.icem.$target = v; })*
            };
        }
        set_icem!(icem_beta => noise_beta, icem_keep => keep_elites, icem_shift => shift_elites,
            icem_decay => population_decay);
        // The moving reference plans are scored against.
        match f.reference_speed {
            Some(v) if v <= 0.0 => self.reference = None,
            Some(speed_m_s) => {
                let accel_m_s2 = self
                    .reference
                    .map_or(s.pid.reference_accel_m_s2, |r| r.accel_m_s2);
                self.reference = Some(ReferenceLimits {
                    speed_m_s,
                    accel_m_s2,
                });
            }
            None => {}
        }
        if let (Some(a), Some(r)) = (f.reference_accel, self.reference.as_mut()) {
            r.accel_m_s2 = a;
        }
        if let Some(ki) = f.payload_ki {
            let limit_m = s.pid.payload_correction_limit_m;
            self.integral = (ki > 0.0 && limit_m > 0.0).then_some(IntegralGain { ki, limit_m });
        }
        // What is planned: corrections of the PID's stick, its reference, or the stick itself.
        // Turning one on turns the other off (a planner plans one of them).
        match f.residual_tilt {
            Some(v) if v <= 0.0 => self.residual = None,
            Some(tilt) => {
                let throttle = self.residual.unwrap_or(DEFAULT_RESIDUAL).throttle;
                self.residual = Some(ResidualSpread { tilt, throttle });
                if f.plan_reference.is_none() {
                    self.reference_plan = None;
                }
            }
            None => {}
        }
        if let (Some(t), Some(r)) = (f.residual_throttle, self.residual.as_mut()) {
            r.throttle = t;
        }
        match f.plan_reference {
            Some(v) if v <= 0.0 => self.reference_plan = None,
            Some(spread_m_s2) => {
                let (max_accel_m_s2, max_speed_m_s) =
                    self.reference_plan.map_or(PLANNED_REFERENCE_LIMITS, |r| {
                        (r.max_accel_m_s2, r.max_speed_m_s)
                    });
                self.reference_plan = Some(ReferencePlan {
                    spread_m_s2,
                    vertical_spread_m_s2: 0.5 * spread_m_s2,
                    max_accel_m_s2,
                    max_speed_m_s,
                });
                self.residual = None;
            }
            None => {}
        }
        if let Some(r) = self.reference_plan.as_mut() {
            if let Some(v) = f.plan_reference_vertical {
                r.vertical_spread_m_s2 = v;
            }
            if let Some(v) = f.plan_reference_max_accel {
                r.max_accel_m_s2 = v;
            }
            if let Some(v) = f.plan_reference_max_speed {
                r.max_speed_m_s = v;
            }
        }
        match f.disturbance_gain {
            Some(g) if g <= 0.0 => self.disturbance = None,
            Some(gain) => {
                let hold_s = self
                    .disturbance
                    .map_or(DEFAULT_DISTURBANCE_HOLD_S, |d| d.hold_s);
                self.disturbance = Some(DisturbanceObserver { gain, hold_s });
            }
            None => {}
        }
        if let (Some(h), Some(d)) = (f.disturbance_hold_s, self.disturbance.as_mut()) {
            d.hold_s = h;
        }
        match f.near_goal_horizon {
            Some(0) => self.near_goal = None,
            Some(horizon) => {
                let radius_m = self
                    .near_goal
                    .map_or(DEFAULT_NEAR_GOAL_RADIUS_M, |n| n.radius_m);
                self.near_goal = Some(NearGoalHorizon { radius_m, horizon });
            }
            None => {}
        }
        if let (Some(r), Some(n)) = (f.near_goal_radius, self.near_goal.as_mut()) {
            n.radius_m = r;
        }
        // A preset's near-goal horizon that a shorter horizon leaves nothing to shorten goes
        // (`--horizon 20` on the swing planner); one asked for past the horizon is refused
        // when the planner is built.
        if let (None, Some(n)) = (f.near_goal_horizon, self.near_goal) {
            if n.horizon >= self.horizon {
                self.near_goal = None;
            }
        }
        if let Some(gain) = f.lean_limit {
            self.lean_limit = (gain > 0.0).then_some(LeanLimit { gain });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The flags of `sweeps/swing_planner_near_goal.toml` (the measured swing planner).
    fn spec_flags() -> PlannerSection {
        PlannerSection {
            optimizer: Some(Optimizer::Icem),
            horizon: Some(40),
            knot_steps: Some(5),
            inject_pid: Some(true),
            plan_reference: Some(0.5),
            reference_speed: Some(0.0),
            mean_rollouts: Some(true),
            particles: Some(3),
            disturbance_gain: Some(0.1),
            disturbance_hold_s: Some(2.0),
            near_goal_horizon: Some(30),
            near_goal_radius: Some(0.5),
            lean_limit: Some(0.01),
            ..PlannerSection::default()
        }
    }

    #[test]
    fn the_swing_preset_is_the_measured_spec_and_the_default() {
        let s = Scenario::default();
        let swing = PlannerConfig::preset(PlannerPreset::Swing, &s, 9);
        // The spec's flags on top of the planner that was the default when it was measured.
        let flags = PlannerSection {
            preset: Some(PlannerPreset::Residual),
            ..spec_flags()
        };
        assert_eq!(PlannerConfig::resolve(&s, &flags, 9), swing);
        // With no flags, and with the spec's flags again on top of it: the same.
        assert_eq!(
            PlannerConfig::resolve(&s, &PlannerSection::default(), 9),
            swing
        );
        assert_eq!(PlannerConfig::resolve(&s, &spec_flags(), 9), swing);
        assert_eq!(swing.residual, None);
        assert_eq!(swing.reference, None);
        assert_eq!(swing.integral, None);
    }

    #[test]
    fn the_residual_preset_is_the_planner_that_was_the_default() {
        let s = Scenario::default();
        let flags = PlannerSection {
            preset: Some(PlannerPreset::Residual),
            ..PlannerSection::default()
        };
        let residual = PlannerConfig::resolve(&s, &flags, 3);
        assert_eq!(residual, PlannerConfig::for_scenario(&s, 3));
        assert_eq!(residual.residual, Some(DEFAULT_RESIDUAL));
        assert_eq!(
            residual.reference.map(|r| (r.speed_m_s, r.accel_m_s2)),
            Some((s.pid.reference_speed_m_s, s.pid.reference_accel_m_s2))
        );
        let thesis = PlannerConfig::resolve(
            &s,
            &PlannerSection {
                preset: Some(PlannerPreset::Thesis),
                ..PlannerSection::default()
            },
            3,
        );
        assert_eq!(thesis.optimizer, Optimizer::Random);
        assert_eq!((thesis.residual, thesis.reference_plan), (None, None));
        assert_eq!(thesis.reference, None);
    }

    #[test]
    fn a_scenario_section_is_laid_over_its_preset_and_flags_over_both() {
        let s = Scenario::default()
            .with_overrides(&["planner.horizon=50".into(), "planner.lean_limit=0".into()])
            .unwrap();
        let cfg = PlannerConfig::resolve(&s, &PlannerSection::default(), 1);
        assert_eq!(cfg.horizon, 50);
        assert_eq!(cfg.lean_limit, None);
        assert_eq!(cfg.optimizer, Optimizer::Icem);
        let flags = PlannerSection {
            horizon: Some(35),
            near_goal_radius: Some(0.8),
            disturbance_hold_s: Some(0.0),
            ..PlannerSection::default()
        };
        let cfg = PlannerConfig::resolve(&s, &flags, 1);
        assert_eq!(cfg.horizon, 35);
        assert_eq!(
            cfg.near_goal.map(|n| (n.horizon, n.radius_m)),
            Some((30, 0.8))
        );
        assert_eq!(
            cfg.disturbance.map(|d| (d.gain, d.hold_s)),
            Some((0.1, 0.0))
        );
        assert_eq!(cfg.lean_limit, None);
        // A preset from the command line keeps the scenario's fields.
        let residual = PlannerConfig::resolve(
            &s,
            &PlannerSection {
                preset: Some(PlannerPreset::Residual),
                ..PlannerSection::default()
            },
            1,
        );
        assert_eq!((residual.optimizer, residual.horizon), (Optimizer::Cem, 50));
    }

    #[test]
    fn planning_corrections_or_the_reference_turns_the_other_off() {
        let s = Scenario::default();
        let corrections = PlannerConfig::resolve(
            &s,
            &PlannerSection {
                residual_tilt: Some(0.05),
                ..PlannerSection::default()
            },
            1,
        );
        assert_eq!(corrections.reference_plan, None);
        assert_eq!(
            corrections.residual,
            Some(ResidualSpread {
                tilt: 0.05,
                throttle: DEFAULT_RESIDUAL.throttle
            })
        );
        let reference = PlannerConfig::resolve(
            &s,
            &PlannerSection {
                preset: Some(PlannerPreset::Residual),
                plan_reference: Some(1.0),
                plan_reference_max_speed: Some(2.5),
                ..PlannerSection::default()
            },
            1,
        );
        assert_eq!(reference.residual, None);
        assert_eq!(
            reference.reference_plan,
            Some(ReferencePlan {
                spread_m_s2: 1.0,
                vertical_spread_m_s2: 0.5,
                max_accel_m_s2: 2.0,
                max_speed_m_s: 2.5
            })
        );
        let stick = PlannerConfig::resolve(
            &s,
            &PlannerSection {
                preset: Some(PlannerPreset::Residual),
                residual_tilt: Some(0.0),
                ..PlannerSection::default()
            },
            1,
        );
        assert_eq!((stick.residual, stick.reference_plan), (None, None));
        // Off values remove their parts.
        let off = PlannerConfig::resolve(
            &s,
            &PlannerSection {
                plan_reference: Some(0.0),
                disturbance_gain: Some(0.0),
                near_goal_horizon: Some(0),
                payload_ki: Some(0.0),
                ..PlannerSection::default()
            },
            1,
        );
        assert_eq!(off.reference_plan, None);
        assert_eq!(off.disturbance, None);
        assert_eq!(off.near_goal, None);
        assert_eq!(off.integral, None);
        // A horizon at or below the preset's near-goal horizon leaves nothing to shorten.
        let short = PlannerConfig::resolve(
            &s,
            &PlannerSection {
                horizon: Some(30),
                ..PlannerSection::default()
            },
            1,
        );
        assert_eq!((short.horizon, short.near_goal), (30, None));
        let asked = PlannerSection {
            horizon: Some(20),
            near_goal_horizon: Some(25),
            ..PlannerSection::default()
        };
        let asked = PlannerConfig::resolve(&s, &asked, 1);
        assert_eq!(asked.near_goal.map(|n| n.horizon), Some(25));
    }
}
