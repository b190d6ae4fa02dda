//! The planner's settings ([`PlannerConfig`]) and their parts: the optimizer, the
//! propagation, iCEM's, the planned reference's, the corrections', the versions and defaults.
//! A recording stores them (serde), so every field added keeps the old plans' meaning.

use crate::control::pid::Reference;
use crate::scenario::Scenario;
use rapier3d::glamx::Vec3;
use serde::{Deserialize, Serialize};

pub use crate::scenario::{Optimizer, PlannerPreset, PlannerSection, Precision, Propagation};

/// Planner settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlannerConfig {
    /// Optimizer.
    pub optimizer: Optimizer,
    /// Horizon H, control steps.
    pub horizon: usize,
    /// Sequences N (random shooting) or population (CEM).
    pub sequences: usize,
    /// Particles P per sequence.
    pub particles: usize,
    /// Trajectory sampling.
    pub propagation: Propagation,
    /// CEM elites.
    pub elites: usize,
    /// CEM iterations.
    pub iterations: usize,
    /// CEM smoothing: new = α·old + (1 − α)·elites.
    pub alpha: f32,
    /// Seed of the planner's random stream.
    pub seed: u64,
    /// Threads the rollouts are split over (0: every core). Not recorded: a plan is the same
    /// bits for any count.
    #[serde(skip)]
    pub threads: usize,
    /// Live flight: CEM stops refining when one more iteration would end past this many
    /// seconds from the start of the plan, and returns the best plan so far (at least one
    /// iteration). How many iterations ran is recorded with every step, and a replay runs
    /// exactly that many, so the deadline never breaks replay. `None`: every iteration.
    #[serde(skip)]
    pub deadline_s: Option<f32>,
    /// In live flight, the share of the control period a plan may take (the rest is for the
    /// physics, recording and publishing): `deadline_s` is this × the period.
    #[serde(skip, default = "default_live_share")]
    pub live_share: f32,
    /// The planner's arithmetic and random streams (see [`PLANNER_VERSION`]); a recording made
    /// before the field existed reads as version 1.
    #[serde(default = "first_version")]
    pub version: u32,
    /// Score the imagined carried point against a moving reference instead of the goal: a point
    /// that starts at the carried point when the controller starts and moves toward the goal at
    /// ≤ `speed` m/s and ≤ `accel` m/s² (the PID leader's kind of reference,
    /// `control::pid::Reference`), advanced once per control step; each step of the horizon is
    /// scored against its continuation, and the leader's slot follows it. `None`: the goal.
    #[serde(default)]
    pub reference: Option<ReferenceLimits>,
    /// The network's arithmetic (recordings made before the field existed are f32).
    #[serde(default)]
    pub precision: Precision,
    /// Integral action on the carried point, as the PID team has: near the goal (within
    /// 1.5 m) the observed error is integrated once per control step and the point the plans
    /// aim at moves by it, so a bias of the model or a steady disturbance is taken out.
    /// `None`: none.
    #[serde(default)]
    pub integral: Option<IntegralGain>,
    /// Plan corrections on top of the PID team's leader law instead of the leader's stick
    /// itself: in every imagined step the leader flies its PID law (`TeamController`, the
    /// integrators held at their present values, the reference continued) plus the planned
    /// correction, and the real leader flies the real PID plus the plan's first correction.
    /// The values are CEM's starting spread of the corrections. `None`: the stick itself.
    #[serde(default)]
    pub residual: Option<ResidualSpread>,
    /// iCEM and knots (version 4): the perturbations are drawn at every `knot_steps`-th step
    /// of the horizon and interpolated linearly between, so a long horizon is searched over few
    /// values (1: a value per step).
    #[serde(default = "one")]
    pub knot_steps: usize,
    /// iCEM's settings ([`Optimizer::Icem`]).
    #[serde(default)]
    pub icem: IcemConfig,
    /// With `residual`: the PID team's own closed loop (no correction) is a member of every
    /// plan's population, so the plan flown is never worse than the PID team's under the
    /// model (with iCEM, which flies the best sequence it saw).
    #[serde(default)]
    pub inject_base: bool,
    /// A sequence's score is the mean of its particles' returns less this many standard
    /// deviations of them (0: the mean, as PETS): plans the ensemble disagrees on lose.
    #[serde(default)]
    pub risk: f32,
    /// Corrections (`residual`) cost this × the sum over the horizon of their squared roll,
    /// pitch and throttle (stick units): the PID team's own closed loop is preferred unless the
    /// model promises more than that.
    #[serde(default)]
    pub correction_weight: f32,
    /// With a planned reference: a sequence costs this × the sum over the horizon of its
    /// accelerations' squared distance from the PID's own reference profile, per (m/s²)²:
    /// where the model sees next to nothing to gain (the payload at the goal), the PID's calm
    /// profile is flown rather than whichever random sequence the search found a hair better
    /// (whose jitter shakes the payload).
    #[serde(default)]
    pub reference_weight: f32,
    /// Whether a particle's step adds a draw of the model's predicted spread (PETS, the
    /// default) or follows its member's mean prediction alone (deterministic rollouts: the
    /// particles differ only in their members, and a plan cannot be chosen for the luck of its
    /// draws).
    #[serde(default = "yes")]
    pub sample_noise: bool,
    /// Common random numbers: every sequence of a plan meets the same draws for its particle k
    /// (keyed by plan, step and particle, not by row and iteration), so two sequences differ
    /// only by their actions. Measured worse (docs/experiments.md, 2026-12-17): with few
    /// particles the search answers the particular draws, which change at every plan.
    #[serde(default)]
    pub common_noise: bool,
    /// Plan the leader's reference instead of its stick (version 4): each planned step is the
    /// reference's acceleration (world x, y, z in the plan's roll, pitch and throttle places,
    /// m/s²), integrated into a reference the leader's PID law tracks, the acceleration added
    /// as feed-forward — in every imagined step and in flight. The PID's own reference profile
    /// is the injected sequence (`inject_base`). `None`: the stick or its correction.
    #[serde(default)]
    pub reference_plan: Option<ReferencePlan>,
    /// Offset-free MPC: estimate what the model misses (the gust of the moment, the model's
    /// own bias where the team is) from the last step's prediction error and add it to every
    /// imagined step's velocities. Learned model only. `None`: the model alone.
    #[serde(default)]
    pub disturbance: Option<DisturbanceObserver>,
    /// A shorter horizon near the goal: while the carried point (as observed) is within
    /// `radius_m` of the goal, the rollouts stop after `horizon` steps (the terminal cost at
    /// that step). A long horizon sees the braking coming; at the goal its far steps are mostly
    /// the model's error in the gusts, which shakes the hold. `None`: the whole horizon always.
    #[serde(default)]
    pub near_goal: Option<NearGoalHorizon>,
    /// The soft pendulum limit rises by the payload's static lean in the wind, as observed
    /// while it holds (within [`LEAN_HOLD_RADIUS_M`] of the goal, slower than
    /// [`LEAN_HOLD_SPEED_M_S`]): an exponential average of the direction from the drones'
    /// centroid to the payload. A steady wind leans the hanging payload (≈ 2° at 3 m/s) and
    /// that lean is no swing. `None`: the limit as configured.
    #[serde(default)]
    pub lean_limit: Option<LeanLimit>,
}

/// Where the payload's lean is averaged ([`PlannerConfig::lean_limit`]): this near the goal, m.
pub const LEAN_HOLD_RADIUS_M: f32 = 1.0;
/// And slower than this, m/s.
pub const LEAN_HOLD_SPEED_M_S: f32 = 0.3;

/// The settings of [`PlannerConfig::lean_limit`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LeanLimit {
    /// The average's weight of each observed step, (0, 1]: 0.01 remembers about 5 s at 20 Hz.
    pub gain: f32,
}

/// The settings of [`PlannerConfig::near_goal`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NearGoalHorizon {
    /// Within this distance of the goal, m.
    pub radius_m: f32,
    /// The rollouts' steps there (1 ..= the horizon).
    pub horizon: usize,
}

/// The settings of [`PlannerConfig::disturbance`]: each body's velocity residual (observed
/// change less the ensemble's mean prediction, per control step) is smoothed by an exponential
/// average, and the imagined steps add it, fading along the horizon.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DisturbanceObserver {
    /// The average's weight of each new residual, (0, 1]: 0.05 remembers about a second at
    /// 20 Hz (the residual of one step is mostly sensor noise).
    pub gain: f32,
    /// The forecast's time constant, s: the estimate fades as exp(−t/hold_s) along the
    /// horizon, as an Ornstein–Uhlenbeck gust's expectation does (0: held constant).
    pub hold_s: f32,
}

impl DisturbanceObserver {
    /// What survives of the estimate after `t` control steps of `dt_s`.
    pub fn fade(&self, t: usize, dt_s: f32) -> f32 {
        if self.hold_s <= 0.0 {
            1.0
        } else {
            libm::expf(-(t as f32) * dt_s / self.hold_s)
        }
    }
}

/// The settings of [`PlannerConfig::reference_plan`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReferencePlan {
    /// The search's starting spread of the horizontal accelerations, m/s².
    pub spread_m_s2: f32,
    /// ... and of the vertical, m/s².
    pub vertical_spread_m_s2: f32,
    /// Planned accelerations are clipped to ± this per axis, m/s².
    pub max_accel_m_s2: f32,
    /// The planned reference's speed is clipped to this, m/s.
    pub max_speed_m_s: f32,
}

impl ReferencePlan {
    /// The reference one control step of `dt_s` on from `r` with acceleration `a`: the
    /// velocity first (clipped to the top speed), then the position, as `Reference::advance`
    /// moves.
    pub fn advance(&self, r: &Reference, a: Vec3, dt_s: f32) -> Reference {
        let velocity_m_s = (r.velocity_m_s + a * dt_s).clamp_length_max(self.max_speed_m_s);
        Reference {
            position_m: r.position_m + velocity_m_s * dt_s,
            velocity_m_s,
        }
    }
}

fn yes() -> bool {
    true
}

fn one() -> usize {
    1
}

/// The settings of [`Optimizer::Icem`] (the defaults are the iCEM paper's).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct IcemConfig {
    /// Exponent β of the noise's power spectrum along the horizon, 1/f^β (0: white; 2: the
    /// smooth noise of the paper).
    pub noise_beta: f32,
    /// Share of an iteration's elites put into the next iteration's population.
    pub keep_elites: f32,
    /// Share of the last plan's elites, shifted one step, put into the first population.
    pub shift_elites: f32,
    /// Population of iteration i: `sequences` / γ^i (at least twice the elites).
    pub population_decay: f32,
}

impl Default for IcemConfig {
    fn default() -> Self {
        IcemConfig {
            noise_beta: 2.0,
            keep_elites: 0.3,
            shift_elites: 0.2,
            population_decay: 1.25,
        }
    }
}

/// The default planner's spread of corrections (docs/experiments.md, 2026-12-16: 0.01 to 0.2
/// tried; the larger, the more the CEM's sampling noise shows in the flight).
pub const DEFAULT_RESIDUAL: ResidualSpread = ResidualSpread {
    tilt: 0.01,
    throttle: 0.01,
};

/// The starting spread of [`PlannerConfig::residual`]'s corrections, stick units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ResidualSpread {
    /// Roll and pitch.
    pub tilt: f32,
    /// Throttle.
    pub throttle: f32,
}

/// Gain and limit of [`PlannerConfig::integral`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct IntegralGain {
    /// Correction per second per metre of error, 1/s.
    pub ki: f32,
    /// The correction is clipped to this length, m.
    pub limit_m: f32,
}

/// Speed and acceleration limits of [`PlannerConfig::reference`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReferenceLimits {
    /// m/s.
    pub speed_m_s: f32,
    /// m/s².
    pub accel_m_s2: f32,
}

/// Version of the planner's arithmetic and random streams. 1: single thread, gemm forward,
/// one sequential ChaCha stream. 2: the fixed-order kernel and counter-based streams per row,
/// the same bits on any thread count and kernel path. 3: the imagined team's formation law and
/// reward in lanes (`pets::imagined`, polynomial trigonometry) and the log-variance bound with
/// one exp. 4: settings version 3 did not have (iCEM, knots, the injected PID, the terminal
/// cost, risk, mean rollouts, common random numbers), each off by default, so a version 3
/// plan is still made (and replayed) bit for bit; a build of version 3 refuses version 4
/// settings instead of ignoring what it does not know. 5: the f32 network's SiLU with a shorter
/// exp polynomial and fused multiply-adds (`fastmath::silu_fma`; 17 % of a CEM plan on a Zen 1
/// was the old SiLU), everything else as 4.
pub const PLANNER_VERSION: u32 = 5;

/// The version plans are made with unless asked for another (the shipped models were learned
/// with it in their loop: their commands fly the default planner).
pub const DEFAULT_PLANNER_VERSION: u32 = 5;

/// The oldest planner version this build still plans with, bit for bit.
pub const OLDEST_PLANNER_VERSION: u32 = 3;

fn first_version() -> u32 {
    1
}

/// The share of the control period a live plan may take by default.
pub const DEFAULT_LIVE_SHARE: f32 = 0.8;

fn default_live_share() -> f32 {
    DEFAULT_LIVE_SHARE
}

impl PlannerConfig {
    /// The deadline of live flight at `speed`× real time: `live_share` of the control period.
    pub fn live_deadline_s(&self, control_dt_s: f32, speed: f32) -> f32 {
        self.live_share * control_dt_s / speed
    }
}

impl Default for PlannerConfig {
    /// The live planner's settings (the CLI's defaults are these): CEM 40 × 2 iterations with
    /// 5 elites, H = 15, P = 5, scored against the goal (see [`PlannerConfig::for_scenario`]).
    fn default() -> Self {
        PlannerConfig {
            optimizer: Optimizer::Cem,
            horizon: 15,
            sequences: 40,
            particles: 5,
            propagation: Propagation::TsInf,
            elites: 5,
            iterations: 2,
            alpha: 0.1,
            seed: 1,
            threads: 0,
            deadline_s: None,
            live_share: DEFAULT_LIVE_SHARE,
            version: DEFAULT_PLANNER_VERSION,
            reference: None,
            precision: Precision::F32,
            integral: None,
            residual: None,
            knot_steps: 1,
            icem: IcemConfig::default(),
            inject_base: false,
            risk: 0.0,
            correction_weight: 0.0,
            reference_weight: 0.0,
            sample_noise: true,
            common_noise: false,
            reference_plan: None,
            disturbance: None,
            near_goal: None,
            lean_limit: None,
        }
    }
}

impl PlannerConfig {
    /// The default planner for a scenario: [`Default`] scored against a reference that moves
    /// as the scenario's PID reference does (`pid.reference_speed_m_s`, `reference_accel_m_s2`),
    /// planning corrections of the PID team's leader law ([`DEFAULT_RESIDUAL`]).
    pub fn for_scenario(s: &Scenario, seed: u64) -> PlannerConfig {
        PlannerConfig {
            seed,
            residual: Some(DEFAULT_RESIDUAL),
            reference: Some(ReferenceLimits {
                speed_m_s: s.pid.reference_speed_m_s,
                accel_m_s2: s.pid.reference_accel_m_s2,
            }),
            ..PlannerConfig::default()
        }
    }
}
