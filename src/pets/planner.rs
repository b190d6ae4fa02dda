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
use super::fastmath;
use super::forward::{forward, Scratch};
use super::model::Ensemble;
use crate::control::formation::FormationLaw;
use crate::control::team::formation_laws;
use crate::control::{Controller, Stick};
use crate::reward::RewardModel;
use crate::scenario::Scenario;
use crate::sim::rng::{fill_standard_normal, standard_normal};
use crate::sim::state::TeamState;
use crate::sim::CableGeometry;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::glamx::Vec3;
use serde::{Deserialize, Serialize};

/// How sequences are searched.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Optimizer {
    /// N uniform random sequences, keep the best (the thesis).
    Random,
    /// Cross-entropy method: a Gaussian refined towards its elites (the PETS paper).
    Cem,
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
}

impl Default for PlannerConfig {
    fn default() -> Self {
        PlannerConfig {
            optimizer: Optimizer::Cem,
            horizon: 10,
            sequences: 100,
            particles: 10,
            propagation: Propagation::TsInf,
            elites: 10,
            iterations: 3,
            alpha: 0.1,
            seed: 1,
        }
    }
}

/// What the planner imagines the future with.
enum Dynamics {
    /// The learned ensemble (PETS).
    Learned(std::sync::Arc<Ensemble>),
    /// The simulator itself, restarted from the observed state for every rollout: a check of
    /// planner and reward that leaves the model out (particles differ in their wind).
    Simulator(std::sync::Arc<Scenario>),
}

/// What a recording attaches for an MPC (`schema::MODEL_ATTACHMENT`): the model and the
/// planner settings, from which `replay --replan` rebuilds the same controller.
pub fn recording_attachment(model: &Ensemble, cfg: &PlannerConfig) -> serde_json::Result<Vec<u8>> {
    serde_json::to_vec(&serde_json::json!({ "planner": cfg, "model": model }))
}

/// The MPC controller: plans the leader, the followers hold formation.
pub struct MpcController {
    dynamics: Dynamics,
    cfg: PlannerConfig,
    laws: Vec<Option<FormationLaw>>,
    rewards: RewardModel,
    leader: usize,
    rng: ChaCha8Rng,
    mean: Vec<[f32; 4]>,
    scratch: Scratch,
    /// The leader's hover stick: where CEM's search starts.
    hover: [f32; 4],
    /// Heading the leader holds, rad, and the gain that holds it.
    yaw_setpoint_rad: f32,
    yaw_kp: f32,
    plans: u64,
    last_best_return: f32,
    template: TeamState,
}

impl MpcController {
    /// An MPC for a scenario with a model that fits it.
    pub fn new(s: &Scenario, model: Ensemble, cfg: PlannerConfig) -> anyhow::Result<MpcController> {
        model.check_fits(s)?;
        Self::with_dynamics(s, Dynamics::Learned(std::sync::Arc::new(model)), cfg)
    }

    /// An MPC that plans with the simulator as its model (see [`Dynamics::Simulator`]).
    pub fn with_simulator(s: &Scenario, cfg: PlannerConfig) -> anyhow::Result<MpcController> {
        Self::with_dynamics(s, Dynamics::Simulator(std::sync::Arc::new(s.clone())), cfg)
    }

    fn with_dynamics(
        s: &Scenario,
        dynamics: Dynamics,
        cfg: PlannerConfig,
    ) -> anyhow::Result<MpcController> {
        anyhow::ensure!(
            cfg.horizon >= 1 && cfg.sequences >= 1 && cfg.particles >= 1,
            "empty planner"
        );
        let rewards = RewardModel::new(s, CableGeometry::nominal(s).map_err(anyhow::Error::msg)?);
        let template = TeamState::from_vector(
            &vec![0.0; crate::sim::state::state_dim(s.team.drones, s.payload.enabled)],
            s.team.drones,
            s.payload.enabled,
        )
        .ok_or_else(|| anyhow::anyhow!("state layout"))?;
        let mapper = crate::control::team::stick_mappers(s)[s.team.leader];
        let level = crate::sim::state::DroneState {
            position_m: Vec3::ZERO,
            velocity_m_s: Vec3::ZERO,
            attitude_rad: Vec3::ZERO,
            body_rates_rad_s: Vec3::ZERO,
        };
        let hover = mapper.stick(Vec3::ZERO, 0.0, &level).to_array();
        Ok(MpcController {
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            mean: vec![hover; cfg.horizon],
            hover,
            yaw_setpoint_rad: s.pid.yaw_setpoint_deg.to_radians(),
            yaw_kp: s.pid.yaw.kp,
            laws: formation_laws(s),
            leader: s.team.leader,
            rewards,
            dynamics,
            cfg,
            scratch: Scratch::default(),
            plans: 0,
            last_best_return: 0.0,
            template,
        })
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
    pub fn evaluate(&mut self, state: &[f32], goal: Vec3, seqs: &[[f32; 4]], n: usize) -> Vec<f32> {
        match &self.dynamics {
            Dynamics::Learned(_) => self.evaluate_learned(state, goal, seqs, n),
            Dynamics::Simulator(s) => {
                let s = std::sync::Arc::clone(s);
                self.evaluate_simulated(&s, state, goal, seqs, n)
            }
        }
    }

    /// Returns with the simulator as the model: every row a fresh world set to `state`.
    fn evaluate_simulated(
        &self,
        s: &Scenario,
        state: &[f32],
        goal: Vec3,
        seqs: &[[f32; 4]],
        n: usize,
    ) -> Vec<f32> {
        let (h, p) = (self.cfg.horizon, self.cfg.particles);
        let mut start = self.template.clone();
        start.fill_from_vector(state);
        let mut sticks = Vec::new();
        (0..n)
            .map(|c| {
                let mut total = 0.0f32;
                for particle in 0..p {
                    let seed = self.cfg.seed ^ (self.plans << 8) ^ particle as u64;
                    let Ok(mut sim) = crate::sim::Simulation::new(s, seed) else {
                        return f32::NEG_INFINITY;
                    };
                    sim.set_state(&start);
                    for t in 0..h {
                        let now = sim.true_state();
                        self.joint_action(&now, seqs[c * h + t], &mut sticks);
                        match sim.step_control(&sticks) {
                            Ok(None) => {
                                let r = self.rewards.reward(&sim.true_state(), &sticks, goal);
                                total += if r.is_finite() { r } else { -1e6 };
                            }
                            // A crash costs as much as the worst imaginable rest of the horizon.
                            _ => {
                                total -= 100.0 * (h - t) as f32;
                                break;
                            }
                        }
                    }
                }
                total / p as f32
            })
            .collect()
    }

    fn evaluate_learned(
        &mut self,
        state: &[f32],
        goal: Vec3,
        seqs: &[[f32; 4]],
        n: usize,
    ) -> Vec<f32> {
        let Dynamics::Learned(model) = &self.dynamics else {
            unreachable!("evaluate_learned without a learned model")
        };
        let model = std::sync::Arc::clone(model);
        let (s_dim, a_dim) = (model.state_dim, model.action_dim);
        let (h, p) = (self.cfg.horizon, self.cfg.particles);
        let members = model.members.len();
        let rows = n * p;
        let mut states: Vec<f32> = Vec::with_capacity(rows * s_dim);
        for _ in 0..rows {
            states.extend_from_slice(state);
        }
        let mut returns = vec![0.0f32; rows];
        let mut decoded = self.template.clone();
        let mut sticks = Vec::with_capacity(a_dim / 4);
        // The joint action of every row, kept as sticks (the model reads their values, the
        // reward the sticks themselves).
        let per_row = a_dim / 4;
        let mut joint = vec![Stick::default(); rows * per_row];
        let mut assignment = vec![0usize; rows];
        let mut inputs: Vec<f32> = Vec::new();
        let mut index: Vec<usize> = Vec::new();
        let mut features: Vec<f32> = Vec::with_capacity(s_dim);
        let mut noise: Vec<f32> = Vec::new();
        let mut spread = vec![0.0f32; s_dim];
        let drones = model.drones;
        for t in 0..h {
            // Joint actions: the candidate's leader action, the formation law for followers.
            for r in 0..rows {
                decoded.fill_from_vector(&states[r * s_dim..(r + 1) * s_dim]);
                self.joint_action(&decoded, seqs[(r / p) * h + t], &mut sticks);
                joint[r * per_row..(r + 1) * per_row].copy_from_slice(&sticks);
            }
            for (r, m) in assignment.iter_mut().enumerate() {
                *m = match self.cfg.propagation {
                    Propagation::TsInf => (r % p) % members,
                    Propagation::Ts1 => self.rng.random_range(0..members),
                };
            }
            for member in 0..members {
                index.clear();
                index.extend((0..rows).filter(|r| assignment[*r] == member));
                if index.is_empty() {
                    continue;
                }
                inputs.clear();
                for &r in &index {
                    let st = &states[r * s_dim..(r + 1) * s_dim];
                    super::dataset::model_features(
                        st,
                        drones,
                        model.payload,
                        model.leader,
                        &mut features,
                    );
                    inputs.extend(
                        features
                            .iter()
                            .enumerate()
                            .map(|(i, v)| model.state_norm.apply(i, *v)),
                    );
                    inputs.extend(
                        joint[r * per_row..(r + 1) * per_row]
                            .iter()
                            .flat_map(|st| st.to_array())
                            .enumerate()
                            .map(|(i, v)| model.action_norm.apply(i, v)),
                    );
                }
                noise.resize(index.len() * s_dim, 0.0);
                fill_standard_normal(&mut self.rng, &mut noise);
                let out = forward(&model, member, &inputs, index.len(), &mut self.scratch);
                for (k, &r) in index.iter().enumerate() {
                    let (mean, raw) = out[k * 2 * s_dim..(k + 1) * 2 * s_dim].split_at(s_dim);
                    fastmath::spread_from_logvar(
                        raw,
                        &model.min_logvar,
                        &model.max_logvar,
                        &mut spread,
                    );
                    let noise = &noise[k * s_dim..(k + 1) * s_dim];
                    for j in 0..s_dim {
                        let z = mean[j] + spread[j] * noise[j];
                        let delta = model.delta_norm.invert(j, z);
                        let x = &mut states[r * s_dim + j];
                        *x += delta;
                        if is_angle(j, drones) {
                            *x = crate::control::pid::wrap_angle(*x);
                        }
                    }
                }
            }
            for r in 0..rows {
                decoded.fill_from_vector(&states[r * s_dim..(r + 1) * s_dim]);
                let reward =
                    self.rewards
                        .reward(&decoded, &joint[r * per_row..(r + 1) * per_row], goal);
                returns[r] += if reward.is_finite() { reward } else { -1e6 };
            }
        }
        (0..n)
            .map(|c| returns[c * p..(c + 1) * p].iter().sum::<f32>() / p as f32)
            .collect()
    }

    /// Plans from `state` and returns the leader's first action.
    pub fn plan(&mut self, state: &TeamState, goal: Vec3) -> [f32; 4] {
        self.plans += 1;
        let h = self.cfg.horizon;
        let current = state.to_vector();
        match self.cfg.optimizer {
            Optimizer::Random => {
                let n = self.cfg.sequences;
                let seqs: Vec<[f32; 4]> = (0..n * h)
                    .map(|_| [0; 4].map(|_| self.rng.random_range(-1.0f32..=1.0)))
                    .collect();
                let returns = self.evaluate(&current, goal, &seqs, n);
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
                let mut std = vec![[0.25f32, 0.25, 0.0, 0.15]; h];
                let n = self.cfg.sequences;
                let elites = self.cfg.elites.clamp(1, n);
                for _ in 0..self.cfg.iterations.max(1) {
                    let seqs: Vec<[f32; 4]> = (0..n * h)
                        .map(|i| {
                            let t = i % h;
                            let mut a = [0.0f32; 4];
                            for k in 0..4 {
                                a[k] = (self.mean[t][k]
                                    + std[t][k] * standard_normal(&mut self.rng))
                                .clamp(-1.0, 1.0);
                            }
                            a
                        })
                        .collect();
                    let returns = self.evaluate(&current, goal, &seqs, n);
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
                self.mean[0]
            }
        }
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
    }

    fn act(&mut self, state: &TeamState, goal_m: Vec3, actions: &mut [Stick]) {
        let leader = self.plan(state, goal_m);
        let mut joint = Vec::new();
        self.joint_action(state, leader, &mut joint);
        actions.copy_from_slice(&joint);
    }

    fn diagnostics(&self) -> serde_json::Value {
        serde_json::json!({ "plans": self.plans, "best_expected_return": self.last_best_return })
    }
}
