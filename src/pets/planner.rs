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

mod attachment;
mod config;
mod disturbance;
mod hold;
mod icem;
mod presets;
mod rollout;
#[cfg(test)]
mod tests;

use crate::nn::cpu::default_threads;
pub use attachment::{Engine, ModelAttachment};
pub use config::*;
pub use icem::colored_noise;
pub use presets::SWING_REFERENCE_PLAN;
use rollout::{Rollouts, TileScratch, TILE_ROWS};

/// What the planner imagines the future with.
enum Dynamics {
    /// The learned ensemble (PETS).
    Learned(std::sync::Arc<Ensemble>),
    /// The simulator itself, restarted from the observed state for every rollout: a check of
    /// planner and reward that leaves the model out (particles differ in their wind).
    Simulator(std::sync::Arc<Scenario>),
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
    /// The steps the present plan's rollouts run: the horizon, or the near-goal horizon.
    rollout_steps: usize,
    /// `lean_limit`: the average horizontal direction from the drones' centroid to the
    /// payload while it held (its length is the sine of the static lean).
    lean_xy: Vec3,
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
    /// Offset-free MPC's estimate of what the model misses (`cfg.disturbance`).
    observer: Option<disturbance::Observer>,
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
                    && cfg.reference_weight == 0.0
                    && cfg.sample_noise
                    && !cfg.common_noise
                    && cfg.reference_plan.is_none()),
            "iCEM, knots, the injected PID, risk, correction costs, mean rollouts, common \
             random numbers and planned references need planner version 4"
        );
        super::ensure!(
            cfg.reference_weight == 0.0
                || (cfg.reference_plan.is_some() && cfg.reference_weight.is_finite()),
            "a reference weight needs a planned reference (--plan-reference)"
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
        hold::check(&cfg)?;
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
        let observer = match cfg.disturbance {
            None => None,
            Some(d) => {
                super::ensure!(
                    d.gain > 0.0 && d.gain <= 1.0 && d.hold_s >= 0.0 && d.hold_s.is_finite(),
                    "the disturbance observer needs a gain in (0, 1] and a hold time ≥ 0 s"
                );
                Some(match &dynamics {
                    Dynamics::Learned(m) => disturbance::Observer::new(
                        d,
                        std::sync::Arc::clone(m),
                        cfg.horizon,
                        s.world.control_dt_s,
                    ),
                    Dynamics::Simulator(world) => disturbance::Observer::simulated(
                        d,
                        std::sync::Arc::clone(world),
                        cfg.seed,
                        template.clone(),
                        cfg.horizon,
                    ),
                })
            }
        };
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
        let horizon = cfg.horizon;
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
                    .map(|member| {
                        LanesMember::pack(&PackedMember::pack(member))
                            .with_fma_silu(cfg.version >= 5)
                    })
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
            rollout_steps: horizon,
            lean_xy: Vec3::ZERO,
            last_best_return: 0.0,
            last_iterations: 0,
            recorded_iterations: None,
            last_elites: Vec::new(),
            last_sequences: 0,
            last_base_won: false,
            last_base_return: None,
            observer,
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
        let w = self.cfg.reference_weight;
        if w != 0.0 && self.cfg.reference_plan.is_some() {
            let h = self.cfg.horizon;
            let base = self.base_sequence();
            for (c, score) in scores.iter_mut().enumerate() {
                let distance: f32 = seqs[c * h..(c + 1) * h]
                    .iter()
                    .zip(&base)
                    .map(|(a, b)| {
                        let d = [a[0] - b[0], a[1] - b[1], a[3] - b[3]];
                        d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
                    })
                    .sum();
                *score -= w * distance;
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
        let steps = self.rollout_steps;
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
            for t in 0..steps {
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
                        let mut now = sim.true_state();
                        // Offset-free MPC, as the learned rollouts do it: what the calm
                        // world missed on the last flown step, added to the velocities.
                        if let Some(o) = &self.observer {
                            let mut v = now.to_vector();
                            for (j, push) in o.pushes_at(t) {
                                v[j] += push;
                            }
                            now.fill_from_vector(&v);
                            sim.set_state(&now);
                        }
                        let mut r = self.rewards.reward(&now, sticks, targets[t]);
                        if t + 1 == steps {
                            r += self.rewards.terminal(&now, self.goal_m);
                        }
                        total += if r.is_finite() { r } else { -1e6 };
                    }
                    // A crash costs as much as the worst imaginable rest of the horizon.
                    _ => {
                        total -= 100.0 * (steps - t) as f32;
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
        self.prepare_hold(state, goal);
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

/// Adds a planned correction (roll, pitch, —, throttle) to a stick, within the stick's range.
fn correct(stick: &mut Stick, c: [f32; 4]) {
    stick.roll = (stick.roll + c[0]).clamp(-1.0, 1.0);
    stick.pitch = (stick.pitch + c[1]).clamp(-1.0, 1.0);
    stick.throttle = (stick.throttle + c[3]).clamp(-1.0, 1.0);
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
        self.lean_xy = Vec3::ZERO;
        self.observe_lean_shift();
        if let Some(team) = &mut self.base {
            team.reset();
        }
        self.base_step = None;
        self.last_elites.clear();
        if let Some(o) = &mut self.observer {
            o.reset();
        }
        // A recorded iteration count is kept: a replayed switch into MPC resets the planner
        // after the count for that very step was given.
    }

    fn act(&mut self, state: &TeamState, goal_m: Vec3, actions: &mut [Stick]) {
        let observed = self.observer.is_some().then(|| state.to_vector());
        if let (Some(o), Some(now)) = (&mut self.observer, &observed) {
            o.observe(self.kernel, now);
        }
        self.act_planned(state, goal_m, actions);
        if let (Some(o), Some(now)) = (&mut self.observer, observed) {
            o.remember(now, actions);
        }
    }

    fn diagnostics(&self) -> serde_json::Value {
        let mut d = serde_json::json!({
            "plans": self.plans,
            "best_expected_return": self.last_best_return,
            "iterations": self.last_iterations,
            "sequences": self.last_sequences,
            "base_won": self.last_base_won,
            "base_return": self.last_base_return,
            "payload_correction_m": self.correction_m.to_array(),
        });
        if let Some(push) = self
            .observer
            .as_ref()
            .and_then(|o| o.payload_accel_m_s2(self.dt_s))
        {
            d["payload_disturbance_m_s2"] = serde_json::json!(push);
        }
        if self.cfg.near_goal.is_some() {
            d["rollout_steps"] = serde_json::json!(self.rollout_steps);
        }
        if self.cfg.lean_limit.is_some() {
            d["lean_limit_shift_deg"] =
                serde_json::json!(self.rewards.pendulum_limit_shift_rad.to_degrees());
        }
        d
    }

    fn follow_recorded(&mut self, diagnostics: &serde_json::Value) {
        self.recorded_iterations = diagnostics
            .get("iterations")
            .and_then(|v| v.as_u64())
            .map(|v| v as usize);
    }
}

impl MpcController {
    /// One control step's plan and the team's actions from it.
    fn act_planned(&mut self, state: &TeamState, goal_m: Vec3, actions: &mut [Stick]) {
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
}
