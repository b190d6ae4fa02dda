//! Offset-free MPC ([`DisturbanceObserver`]): what the learned model missed on the last step.
//! The model was learned in a calm world — it cannot know the gust blowing now, so a plan made
//! with it expects a payload pushed off the goal to swing back by itself and waits. Each body's
//! velocity change the model did not predict is the gust's push (and the model's own bias
//! where the team is); averaged over about a second, it is added to every imagined step, fading
//! as the gust's expectation does, and the plans lean into it. The oracle (the simulator as
//! the model, planning in the calm mean world) takes the same residuals from the simulator's
//! own one-step prediction, so its row tells the planner's share from the model's.

use super::*;
use crate::sim::state::DRONE_STATE_DIM;

/// What predicts the last step: the learned members' mean, or the simulator (the oracle's
/// calm mean world) restarted from the last observed state.
enum Predictor {
    Learned {
        model: std::sync::Arc<Ensemble>,
        members: Vec<PackedMember>,
        buffers: kernel::Buffers,
        x: Vec<f32>,
        features: Vec<f32>,
    },
    Simulated {
        world: std::sync::Arc<Scenario>,
        seed: u64,
        start: TeamState,
    },
}

/// The estimate and what it is made from.
pub(super) struct Observer {
    cfg: DisturbanceObserver,
    predictor: Predictor,
    /// The state values it estimates: every body's velocity (the others are the model's).
    velocities: Vec<usize>,
    /// The last observed state and the joint action flown from it.
    last: Option<(Vec<f32>, Vec<f32>)>,
    /// Per state value: the smoothed residual, state units per control step.
    estimate: Vec<f32>,
    /// What each imagined step adds to each of `velocities` (step after step): the estimate
    /// faded, made once per control step for every rollout to read.
    pushes: Vec<f32>,
    /// exp(−t·dt/hold_s) of each imagined step.
    fades: Vec<f32>,
    /// The predicted change of each of `velocities` over the last step.
    predicted: Vec<f32>,
}

impl Observer {
    /// An observer of what the learned `model` misses.
    pub(super) fn new(
        cfg: DisturbanceObserver,
        model: std::sync::Arc<Ensemble>,
        horizon: usize,
        dt_s: f32,
    ) -> Observer {
        let (drones, payload, state_dim) = (model.drones, model.payload, model.state_dim);
        let predictor = Predictor::Learned {
            members: model.members.iter().map(PackedMember::pack).collect(),
            buffers: kernel::Buffers::default(),
            x: Vec::new(),
            features: Vec::new(),
            model,
        };
        Self::with_predictor(cfg, predictor, (drones, payload, state_dim), horizon, dt_s)
    }

    /// An observer of what the oracle's `world` (the simulator, as it plans with it) misses.
    pub(super) fn simulated(
        cfg: DisturbanceObserver,
        world: std::sync::Arc<Scenario>,
        seed: u64,
        start: TeamState,
        horizon: usize,
    ) -> Observer {
        let (drones, payload) = (world.team.drones, world.payload.enabled);
        let dims = (
            drones,
            payload,
            crate::sim::state::state_dim(drones, payload),
        );
        let dt_s = world.world.control_dt_s;
        let predictor = Predictor::Simulated { world, seed, start };
        Self::with_predictor(cfg, predictor, dims, horizon, dt_s)
    }

    fn with_predictor(
        cfg: DisturbanceObserver,
        predictor: Predictor,
        (drones, payload, state_dim): (usize, bool, usize),
        horizon: usize,
        dt_s: f32,
    ) -> Observer {
        let bodies = drones + usize::from(payload);
        let velocities: Vec<usize> = (0..bodies)
            .flat_map(|b| (3..6).map(move |k| DRONE_STATE_DIM * b + k))
            .filter(|&j| j < state_dim)
            .collect();
        Observer {
            cfg,
            predictor,
            pushes: vec![0.0; horizon * velocities.len()],
            fades: (0..horizon).map(|t| cfg.fade(t, dt_s)).collect(),
            predicted: vec![0.0; velocities.len()],
            velocities,
            last: None,
            estimate: vec![0.0; state_dim],
        }
    }

    /// Forgets the flight (a new episode, or a switch into MPC).
    pub(super) fn reset(&mut self) {
        self.last = None;
        self.estimate.iter_mut().for_each(|v| *v = 0.0);
        self.pushes.iter_mut().for_each(|v| *v = 0.0);
    }

    /// Takes the residual of the step that led to `state`: the observed change of each
    /// velocity less the predicted one from the last state and action.
    pub(super) fn observe(&mut self, kernel: KernelPath, state: &[f32]) {
        let Some((last, action)) = self.last.take() else {
            return;
        };
        if !self.predict(kernel, &last, &action) {
            return;
        }
        let g = self.cfg.gain;
        for (p, &j) in self.predicted.iter().zip(&self.velocities) {
            let residual = (state[j] - last[j]) - p;
            if residual.is_finite() {
                self.estimate[j] = (1.0 - g) * self.estimate[j] + g * residual;
            }
        }
        let v = self.velocities.len();
        for (t, fade) in self.fades.iter().enumerate() {
            for (k, &j) in self.velocities.iter().enumerate() {
                self.pushes[t * v + k] = self.estimate[j] * fade;
            }
        }
    }

    /// Fills `predicted` with each velocity's predicted change over the step from `last`
    /// under the joint `action`; false where there is no prediction (the simulator refused
    /// the step: the residual is then not taken).
    fn predict(&mut self, kernel: KernelPath, last: &[f32], action: &[f32]) -> bool {
        let predicted = &mut self.predicted;
        match &mut self.predictor {
            Predictor::Learned {
                model,
                members,
                buffers,
                x,
                features,
            } => {
                let m = &**model;
                x.clear();
                crate::pets::dataset::push_model_input(
                    m.layout(),
                    last,
                    action,
                    [&m.state_norm, &m.action_norm],
                    features,
                    x,
                );
                // The members' mean prediction of the velocities' change.
                predicted.iter_mut().for_each(|p| *p = 0.0);
                for member in members.iter() {
                    let y = kernel::forward(kernel, member, x, m.input_dim(), 1, buffers);
                    for (p, &j) in predicted.iter_mut().zip(&self.velocities) {
                        *p += m.delta_norm.invert(j, y[j]);
                    }
                }
                let n = members.len().max(1) as f32;
                predicted.iter_mut().for_each(|p| *p /= n);
                true
            }
            Predictor::Simulated { world, seed, start } => {
                let Ok(mut sim) = crate::sim::Simulation::new(world, *seed) else {
                    return false;
                };
                start.fill_from_vector(last);
                sim.set_state(start);
                let sticks: Vec<Stick> = action
                    .chunks_exact(4)
                    .map(|a| Stick::from_array([a[0], a[1], a[2], a[3]]))
                    .collect();
                if !matches!(sim.step_control(&sticks), Ok(None)) {
                    return false;
                }
                let next = sim.true_state().to_vector();
                for (p, &j) in predicted.iter_mut().zip(&self.velocities) {
                    *p = next[j] - last[j];
                }
                true
            }
        }
    }

    /// Keeps the state and the joint action flown from it for the next residual.
    pub(super) fn remember(&mut self, state: Vec<f32>, actions: &[Stick]) {
        let a = actions.iter().flat_map(|s| s.to_array()).collect();
        self.last = Some((state, a));
    }

    /// The state values imagined step `t` pushes, and by how much.
    #[inline(always)]
    pub(super) fn pushes_at(&self, t: usize) -> impl Iterator<Item = (usize, f32)> + '_ {
        let v = self.velocities.len();
        self.velocities
            .iter()
            .copied()
            .zip(self.pushes[t * v..(t + 1) * v].iter().copied())
    }

    /// The estimate, per state value and control step.
    #[cfg(test)]
    pub(super) fn estimate(&self) -> &[f32] {
        &self.estimate
    }

    /// The payload's estimated push as an acceleration, m/s² (diagnostics): its velocities are
    /// the last three the observer estimates.
    pub(super) fn payload_accel_m_s2(&self, dt_s: f32) -> Option<[f32; 3]> {
        let payload = match &self.predictor {
            Predictor::Learned { model, .. } => model.payload,
            Predictor::Simulated { world, .. } => world.payload.enabled,
        };
        let v = &self.velocities;
        payload.then(|| [0, 1, 2].map(|k| self.estimate[v[v.len() - 3 + k]] / dt_s))
    }
}
