//! Model-predictive control with the learned ensemble (thesis algorithm 2, the PETS paper): the
//! planner chooses the leader's action sequence; inside every imagined rollout the followers'
//! actions come from the formation law applied to the imagined state, so the model always sees
//! the whole joint action. P particles propagate each sequence through the ensemble (TS1: a
//! member drawn per step, TS∞: a member fixed per particle); the reward of a step is the mean
//! over particles (eq. 3.5). Optimizers: random shooting with uniform samples (the thesis) and
//! CEM. Replans every control step and executes the first action. Deterministic for a seed.
//! The search is over the leader's roll, pitch and throttle; its yaw rate holds the scenario's
//! heading. With the simulator in place of the model (`fly --oracle`) the same planner and
//! reward can be checked apart from learning: that check showed the original team reward could
//! not carry the payload even with perfect dynamics, and led to the leader-slot term.

use super::dataset::is_angle;
use super::imagined::{ImaginedTeam, Lane, LeaderReference, LANES};
use super::model::Ensemble;
use super::streams;
use crate::control::formation::FormationLaw;
use crate::control::pid::Reference;
use crate::control::team::{formation_laws, LeaderLaw, TeamController};
use crate::control::{Controller, Stick};
use crate::nn::amx;
use crate::nn::fastmath;
use crate::nn::kernel::{self, KernelPath, PackedMember};
use crate::nn::lanes::{self, LanesMember};
use crate::reward::RewardModel;
use crate::scenario::Scenario;
use crate::sim::rng::standard_normal;
use crate::sim::state::TeamState;
use crate::sim::CableGeometry;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::glamx::Vec3;
use serde::{Deserialize, Serialize};

mod icem;
pub use icem::colored_noise;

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
    /// last iteration, and the best sequence seen flown (see [`IcemConfig`]).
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
/// settings instead of ignoring what it does not know.
pub const PLANNER_VERSION: u32 = 4;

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
            version: PLANNER_VERSION,
            reference: None,
            precision: Precision::F32,
            integral: None,
            residual: None,
            knot_steps: 1,
            icem: IcemConfig::default(),
            inject_base: false,
            risk: 0.0,
            correction_weight: 0.0,
            sample_noise: true,
            common_noise: false,
            reference_plan: None,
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

/// Every core this process may use.
pub fn default_threads() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}

/// What the planner imagines the future with.
enum Dynamics {
    /// The learned ensemble (PETS).
    Learned(std::sync::Arc<Ensemble>),
    /// The simulator itself, restarted from the observed state for every rollout: a check of
    /// planner and reward that leaves the model out (particles differ in their wind).
    Simulator(std::sync::Arc<Scenario>),
}

/// What a recording attaches for an MPC (`schema::MODEL_ATTACHMENT`, JSON): the model and the
/// planner settings, from which `replay --replan` rebuilds the same controller. Beside them, for
/// the reader, the engine it ran on (kernel path, threads, CPU): none of it changes a plan.
/// Written and read through this one type (a test checks every weight reads back bit for bit).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ModelAttachment {
    /// Planner settings.
    pub planner: PlannerConfig,
    /// The learned model.
    pub model: Ensemble,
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
        let threads = if cfg.threads == 0 {
            default_threads()
        } else {
            cfg.threads
        };
        let kernel = match cfg.precision {
            Precision::F32 => KernelPath::from_env().unwrap_or(KernelPath::Scalar).name(),
            Precision::Bf16 => "amx_bf16",
        };
        ModelAttachment {
            planner: cfg.clone(),
            model: model.clone(),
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

/// The MPC controller: plans the leader, the followers hold formation.
pub struct MpcController {
    dynamics: Dynamics,
    cfg: PlannerConfig,
    laws: Vec<Option<FormationLaw>>,
    rewards: RewardModel,
    /// The laws and the reward in lanes, for the learned model's rollouts.
    imagined: ImaginedTeam,
    /// The model's log-variance bound (unused with the simulator).
    bound: fastmath::LogVarBound,
    leader: usize,
    rng: ChaCha8Rng,
    mean: Vec<[f32; 4]>,
    /// The members packed for the lanes kernel (empty for the simulator).
    packed: std::sync::Arc<Vec<LanesMember>>,
    /// The members packed for AMX (empty unless the precision is bf16).
    bf16: std::sync::Arc<Vec<amx::Bf16Member>>,
    kernel: KernelPath,
    /// Threads the rollouts are split over; the plan is the same bits for any count.
    threads: usize,
    tiles: Vec<TileScratch>,
    /// Whether each state value is an angle (wrapped after each imagined step).
    is_angle: Vec<bool>,
    /// For each model input, the value its feature subtracts (`dataset::leader_origins`).
    leader_origins: Vec<Option<usize>>,
    /// Where CEM's search starts: the leader's hover stick, or no correction (`residual`).
    hover: [f32; 4],
    /// Heading the leader holds, rad, and the gain that holds it.
    yaw_setpoint_rad: f32,
    yaw_kp: f32,
    /// The control period, s (the reference's step).
    dt_s: f32,
    /// The moving reference the plans are scored against, if the config asks for one.
    reference: Option<Reference>,
    /// The integral correction of the aim point, m (zero without integral action).
    correction_m: Vec3,
    /// The goal of the present plan (its terminal cost's approach field), m.
    goal_m: Vec3,
    /// The PID team whose leader law the plans correct (`residual`), and what the present
    /// plan's rollouts fly of it.
    base: Option<TeamController>,
    base_step: Option<BaseStep>,
    plans: u64,
    last_best_return: f32,
    /// CEM iterations the last plan ran.
    last_iterations: usize,
    /// The iterations the next plan must run (a replay of a recorded step).
    recorded_iterations: Option<usize>,
    /// iCEM: the last plan's elites, best first, to be shifted into the next plan.
    last_elites: Vec<Vec<[f32; 4]>>,
    /// Sequences the last plan evaluated.
    last_sequences: usize,
    /// Whether the last plan flew the PID team's own closed loop (the injected sequence won),
    /// and that sequence's expected return.
    last_base_won: bool,
    last_base_return: Option<f32>,
    template: TeamState,
}

impl MpcController {
    /// An MPC for a scenario with a model that fits it.
    pub fn new(s: &Scenario, model: Ensemble, cfg: PlannerConfig) -> super::Result<MpcController> {
        model.check_fits(s)?;
        Self::with_dynamics(s, Dynamics::Learned(std::sync::Arc::new(model)), cfg)
    }

    /// An MPC that plans with the simulator as its model (see [`Dynamics::Simulator`]).
    pub fn with_simulator(s: &Scenario, cfg: PlannerConfig) -> super::Result<MpcController> {
        // Mean rollouts plan in the mean world: no gusts (the mean wind only) and no sensor
        // noise, so every rollout of a sequence is the same.
        let mut world = s.clone();
        if !cfg.sample_noise {
            world.wind.gust_std_m_s = 0.0;
            world.sensor_noise.enabled = false;
        }
        Self::with_dynamics(s, Dynamics::Simulator(std::sync::Arc::new(world)), cfg)
    }

    fn with_dynamics(
        s: &Scenario,
        dynamics: Dynamics,
        cfg: PlannerConfig,
    ) -> super::Result<MpcController> {
        super::ensure!(
            cfg.horizon >= 1 && cfg.sequences >= 1 && cfg.particles >= 1,
            "empty planner"
        );
        super::ensure!(
            (OLDEST_PLANNER_VERSION..=PLANNER_VERSION).contains(&cfg.version),
            "the plans were made by planner version {} and this build plans with versions {}–{}: \
             its arithmetic and random streams differ, so the plans cannot be re-made bit for bit",
            cfg.version,
            OLDEST_PLANNER_VERSION,
            PLANNER_VERSION
        );
        super::ensure!(cfg.knot_steps >= 1, "knot_steps must be at least 1");
        super::ensure!(
            cfg.version >= 4
                || (cfg.knot_steps == 1
                    && !cfg.inject_base
                    && cfg.optimizer != Optimizer::Icem
                    && cfg.risk == 0.0
                    && cfg.correction_weight == 0.0
                    && cfg.sample_noise
                    && !cfg.common_noise
                    && cfg.reference_plan.is_none()),
            "iCEM, knots, the injected PID, risk, correction costs, mean rollouts, common \
             random numbers and planned references need planner version 4"
        );
        super::ensure!(
            !(cfg.residual.is_some() && cfg.reference_plan.is_some()),
            "a planner plans corrections of the PID's stick or its reference, not both"
        );
        if let Some(r) = cfg.reference_plan {
            super::ensure!(
                r.max_accel_m_s2 > 0.0
                    && r.max_speed_m_s > 0.0
                    && r.spread_m_s2 >= 0.0
                    && r.vertical_spread_m_s2 >= 0.0,
                "a planned reference needs a positive top acceleration and speed"
            );
        }
        super::ensure!(
            cfg.icem.population_decay >= 1.0
                && (0.0..=1.0).contains(&cfg.icem.keep_elites)
                && (0.0..=1.0).contains(&cfg.icem.shift_elites)
                && cfg.icem.noise_beta.is_finite(),
            "iCEM needs a population decay ≥ 1 and shares of elites in [0, 1]"
        );
        if cfg.precision == Precision::Bf16 {
            super::ensure!(
                matches!(dynamics, Dynamics::Learned(_)),
                "bf16 is the learned model's precision; the oracle plans with the simulator"
            );
            super::ensure!(
                amx::available(),
                "bf16 plans are computed on AMX (AMX-TILE and AMX-BF16 with the OS's permission), \
                 which this CPU or OS does not offer, so they cannot be made or re-made here; \
                 plan in f32 (--precision f32)"
            );
        }
        if let Some(r) = cfg.reference {
            super::ensure!(
                r.speed_m_s > 0.0 && r.accel_m_s2 > 0.0 && r.speed_m_s.is_finite() && r.accel_m_s2.is_finite(),
                "the planner's reference needs a positive, finite speed and acceleration (got {} m/s, {} m/s²)",
                r.speed_m_s,
                r.accel_m_s2
            );
        }
        let rewards = RewardModel::new(
            s,
            CableGeometry::nominal(s).map_err(super::PetsError::Invalid)?,
        );
        let template = TeamState::from_vector(
            &vec![0.0; crate::sim::state::state_dim(s.team.drones, s.payload.enabled)],
            s.team.drones,
            s.payload.enabled,
        )
        .ok_or_else(|| super::PetsError::Invalid("state layout".into()))?;
        let mapper = crate::control::team::stick_mappers(s)[s.team.leader];
        let level = crate::sim::state::DroneState {
            position_m: Vec3::ZERO,
            velocity_m_s: Vec3::ZERO,
            attitude_rad: Vec3::ZERO,
            body_rates_rad_s: Vec3::ZERO,
        };
        // The PID team the corrections act on. From version 4 its leader follows the planner's
        // reference (the one plans are scored against), so a planner asked to move faster than
        // the PID does not fight the PID's own slower reference.
        let on_pid = cfg.residual.is_some() || cfg.reference_plan.is_some();
        let residual_base = on_pid.then(|| {
            let mut base = s.clone();
            if let (Some(r), true) = (cfg.reference, cfg.version >= 4) {
                base.pid.reference_speed_m_s = r.speed_m_s;
                base.pid.reference_accel_m_s2 = r.accel_m_s2;
            }
            TeamController::new(&base)
        });
        // Corrections and reference accelerations start at none; the stick itself at hover.
        let hover = if on_pid {
            [0.0; 4]
        } else {
            mapper.stick(Vec3::ZERO, 0.0, &level).to_array()
        };
        let laws = formation_laws(s);
        let yaw_setpoint_rad = s.pid.yaw_setpoint_deg.to_radians();
        let imagined = ImaginedTeam::new(
            s.team.drones,
            s.team.leader,
            s.payload.enabled,
            &laws,
            yaw_setpoint_rad,
            s.pid.yaw.kp,
            rewards.clone(),
        );
        let bound = match &dynamics {
            Dynamics::Learned(m) => fastmath::LogVarBound::new(&m.min_logvar, &m.max_logvar),
            Dynamics::Simulator(_) => fastmath::LogVarBound::new(&[], &[]),
        };
        Ok(MpcController {
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            imagined,
            bound,
            mean: vec![hover; cfg.horizon],
            hover,
            yaw_setpoint_rad,
            yaw_kp: s.pid.yaw.kp,
            laws,
            leader: s.team.leader,
            rewards,
            packed: std::sync::Arc::new(match &dynamics {
                Dynamics::Learned(m) => m
                    .members
                    .iter()
                    .map(|member| LanesMember::pack(&PackedMember::pack(member)))
                    .collect(),
                Dynamics::Simulator(_) => Vec::new(),
            }),
            bf16: std::sync::Arc::new(match (&dynamics, cfg.precision) {
                (Dynamics::Learned(m), Precision::Bf16) => {
                    m.members.iter().map(amx::Bf16Member::pack).collect()
                }
                _ => Vec::new(),
            }),
            kernel: KernelPath::from_env().map_err(super::PetsError::Invalid)?,
            threads: if cfg.threads == 0 {
                default_threads()
            } else {
                cfg.threads
            },
            tiles: Vec::new(),
            is_angle: (0..template.dim())
                .map(|j| is_angle(j, s.team.drones))
                .collect(),
            leader_origins: match &dynamics {
                Dynamics::Learned(m) => {
                    super::dataset::leader_origins(m.state_dim, m.drones, m.payload, m.leader)
                }
                Dynamics::Simulator(_) => Vec::new(),
            },
            dynamics,
            cfg,
            dt_s: s.world.control_dt_s,
            reference: None,
            correction_m: Vec3::ZERO,
            goal_m: Vec3::ZERO,
            base: residual_base,
            base_step: None,
            plans: 0,
            last_best_return: 0.0,
            last_iterations: 0,
            recorded_iterations: None,
            last_elites: Vec::new(),
            last_sequences: 0,
            last_base_won: false,
            last_base_return: None,
            template,
        })
    }

    /// Splits the rollouts over `threads` threads (at least one). The plan does not change.
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads.max(1);
    }

    /// Computes the network on `path` (the CPU must run it). The plan does not change.
    pub fn set_kernel(&mut self, path: KernelPath) -> super::Result<()> {
        super::ensure!(
            path.supported(),
            "this CPU does not run the {} kernel",
            path.name()
        );
        self.kernel = path;
        Ok(())
    }

    /// The expected return of the last plan's best sequence.
    pub fn last_best_return(&self) -> f32 {
        self.last_best_return
    }

    /// The joint action for an (imagined) state with the leader's roll, pitch and throttle
    /// given. The task sets no heading, so the leader's yaw rate is not searched: it holds the
    /// scenario's yaw set-point as the PID does (a searched yaw would only turn the meaning of
    /// roll and pitch under the model's feet).
    fn joint_action(&self, state: &TeamState, leader: [f32; 4], out: &mut Vec<Stick>) {
        out.clear();
        let lead = &state.drones[self.leader];
        let yaw_error =
            crate::control::pid::wrap_angle(self.yaw_setpoint_rad - lead.attitude_rad.z);
        let mut planned = Stick::from_array(leader);
        planned.yaw_rate = self.yaw_kp * yaw_error;
        for (i, law) in self.laws.iter().enumerate() {
            out.push(match law {
                None => planned.clamped(),
                Some(law) => law.stick(&state.drones[i], lead),
            });
        }
    }

    /// The expected return of each of `n` leader sequences (`n × H`), from `state`.
    /// `iteration` numbers the evaluations of one plan (CEM's iterations): with the plan count
    /// and the seed it keys the rollouts' random streams.
    /// `targets` holds the point the carried body is scored against at each step of the
    /// horizon (the goal, or a reference moving toward it).
    pub fn evaluate(
        &mut self,
        state: &[f32],
        targets: &[Vec3],
        seqs: &[[f32; 4]],
        n: usize,
        iteration: u64,
    ) -> Vec<f32> {
        let mut scores = match &self.dynamics {
            Dynamics::Learned(_) => self.evaluate_learned(state, targets, seqs, n, iteration),
            Dynamics::Simulator(s) => {
                let s = std::sync::Arc::clone(s);
                self.evaluate_simulated(&s, state, targets, seqs, n)
            }
        };
        let w = self.cfg.correction_weight;
        if w != 0.0 && self.cfg.residual.is_some() {
            let h = self.cfg.horizon;
            for (c, score) in scores.iter_mut().enumerate() {
                let size: f32 = seqs[c * h..(c + 1) * h]
                    .iter()
                    .map(|a| a[0] * a[0] + a[1] * a[1] + a[3] * a[3])
                    .sum();
                *score -= w * size;
            }
        }
        scores
    }

    /// The scoring target of each step of the horizon toward `goal`: the goal, or the
    /// reference's continuation (the reference starts at the carried point of the first state
    /// it sees).
    fn targets(&mut self, state: &TeamState, goal: Vec3) -> Vec<Vec3> {
        let h = self.cfg.horizon;
        let carried = state.carried_position_m(self.leader);
        if let Some(gain) = self.cfg.integral {
            let error = goal - carried;
            // Integrate only near the goal: in transit the error is the route, not a bias.
            if error.length() < 1.5 {
                self.correction_m = (self.correction_m + error * gain.ki * self.dt_s)
                    .clamp_length_max(gain.limit_m);
            }
        }
        let goal = goal + self.correction_m;
        let Some(limits) = self.cfg.reference else {
            return vec![goal; h];
        };
        let dt = self.dt_s;
        let reference = self.reference.get_or_insert_with(|| Reference::at(carried));
        let mut ahead = *reference;
        let targets = (0..h)
            .map(|_| {
                ahead.advance(goal, limits.speed_m_s, limits.accel_m_s2, dt);
                ahead.position_m
            })
            .collect();
        reference.advance(goal, limits.speed_m_s, limits.accel_m_s2, dt);
        targets
    }

    /// Returns with the simulator as the model: every row a fresh world set to `state`, the
    /// sequences split over the planner's threads (a row's return depends on the row alone).
    /// Each sequence's particles differ in their world's seed (wind, noise).
    fn evaluate_simulated(
        &self,
        s: &Scenario,
        state: &[f32],
        targets: &[Vec3],
        seqs: &[[f32; 4]],
        n: usize,
    ) -> Vec<f32> {
        let (h, p) = (self.cfg.horizon, self.cfg.particles);
        let mut start = self.template.clone();
        start.fill_from_vector(state);
        let row = |c: usize, particle: usize, sticks: &mut Vec<Stick>| -> f32 {
            let mut total = 0.0f32;
            let seed = self.cfg.seed ^ (self.plans << 8) ^ particle as u64;
            let Ok(mut sim) = crate::sim::Simulation::new(s, seed) else {
                return f32::NEG_INFINITY;
            };
            sim.set_state(&start);
            // With `residual`, the team's PID as it was before this step, flying on.
            let mut team = self
                .base_step
                .as_ref()
                .map(|b| (b.before.clone(), b.goal_m, b.start()));
            for t in 0..h {
                let now = sim.true_state();
                let a = seqs[c * h + t];
                match (&mut team, self.cfg.reference_plan) {
                    (Some((team, goal, reference)), Some(plan)) => {
                        let accel = Vec3::new(a[0], a[1], a[3]);
                        *reference = plan.advance(reference, accel, self.dt_s);
                        sticks.resize(now.drones.len(), Stick::from_array([0.0; 4]));
                        team.act_with(&now, *goal, Some((*reference, accel)), sticks);
                    }
                    (Some((team, goal, _)), None) => {
                        sticks.resize(now.drones.len(), Stick::from_array([0.0; 4]));
                        team.act(&now, *goal, sticks);
                        correct(&mut sticks[self.leader], a);
                    }
                    (None, _) => self.joint_action(&now, a, sticks),
                }
                match sim.step_control(sticks) {
                    Ok(None) => {
                        let now = sim.true_state();
                        let mut r = self.rewards.reward(&now, sticks, targets[t]);
                        if t + 1 == h {
                            r += self.rewards.terminal(&now, self.goal_m);
                        }
                        total += if r.is_finite() { r } else { -1e6 };
                    }
                    // A crash costs as much as the worst imaginable rest of the horizon.
                    _ => {
                        total -= 100.0 * (h - t) as f32;
                        break;
                    }
                }
            }
            total
        };
        let mut returns = vec![0.0f32; n * p];
        let threads = self.threads.clamp(1, (n * p).max(1));
        let chunk = (n * p).div_ceil(threads).max(1);
        std::thread::scope(|scope| {
            for (k, out) in returns.chunks_mut(chunk).enumerate() {
                let row = &row;
                scope.spawn(move || {
                    let mut sticks = Vec::new();
                    for (i, r) in out.iter_mut().enumerate() {
                        let index = k * chunk + i;
                        *r = row(index / p, index % p, &mut sticks);
                    }
                });
            }
        });
        self.aggregate(&returns, n)
    }

    /// Each sequence's score from its particles' returns (`n × P`, sequence after sequence):
    /// their mean, less `risk` × their standard deviation (a sequence the particles disagree
    /// on is one the model cannot vouch for).
    fn aggregate(&self, returns: &[f32], n: usize) -> Vec<f32> {
        let p = self.cfg.particles;
        (0..n)
            .map(|c| {
                let rs = &returns[c * p..(c + 1) * p];
                let mean = rs.iter().sum::<f32>() / p as f32;
                if self.cfg.risk == 0.0 || p < 2 {
                    return mean;
                }
                let var = rs.iter().map(|r| (r - mean) * (r - mean)).sum::<f32>() / p as f32;
                mean - self.cfg.risk * var.sqrt()
            })
            .collect()
    }

    fn evaluate_learned(
        &mut self,
        state: &[f32],
        targets: &[Vec3],
        seqs: &[[f32; 4]],
        n: usize,
        iteration: u64,
    ) -> Vec<f32> {
        let Dynamics::Learned(model) = &self.dynamics else {
            unreachable!("evaluate_learned without a learned model")
        };
        let p = self.cfg.particles;
        let members = model.members.len();
        let rows = n * p;
        // The order rows are computed in: with TS∞ the rows of one member side by side, so a
        // tile goes through the network in one batch. Every row's numbers depend on the row
        // alone (its sequence, particle and keyed random stream), never on this order, the tile
        // it shares or the thread it runs on.
        let order: Vec<usize> = match self.cfg.propagation {
            Propagation::TsInf => (0..members)
                .flat_map(|m| {
                    (0..n).flat_map(move |c| (m..p).step_by(members).map(move |k| c * p + k))
                })
                .collect(),
            Propagation::Ts1 => (0..rows).collect(),
        };
        let threads = self.threads.clamp(1, rows.div_ceil(TILE_ROWS).max(1));
        let chunk = rows.div_ceil(threads).div_ceil(TILE_ROWS) * TILE_ROWS;
        let mut tiles = std::mem::take(&mut self.tiles);
        tiles.resize_with(threads, TileScratch::default);
        let mut in_order = vec![0.0f32; rows];
        // Common random numbers: one key for all the plan's iterations, and each row's stream
        // that of its particle (below), so every sequence meets the same noise.
        let key = if self.cfg.common_noise {
            streams::key(&[self.cfg.seed, self.plans])
        } else {
            streams::key(&[self.cfg.seed, self.plans, iteration])
        };
        let job = Rollouts {
            planner: self,
            state,
            targets,
            seqs,
            key,
        };
        std::thread::scope(|scope| {
            let mut parts = in_order
                .chunks_mut(chunk)
                .zip(order.chunks(chunk))
                .zip(tiles.iter_mut());
            // The first part on this thread, the others on their own.
            let first = parts.next();
            for ((out, rows), scratch) in parts {
                let job = &job;
                scope.spawn(move || job.run(rows, out, scratch));
            }
            if let Some(((out, rows), scratch)) = first {
                job.run(rows, out, scratch);
            }
        });
        self.tiles = tiles;
        let mut returns = vec![0.0f32; rows];
        for (q, &r) in order.iter().enumerate() {
            returns[r] = in_order[q];
        }
        self.aggregate(&returns, n)
    }

    /// Plans from `state` and returns the leader's first action.
    pub fn plan(&mut self, state: &TeamState, goal: Vec3) -> [f32; 4] {
        self.plans += 1;
        self.goal_m = goal;
        let h = self.cfg.horizon;
        let current = state.to_vector();
        let targets = self.targets(state, goal);
        match self.cfg.optimizer {
            Optimizer::Random => {
                let n = self.cfg.sequences;
                let seqs: Vec<[f32; 4]> = (0..n * h)
                    .map(|_| [0; 4].map(|_| self.rng.random_range(-1.0f32..=1.0)))
                    .collect();
                let returns = self.evaluate(&current, &targets, &seqs, n, 0);
                self.last_iterations = 1;
                self.last_sequences = n;
                let best = (0..n)
                    .max_by(|a, b| returns[*a].total_cmp(&returns[*b]))
                    .unwrap_or(0);
                self.last_best_return = returns[best];
                seqs[best * h]
            }
            Optimizer::Cem => {
                // Warm start: the previous mean, shifted by one step.
                self.mean.rotate_left(1);
                self.mean[h - 1] = self.hover;
                // Roll, pitch, yaw rate, throttle: start near hover, search modestly.
                let mut std = vec![self.initial_spread(); h];
                let n = self.cfg.sequences;
                let elites = self.cfg.elites.clamp(1, n);
                let bound = self.plan_bound();
                // The one reading of the wall clock in a controller: live flight's deadline. What
                // it decided is recorded (`iterations` in the diagnostics) and replayed.
                let started = self.cfg.deadline_s.map(|_| std::time::Instant::now());
                let recorded = self.recorded_iterations.take();
                let mut iterations = 0;
                for iteration in 0..self.cfg.iterations.max(1) {
                    if !self.iteration_runs(iteration, recorded, started) {
                        break;
                    }
                    iterations += 1;
                    let seqs: Vec<[f32; 4]> = (0..n * h)
                        .map(|i| {
                            let t = i % h;
                            let mut a = [0.0f32; 4];
                            for k in 0..4 {
                                a[k] = (self.mean[t][k]
                                    + std[t][k] * standard_normal(&mut self.rng))
                                .clamp(-bound, bound);
                            }
                            a
                        })
                        .collect();
                    let returns = self.evaluate(&current, &targets, &seqs, n, iteration as u64);
                    let mut order: Vec<usize> = (0..n).collect();
                    order.sort_by(|a, b| returns[*b].total_cmp(&returns[*a]));
                    self.last_best_return = returns[order[0]];
                    for t in 0..h {
                        for k in 0..4 {
                            let vals: Vec<f32> = order[..elites]
                                .iter()
                                .map(|&c| seqs[c * h + t][k])
                                .collect();
                            let m = vals.iter().sum::<f32>() / elites as f32;
                            let v =
                                vals.iter().map(|x| (x - m).powi(2)).sum::<f32>() / elites as f32;
                            let a = self.cfg.alpha;
                            self.mean[t][k] = a * self.mean[t][k] + (1.0 - a) * m;
                            std[t][k] = a * std[t][k] + (1.0 - a) * v.sqrt();
                        }
                    }
                }
                self.last_iterations = iterations;
                self.last_sequences = n * iterations;
                self.mean[0]
            }
            Optimizer::Icem => self.plan_icem(&current, &targets),
        }
    }
}

/// What a plan's rollouts fly of the PID team with `residual`: its leader law after the
/// present step and that law's reference at each step of the horizon (the learned model's
/// rollouts), and the team as it was before the step with the goal (the oracle's, which fly
/// copies of it).
struct BaseStep {
    law: LeaderLaw,
    references: Vec<Reference>,
    before: TeamController,
    goal_m: Vec3,
}

impl BaseStep {
    /// With a planned reference: where the plan starts, the leader's reference before this
    /// step.
    fn start(&self) -> Reference {
        self.law.reference
    }
}

/// [`ReferencePlan::advance`] of every row's reference (`reference`: position then velocity
/// lanes) by the rows' planned accelerations (`plan`: x, y, z lanes).
#[inline(always)]
fn advance_reference_lanes(p: &ReferencePlan, reference: &mut [Lane], plan: &[Lane; 3], dt: f32) {
    let (pos, vel) = reference.split_at_mut(3);
    let max = p.max_speed_m_s;
    for i in 0..LANES {
        let (vx, vy, vz) = (
            vel[0][i] + plan[0][i] * dt,
            vel[1][i] + plan[1][i] * dt,
            vel[2][i] + plan[2][i] * dt,
        );
        // glam's `clamp_length_max`.
        let l2 = vx * vx + vy * vy + vz * vz;
        let (vx, vy, vz) = if l2 > max * max {
            let len = l2.sqrt();
            (max * (vx / len), max * (vy / len), max * (vz / len))
        } else {
            (vx, vy, vz)
        };
        (vel[0][i], vel[1][i], vel[2][i]) = (vx, vy, vz);
        pos[0][i] += vx * dt;
        pos[1][i] += vy * dt;
        pos[2][i] += vz * dt;
    }
}

/// Adds a planned correction (roll, pitch, —, throttle) to a stick, within the stick's range.
fn correct(stick: &mut Stick, c: [f32; 4]) {
    stick.roll = (stick.roll + c[0]).clamp(-1.0, 1.0);
    stick.pitch = (stick.pitch + c[1]).clamp(-1.0, 1.0);
    stick.throttle = (stick.throttle + c[3]).clamp(-1.0, 1.0);
}

/// Rows per tile: a tile's states, inputs and activations stay in cache through all H steps.
const TILE_ROWS: usize = LANES;
/// The word of a row's stream that picks its TS1 member (the noise uses words 0, 1, …).
const MEMBER_WORD: u64 = 1 << 32;

/// One tile's working memory (one per thread, reused across plans).
#[derive(Default)]
struct TileScratch {
    /// The rows' states in lanes, value after value (what the law, the reward and the update
    /// work on).
    lanes: Vec<Lane>,
    /// The leader's planned roll, pitch and throttle of every row (or its reference's
    /// acceleration).
    plan: Vec<Lane>,
    /// Every row's planned reference: position and velocity lanes (x, y, z each).
    reference: Vec<Lane>,
    /// Every drone's stick of every row, `4·drone + value`.
    sticks: Vec<Lane>,
    /// Every row's summed reward.
    total: Vec<Lane>,
    /// The network's predicted mean and raw log-variance of every value, in lanes.
    mean: Vec<Lane>,
    raw: Vec<Lane>,
    /// Every row's normals of this step, in lanes.
    noise: Vec<Lane>,
    members: Vec<usize>,
    /// The network's normalized inputs in lanes, and (for bf16) row after row.
    inputs_t: Vec<Lane>,
    inputs: Vec<f32>,
    /// The inputs of one member's rows where a tile holds several members.
    gathered_t: Vec<Lane>,
    gathered: Vec<f32>,
    index: Vec<usize>,
    buffers: kernel::Buffers,
    amx: amx::Bf16Buffers,
}

/// One evaluation's rollouts: what every thread reads.
struct Rollouts<'a> {
    planner: &'a MpcController,
    state: &'a [f32],
    /// The scoring target of each step.
    targets: &'a [Vec3],
    seqs: &'a [[f32; 4]],
    /// Key of this plan and iteration's random streams.
    key: u64,
}

impl Rollouts<'_> {
    /// The returns of `rows` (row numbers), tile by tile, into `out`.
    fn run(&self, rows: &[usize], out: &mut [f32], scratch: &mut TileScratch) {
        for (rows, out) in rows.chunks(TILE_ROWS).zip(out.chunks_mut(TILE_ROWS)) {
            self.tile(rows, out, scratch);
        }
    }

    /// [`Rollouts::tile_body`] compiled for the kernel's instruction set, so that the work
    /// around the network (the log-variance bound, the noise, the state update) runs on the same
    /// vector width. Pure IEEE arithmetic without contraction: the same bits on every path.
    fn tile(&self, rows: &[usize], out: &mut [f32], sc: &mut TileScratch) {
        match self.planner.kernel {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the controller only holds a path the CPU runs (`KernelPath::supported`).
            KernelPath::Avx512 => unsafe { self.tile_avx512(rows, out, sc) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            KernelPath::Avx2 => unsafe { self.tile_avx2(rows, out, sc) },
            _ => self.tile_body(rows, out, sc),
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512dq")]
    unsafe fn tile_avx512(&self, rows: &[usize], out: &mut [f32], sc: &mut TileScratch) {
        self.tile_body(rows, out, sc)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn tile_avx2(&self, rows: &[usize], out: &mut [f32], sc: &mut TileScratch) {
        self.tile_body(rows, out, sc)
    }

    /// Rolls a tile of rows through the whole horizon; `out` gets each row's summed reward.
    /// The states are kept in lanes (one array of the tile's rows per state value): the
    /// features, the formation law, the spread, the noise, the update and the reward all run
    /// across the rows, so every loop vectorizes without a remainder. The f32 network reads
    /// and writes the lanes too (`lanes::forward_lanes`); bf16's tile unit takes rows, one
    /// transposition each way per step.
    #[inline(always)]
    fn tile_body(&self, rows: &[usize], out: &mut [f32], sc: &mut TileScratch) {
        let mpc = self.planner;
        let Dynamics::Learned(model) = &mpc.dynamics else {
            unreachable!("learned rollouts without a learned model")
        };
        let (s_dim, a_dim) = (model.state_dim, model.action_dim);
        let in_dim = s_dim + a_dim;
        let (h, p) = (mpc.cfg.horizon, mpc.cfg.particles);
        let members = model.members.len();
        let count = rows.len();
        debug_assert!(count <= LANES && count > 0);
        let TileScratch {
            lanes,
            plan,
            reference,
            sticks,
            total,
            mean,
            raw,
            noise,
            members: member_of,
            inputs_t,
            inputs,
            gathered_t,
            gathered,
            index,
            buffers,
            amx: amx_buffers,
        } = sc;
        // Lanes past `count` start from the start state and are computed, never read.
        lanes.clear();
        lanes.extend(self.state.iter().map(|v| [*v; LANES]));
        plan.resize(3, [0.0; LANES]);
        sticks.resize(a_dim, [0.0; LANES]);
        total.clear();
        total.push([0.0; LANES]);
        for v in [&mut *mean, &mut *raw, &mut *noise] {
            v.clear();
            v.resize(s_dim, [0.0; LANES]);
        }
        member_of.resize(count, 0);
        inputs_t.resize(in_dim, [0.0; LANES]);
        inputs.resize(count * in_dim, 0.0);
        let plan: &mut [Lane; 3] = plan.as_mut_slice().try_into().expect("three plan lanes");
        // A planned reference starts, in every row, at the leader's reference before the step.
        let planned = match (mpc.cfg.reference_plan, &mpc.base_step) {
            (Some(p), Some(b)) => {
                let r = b.start();
                reference.clear();
                for v in [r.position_m, r.velocity_m_s] {
                    reference.extend([[v.x; LANES], [v.y; LANES], [v.z; LANES]]);
                }
                Some(p)
            }
            _ => None,
        };
        // The stream of a row: its own, or its particle's (common random numbers).
        let stream_of = |r: usize| -> u64 {
            if mpc.cfg.common_noise {
                (r % p) as u64
            } else {
                r as u64
            }
        };
        let (sn, an) = (&model.state_norm, &model.action_norm);
        let (dm, ds) = (&model.delta_norm.mean, &model.delta_norm.std);
        for t in 0..h {
            let step_key = streams::key(&[self.key, t as u64]);
            // Joint actions: the candidate's leader action, the formation law for followers.
            for (i, &r) in rows.iter().enumerate() {
                let a = self.seqs[(r / p) * h + t];
                (plan[0][i], plan[1][i], plan[2][i]) = (a[0], a[1], a[3]);
            }
            if let Some(p) = planned {
                advance_reference_lanes(&p, reference, plan, mpc.dt_s);
            }
            let base = mpc.base_step.as_ref().map(|b| {
                let to = if planned.is_some() {
                    let (pos, vel) = reference.split_at(3);
                    LeaderReference::Rows {
                        position: [&pos[0], &pos[1], &pos[2]],
                        velocity: [&vel[0], &vel[1], &vel[2]],
                        accel: [&plan[0], &plan[1], &plan[2]],
                    }
                } else {
                    LeaderReference::Shared(&b.references[t])
                };
                (&b.law, to)
            });
            mpc.imagined.joint_actions(lanes, plan, base, sticks);
            // Members and the network's normalized inputs: the features (positions relative to
            // the leader's, `dataset::relative_to_leader`) and `Normalizer::apply`, value by
            // value across the rows, then written row after row.
            for (i, &r) in rows.iter().enumerate() {
                member_of[i] = match mpc.cfg.propagation {
                    Propagation::TsInf => (r % p) % members,
                    Propagation::Ts1 => {
                        streams::RowStream::new(step_key, stream_of(r)).index(MEMBER_WORD, members)
                    }
                };
            }
            // f32 runs the network on the lanes themselves (`lanes::forward_lanes`); bf16's
            // tile unit takes rows, so its inputs are also written row after row.
            let in_lanes = mpc.cfg.precision == Precision::F32;
            for j in 0..in_dim {
                let (value, m, sd) = if j < s_dim {
                    (&lanes[j], sn.mean[j], sn.std[j])
                } else {
                    (&sticks[j - s_dim], an.mean[j - s_dim], an.std[j - s_dim])
                };
                let feature = &mut inputs_t[j];
                match mpc.leader_origins.get(j).copied().flatten() {
                    Some(o) => {
                        let origin = &lanes[o];
                        for i in 0..LANES {
                            feature[i] = (value[i] - origin[i] - m) / sd;
                        }
                    }
                    None => {
                        for i in 0..LANES {
                            feature[i] = (value[i] - m) / sd;
                        }
                    }
                }
                if !in_lanes {
                    for (i, f) in feature.iter().take(count).enumerate() {
                        inputs[i * in_dim + j] = *f;
                    }
                }
            }
            for member in 0..members {
                index.clear();
                index.extend((0..count).filter(|i| member_of[*i] == member));
                if index.is_empty() {
                    continue;
                }
                let all = index.len() == count;
                match mpc.cfg.precision {
                    Precision::F32 => {
                        let x_t: &[f32] = if all {
                            inputs_t.as_flattened()
                        } else {
                            gathered_t.resize(in_dim, [0.0; LANES]);
                            for (g, x) in gathered_t.iter_mut().zip(inputs_t.iter()) {
                                for (k, &i) in index.iter().enumerate() {
                                    g[k] = x[i];
                                }
                            }
                            gathered_t.as_flattened()
                        };
                        let packed = &mpc.packed[member];
                        let y = lanes::forward_lanes(
                            mpc.kernel,
                            packed,
                            x_t,
                            LANES,
                            index.len(),
                            buffers,
                        );
                        for j in 0..s_dim {
                            let ym = &y[j * LANES..(j + 1) * LANES];
                            let yr = &y[(s_dim + j) * LANES..(s_dim + j + 1) * LANES];
                            if all {
                                mean[j][..count].copy_from_slice(&ym[..count]);
                                raw[j][..count].copy_from_slice(&yr[..count]);
                            } else {
                                for (k, &i) in index.iter().enumerate() {
                                    (mean[j][i], raw[j][i]) = (ym[k], yr[k]);
                                }
                            }
                        }
                    }
                    Precision::Bf16 => {
                        let x: &[f32] = if all {
                            inputs
                        } else {
                            gathered.clear();
                            for &i in index.iter() {
                                gathered.extend_from_slice(&inputs[i * in_dim..(i + 1) * in_dim]);
                            }
                            gathered
                        };
                        let packed = &mpc.bf16[member];
                        let y = amx::forward(packed, x, in_dim, index.len(), amx_buffers);
                        let stride = packed.output_stride();
                        for (k, &i) in index.iter().enumerate() {
                            let row = &y[k * stride..k * stride + 2 * s_dim];
                            for j in 0..s_dim {
                                mean[j][i] = row[j];
                                raw[j][i] = row[s_dim + j];
                            }
                        }
                    }
                }
            }
            // Every row's normals, then the update: the next state is the mean plus σ times
            // the noise, `Normalizer::invert`ed, the angles wrapped.
            let row_streams: [streams::RowStream; LANES] = std::array::from_fn(|i| {
                streams::RowStream::new(step_key, stream_of(rows[i.min(count - 1)]))
            });
            if mpc.cfg.sample_noise {
                streams::fill_normal_lanes(&row_streams, 0, noise);
            }
            for j in 0..s_dim {
                let (low, high_inv) = mpc.bound.of(j);
                let (d_std, d_mean) = (ds[j], dm[j]);
                let (state, m, r, n) = (&mut lanes[j], &mean[j], &raw[j], &noise[j]);
                for i in 0..LANES {
                    let sp = fastmath::sigma(low, high_inv, r[i]);
                    state[i] += (m[i] + sp * n[i]) * d_std + d_mean;
                }
                if mpc.is_angle[j] {
                    for v in state.iter_mut() {
                        *v = fastmath::wrap_angle(*v);
                    }
                }
            }
            mpc.imagined
                .add_rewards(lanes, sticks, self.targets[t], &mut total[0]);
        }
        mpc.imagined.add_terminal(lanes, mpc.goal_m, &mut total[0]);
        out.copy_from_slice(&total[0][..count]);
    }
}

impl Controller for MpcController {
    fn name(&self) -> &'static str {
        "mpc"
    }

    fn reset(&mut self) {
        self.rng = ChaCha8Rng::seed_from_u64(self.cfg.seed);
        self.mean = vec![self.hover; self.cfg.horizon];
        self.plans = 0;
        self.reference = None;
        self.correction_m = Vec3::ZERO;
        if let Some(team) = &mut self.base {
            team.reset();
        }
        self.base_step = None;
        self.last_elites.clear();
        // A recorded iteration count is kept: a replayed switch into MPC resets the planner
        // after the count for that very step was given.
    }

    fn act(&mut self, state: &TeamState, goal_m: Vec3, actions: &mut [Stick]) {
        if let (Some(team), Some(plan)) = (&self.base, self.cfg.reference_plan) {
            // Plan the reference from the leader's present one (at the leader when none yet),
            // then fly the PID team tracking the plan's first step.
            let before = team.clone();
            let start = team
                .reference()
                .unwrap_or_else(|| Reference::at(state.drones[self.leader].position_m));
            self.base_step = Some(BaseStep {
                law: team.leader_law_at(goal_m, start),
                references: Vec::new(),
                before,
                goal_m,
            });
            let a = self.plan(state, goal_m);
            let a = Vec3::new(a[0], a[1], a[3]);
            let next = plan.advance(&start, a, self.dt_s);
            if let Some(team) = &mut self.base {
                team.act_with(state, goal_m, Some((next, a)), actions);
            }
            return;
        }
        if let Some(team) = &mut self.base {
            let before = team.clone();
            team.act(state, goal_m, actions);
            let law = team
                .leader_law(goal_m)
                .expect("the PID team has a reference once it has acted");
            self.base_step = Some(BaseStep {
                references: law.references(self.cfg.horizon),
                law,
                before,
                goal_m,
            });
            let c = self.plan(state, goal_m);
            correct(&mut actions[self.leader], c);
            return;
        }
        let leader = self.plan(state, goal_m);
        let mut joint = Vec::new();
        self.joint_action(state, leader, &mut joint);
        actions.copy_from_slice(&joint);
    }

    fn diagnostics(&self) -> serde_json::Value {
        serde_json::json!({
            "plans": self.plans,
            "best_expected_return": self.last_best_return,
            "iterations": self.last_iterations,
            "sequences": self.last_sequences,
            "base_won": self.last_base_won,
            "base_return": self.last_base_return,
            "payload_correction_m": self.correction_m.to_array(),
        })
    }

    fn follow_recorded(&mut self, diagnostics: &serde_json::Value) {
        self.recorded_iterations = diagnostics
            .get("iterations")
            .and_then(|v| v.as_u64())
            .map(|v| v as usize);
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn the_model_attachment_reads_back_bit_for_bit() {
        let model = Ensemble::random(45, 12, 3, true, &[64], 2, 9);
        let a = ModelAttachment::new(&model, &PlannerConfig::default());
        let back = ModelAttachment::from_bytes(&a.to_bytes()).unwrap();
        let bits = |m: &Ensemble| -> Vec<u32> {
            m.members
                .iter()
                .flat_map(|m| &m.layers)
                .flat_map(|l| l.weights.iter().chain(&l.bias))
                .map(|x| x.to_bits())
                .collect()
        };
        assert_eq!(bits(&back.model), bits(&model));
        assert_eq!(back.planner, a.planner);
        assert!(back.engine.is_some());
    }
    use super::*;

    /// The chosen action and expected return of a few plans, as bits.
    fn plan_bits(
        model: &Ensemble,
        cfg: &PlannerConfig,
        kernel: KernelPath,
        threads: usize,
    ) -> Vec<u32> {
        let s = Scenario::embedded_default();
        let mut mpc = MpcController::new(&s, model.clone(), cfg.clone()).unwrap();
        mpc.set_kernel(kernel).unwrap();
        mpc.set_threads(threads);
        let state = crate::sim::Simulation::new(&s, 3).unwrap().true_state();
        let mut out = Vec::new();
        for goal in [Vec3::new(3.0, -2.0, 3.0), Vec3::new(-1.0, 1.0, 2.0)] {
            let action = mpc.plan(&state, goal);
            out.extend(action.map(f32::to_bits));
            out.push(mpc.last_best_return().to_bits());
        }
        out
    }

    /// With no spread the corrections stay zero, so the MPC on the PID base flies the PID
    /// team's sticks exactly, step after step (integrators, reference and all); with a spread
    /// it flies something else.
    #[test]
    fn corrections_with_no_spread_fly_the_pid_team_exactly() {
        let s = Scenario::embedded_default();
        let model = Ensemble::random(45, 12, 3, true, &[32], 2, 4);
        let fly = |tilt: f32| {
            let cfg = PlannerConfig {
                residual: Some(ResidualSpread {
                    tilt,
                    throttle: tilt,
                }),
                sequences: 8,
                elites: 2,
                particles: 2,
                ..PlannerConfig::for_scenario(&s, 7)
            };
            let mpc = MpcController::new(&s, model.clone(), cfg).unwrap();
            let pid = TeamController::new(&s);
            let mut sims = [
                crate::sim::Simulation::new(&s, 11).unwrap(),
                crate::sim::Simulation::new(&s, 11).unwrap(),
            ];
            let mut controllers: [Box<dyn Controller>; 2] = [Box::new(mpc), Box::new(pid)];
            let goal = Vec3::new(2.0, -1.0, 2.5);
            let mut sticks = vec![vec![Stick::from_array([0.0; 4]); 3]; 2];
            let mut same = true;
            for _ in 0..40 {
                for k in 0..2 {
                    let state = sims[k].true_state();
                    controllers[k].act(&state, goal, &mut sticks[k]);
                    sims[k].step_control(&sticks[k]).unwrap();
                }
                let bits = |v: &[Stick]| -> Vec<u32> {
                    v.iter()
                        .flat_map(|s| s.to_array().map(f32::to_bits))
                        .collect()
                };
                same &= bits(&sticks[0]) == bits(&sticks[1]);
            }
            same
        };
        assert!(fly(0.0), "no spread: the PID team's sticks");
        assert!(!fly(0.1), "a spread: corrections");
    }

    /// Colored noise has unit variance; β = 2 makes neighbours alike, β = 0 leaves them
    /// independent; the same seed gives the same draws.
    #[test]
    fn colored_noise_has_unit_variance_and_the_asked_correlation() {
        let stats = |beta: f32, n: usize| {
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            let (mut var, mut lag1, mut count) = (0.0f64, 0.0f64, 0.0f64);
            for _ in 0..4000 {
                let x = colored_noise(n, beta, &mut rng);
                assert_eq!(x.len(), n);
                var += x.iter().map(|v| (*v as f64).powi(2)).sum::<f64>() / n as f64;
                lag1 +=
                    x.windows(2).map(|w| w[0] as f64 * w[1] as f64).sum::<f64>() / (n - 1) as f64;
                count += 1.0;
            }
            (var / count, lag1 / count)
        };
        for n in [7, 8, 30] {
            let (var, lag1) = stats(2.0, n);
            assert!((var - 1.0).abs() < 0.1, "β 2, n {n}: variance {var}");
            assert!(lag1 > 0.5, "β 2, n {n}: lag-1 correlation {lag1}");
            let (var, lag1) = stats(0.0, n);
            assert!((var - 1.0).abs() < 0.05, "β 0, n {n}: variance {var}");
            assert!(lag1.abs() < 0.05, "β 0, n {n}: lag-1 correlation {lag1}");
        }
        let draw = || colored_noise(9, 2.0, &mut ChaCha8Rng::seed_from_u64(3));
        assert_eq!(draw(), draw());
    }

    /// With common random numbers the same sequence twice in a population gets the same
    /// return, in every iteration; without, each row has its own draws.
    #[test]
    fn common_random_numbers_give_every_sequence_the_same_noise() {
        let s = Scenario::embedded_default();
        let model = Ensemble::random(45, 12, 3, true, &[24], 3, 2);
        let state = crate::sim::Simulation::new(&s, 3).unwrap().true_state();
        let goal = Vec3::new(2.0, 1.0, 2.5);
        let returns = |common_noise: bool| {
            let cfg = PlannerConfig {
                common_noise,
                horizon: 6,
                particles: 4,
                ..PlannerConfig::default()
            };
            let mut mpc = MpcController::new(&s, model.clone(), cfg).unwrap();
            let targets = mpc.targets(&state, goal);
            let seq = [[0.1f32, -0.2, 0.0, 0.05]; 6];
            let seqs: Vec<[f32; 4]> = seq.iter().chain(seq.iter()).copied().collect();
            let a = mpc.evaluate(&state.to_vector(), &targets, &seqs, 2, 0);
            let b = mpc.evaluate(&state.to_vector(), &targets, &seqs, 2, 1);
            (a, b)
        };
        let (a, b) = returns(true);
        assert_eq!(a[0].to_bits(), a[1].to_bits());
        assert_eq!(a, b, "the same noise in every iteration");
        let (a, _) = returns(false);
        assert_ne!(a[0].to_bits(), a[1].to_bits());
    }

    /// iCEM on corrections with the PID team injected: with no spread it flies the PID team's
    /// sticks exactly; with a spread, its plan's expected return is never below the PID's own
    /// under the model, and the diagnostics say when the PID's closed loop won.
    #[test]
    fn icem_with_the_pid_injected_is_never_worse_than_the_pid_under_the_model() {
        let s = Scenario::embedded_default();
        let model = Ensemble::random(45, 12, 3, true, &[32], 2, 4);
        let cfg = |tilt: f32| PlannerConfig {
            optimizer: Optimizer::Icem,
            residual: Some(ResidualSpread {
                tilt,
                throttle: tilt,
            }),
            inject_base: true,
            horizon: 8,
            knot_steps: 3,
            sequences: 12,
            elites: 3,
            particles: 2,
            iterations: 3,
            ..PlannerConfig::for_scenario(&s, 7)
        };
        let mut mpc = MpcController::new(&s, model.clone(), cfg(0.0)).unwrap();
        let mut pid = TeamController::new(&s);
        let mut sims = [
            crate::sim::Simulation::new(&s, 11).unwrap(),
            crate::sim::Simulation::new(&s, 11).unwrap(),
        ];
        let goal = Vec3::new(2.0, -1.0, 2.5);
        let mut sticks = vec![vec![Stick::from_array([0.0; 4]); 3]; 2];
        for _ in 0..20 {
            let state = sims[0].true_state();
            mpc.act(&state, goal, &mut sticks[0]);
            pid.act(&sims[1].true_state(), goal, &mut sticks[1]);
            let bits = |v: &[Stick]| -> Vec<u32> {
                v.iter()
                    .flat_map(|s| s.to_array().map(f32::to_bits))
                    .collect()
            };
            assert_eq!(bits(&sticks[0]), bits(&sticks[1]));
            for k in 0..2 {
                sims[k].step_control(&sticks[k]).unwrap();
            }
        }
        let mut mpc = MpcController::new(&s, model, cfg(0.3)).unwrap();
        let mut sim = crate::sim::Simulation::new(&s, 11).unwrap();
        let (mut won, mut lost) = (0, 0);
        for _ in 0..15 {
            let state = sim.true_state();
            let mut actions = vec![Stick::from_array([0.0; 4]); 3];
            mpc.act(&state, goal, &mut actions);
            let d = mpc.diagnostics();
            let base = d["base_return"].as_f64().expect("the PID's return") as f32;
            assert!(
                mpc.last_best_return() >= base,
                "{} < {base}",
                mpc.last_best_return()
            );
            if d["base_won"] == true {
                assert_eq!(mpc.last_best_return(), base);
                won += 1;
            } else {
                lost += 1;
            }
            sim.step_control(&actions).unwrap();
        }
        assert!(lost > 0, "a spread finds something ({won} won)");
    }

    #[test]
    fn a_reference_leads_from_the_payload_to_the_goal_within_its_limits() {
        let s = Scenario::embedded_default();
        let model = Ensemble::random(45, 12, 3, true, &[16], 2, 1);
        let cfg = PlannerConfig {
            horizon: 40,
            reference: Some(ReferenceLimits {
                speed_m_s: 1.0,
                accel_m_s2: 0.4,
            }),
            ..PlannerConfig::default()
        };
        let mut mpc = MpcController::new(&s, model.clone(), cfg.clone()).unwrap();
        let state = crate::sim::Simulation::new(&s, 3).unwrap().true_state();
        let start = state.payload.unwrap().position_m;
        let goal = start + Vec3::new(4.0, 0.0, 0.0);
        let targets = mpc.targets(&state, goal);
        // The next plan continues the same reference one step on, wherever the team is.
        let next = mpc.targets(
            &crate::sim::Simulation::new(&s, 4).unwrap().true_state(),
            goal,
        );
        assert_eq!(next[0], targets[1]);
        mpc.reset();
        assert_eq!(mpc.targets(&state, goal), targets);
        assert_eq!(targets.len(), 40);
        let dt = s.world.control_dt_s;
        let mut previous = start;
        for t in &targets {
            let step = t.distance(previous);
            assert!(step <= 1.0 * dt + 1e-4, "{step}");
            assert!(t.distance(goal) < previous.distance(goal) + 1e-4);
            previous = *t;
        }
        // 2 s at 0.4 m/s² from rest: 0.8 m along.
        assert!(
            (targets[39].x - start.x - 0.8).abs() < 0.1,
            "{:?}",
            targets[39]
        );
        // Without a reference every step scores against the goal.
        let mut plain = MpcController::new(&s, model.clone(), PlannerConfig::default()).unwrap();
        assert!(plain.targets(&state, goal).iter().all(|t| *t == goal));
        // Limits that are not positive are refused with a reason.
        let bad = PlannerConfig {
            reference: Some(ReferenceLimits {
                speed_m_s: 0.0,
                accel_m_s2: 0.4,
            }),
            ..cfg
        };
        let err = MpcController::new(&s, model, bad)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("reference"), "{err}");
    }

    #[test]
    fn the_integral_moves_the_aim_only_near_the_goal_and_within_its_limit() {
        let s = Scenario::embedded_default();
        let model = Ensemble::random(45, 12, 3, true, &[16], 2, 1);
        let cfg = PlannerConfig {
            horizon: 3,
            integral: Some(IntegralGain {
                ki: 0.5,
                limit_m: 0.3,
            }),
            ..PlannerConfig::default()
        };
        let mut mpc = MpcController::new(&s, model, cfg).unwrap();
        let state = crate::sim::Simulation::new(&s, 3).unwrap().true_state();
        let at = state.payload.unwrap().position_m;
        // Far from the goal: no correction, the aim is the goal.
        let far = at + Vec3::new(4.0, 0.0, 0.0);
        assert!(mpc.targets(&state, far).iter().all(|t| *t == far));
        // Near it: the aim moves past the goal, away from the payload, up to the limit.
        let near = at + Vec3::new(0.5, 0.0, 0.0);
        for _ in 0..200 {
            mpc.targets(&state, near);
        }
        let aim = mpc.targets(&state, near)[0];
        assert!(
            (aim - near - Vec3::new(0.3, 0.0, 0.0)).length() < 1e-5,
            "{aim:?}"
        );
        mpc.reset();
        assert_eq!(
            mpc.targets(&state, near)[0].x,
            near.x + 0.5 * 0.5 * s.world.control_dt_s
        );
    }

    #[test]
    fn plans_are_the_same_bits_on_every_thread_count_and_kernel_path() {
        // Odd sizes: tiles, row groups and vector widths all have remainders.
        let model = Ensemble::random(45, 12, 3, true, &[40, 24], 3, 11);
        for (optimizer, propagation, version) in [
            (Optimizer::Cem, Propagation::TsInf, 3),
            (Optimizer::Cem, Propagation::Ts1, 3),
            (Optimizer::Random, Propagation::TsInf, 3),
            (Optimizer::Cem, Propagation::Ts1, 4),
            (Optimizer::Icem, Propagation::TsInf, 4),
        ] {
            let cfg = PlannerConfig {
                optimizer,
                propagation,
                version,
                horizon: 4,
                sequences: 37,
                particles: 5,
                elites: 6,
                iterations: 2,
                knot_steps: if optimizer == Optimizer::Icem { 2 } else { 1 },
                ..PlannerConfig::default()
            };
            let reference = plan_bits(&model, &cfg, KernelPath::Scalar, 1);
            for kernel in KernelPath::supported_paths() {
                for threads in [1, 2, 4] {
                    assert_eq!(
                        plan_bits(&model, &cfg, kernel, threads),
                        reference,
                        "{optimizer:?} {propagation:?} on {} with {threads} threads",
                        kernel.name()
                    );
                }
            }
        }
    }

    /// bf16 plans on AMX: the same bits for 1, 2 and 4 threads, near the f32 plans; where the
    /// CPU has no AMX the planner is refused, naming it.
    #[test]
    fn bf16_plans_are_the_same_bits_on_every_thread_count_where_amx_runs() {
        let model = Ensemble::random(45, 12, 3, true, &[40, 24], 3, 11);
        let cfg = PlannerConfig {
            horizon: 4,
            sequences: 37,
            particles: 5,
            elites: 6,
            iterations: 2,
            precision: Precision::Bf16,
            ..PlannerConfig::default()
        };
        let s = Scenario::embedded_default();
        if !amx::available() {
            let err = MpcController::new(&s, model, cfg)
                .err()
                .unwrap()
                .to_string();
            assert!(err.contains("AMX"), "{err}");
            return;
        }
        let reference = plan_bits(&model, &cfg, KernelPath::widest(), 1);
        for threads in [2, 4] {
            assert_eq!(
                plan_bits(&model, &cfg, KernelPath::widest(), threads),
                reference
            );
        }
        let f32_plan = plan_bits(
            &model,
            &PlannerConfig {
                precision: Precision::F32,
                ..cfg.clone()
            },
            KernelPath::widest(),
            1,
        );
        assert_ne!(f32_plan, reference, "bf16 computed in f32?");
    }

    #[test]
    fn a_deadline_cuts_cem_short_and_a_recorded_count_overrides_it() {
        let s = Scenario::embedded_default();
        let model = Ensemble::random(45, 12, 3, true, &[16], 2, 5);
        let cfg = PlannerConfig {
            horizon: 3,
            sequences: 8,
            particles: 2,
            elites: 2,
            iterations: 4,
            ..PlannerConfig::default()
        };
        let state = crate::sim::Simulation::new(&s, 3).unwrap().true_state();
        let goal = Vec3::new(1.0, 0.0, 2.0);
        let iterations = |mpc: &MpcController| mpc.diagnostics()["iterations"].as_u64();
        // Without a deadline every iteration runs.
        let mut full = MpcController::new(&s, model.clone(), cfg.clone()).unwrap();
        let full_action = full.plan(&state, goal);
        assert_eq!(iterations(&full), Some(4));
        // A deadline already spent after the first iteration: one iteration.
        let mut live = MpcController::new(
            &s,
            model.clone(),
            PlannerConfig {
                deadline_s: Some(0.0),
                ..cfg.clone()
            },
        )
        .unwrap();
        live.plan(&state, goal);
        assert_eq!(iterations(&live), Some(1));
        // Told that the step ran four, the same planner runs four despite its deadline, and
        // makes the plan of the planner without one — also when a replayed switch into MPC
        // resets it after the count was given (the order `replay` calls them in).
        live.follow_recorded(&serde_json::json!({ "iterations": 4 }));
        live.reset();
        let replayed = live.plan(&state, goal);
        assert_eq!(iterations(&live), Some(4));
        assert_eq!(replayed.map(f32::to_bits), full_action.map(f32::to_bits));
    }

    #[test]
    fn a_plan_of_another_planner_version_is_refused_with_the_reason() {
        let model = Ensemble::random(45, 12, 3, true, &[8], 1, 1);
        let cfg = PlannerConfig {
            version: 1,
            ..PlannerConfig::default()
        };
        let err = MpcController::new(&Scenario::embedded_default(), model, cfg)
            .err()
            .expect("version 1 refused")
            .to_string();
        assert!(err.contains("planner version 1"), "{err}");
    }

    #[test]
    fn recorded_settings_without_a_version_read_as_version_1() {
        let mut json = serde_json::to_value(PlannerConfig::default()).unwrap();
        json.as_object_mut().unwrap().remove("version");
        let cfg: PlannerConfig = serde_json::from_value(json).unwrap();
        assert_eq!(cfg.version, 1);
        assert_eq!(PlannerConfig::default().version, PLANNER_VERSION);
    }
}
