//! Offset-free MPC ([`DisturbanceObserver`]): what the learned model missed on the last step.
//! The model was learned in a calm world — it cannot know the gust blowing now, so a plan made
//! with it expects a payload pushed off the goal to swing back by itself and waits. Each body's
//! velocity change the model did not predict is the gust's push (and the model's own bias
//! where the team is); averaged over about a second, it is added to every imagined step, fading
//! as the gust's expectation does, and the plans lean into it.

use super::*;
use crate::sim::state::DRONE_STATE_DIM;

/// The estimate and what it is made from.
pub(super) struct Observer {
    cfg: DisturbanceObserver,
    model: std::sync::Arc<Ensemble>,
    members: Vec<PackedMember>,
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
    buffers: kernel::Buffers,
    x: Vec<f32>,
    features: Vec<f32>,
    predicted: Vec<f32>,
}

impl Observer {
    pub(super) fn new(
        cfg: DisturbanceObserver,
        model: std::sync::Arc<Ensemble>,
        horizon: usize,
        dt_s: f32,
    ) -> Observer {
        let bodies = model.drones + usize::from(model.payload);
        let velocities: Vec<usize> = (0..bodies)
            .flat_map(|b| (3..6).map(move |k| DRONE_STATE_DIM * b + k))
            .filter(|&j| j < model.state_dim)
            .collect();
        Observer {
            cfg,
            members: model.members.iter().map(PackedMember::pack).collect(),
            pushes: vec![0.0; horizon * velocities.len()],
            fades: (0..horizon).map(|t| cfg.fade(t, dt_s)).collect(),
            predicted: vec![0.0; velocities.len()],
            velocities,
            last: None,
            estimate: vec![0.0; model.state_dim],
            buffers: kernel::Buffers::default(),
            x: Vec::new(),
            features: Vec::new(),
            model,
        }
    }

    /// Forgets the flight (a new episode, or a switch into MPC).
    pub(super) fn reset(&mut self) {
        self.last = None;
        self.estimate.iter_mut().for_each(|v| *v = 0.0);
        self.pushes.iter_mut().for_each(|v| *v = 0.0);
    }

    /// Takes the residual of the step that led to `state`: the observed change of each
    /// velocity less the members' mean prediction from the last state and action.
    pub(super) fn observe(&mut self, kernel: KernelPath, state: &[f32]) {
        let Some((last, action)) = self.last.take() else {
            return;
        };
        let m = &*self.model;
        self.x.clear();
        crate::pets::dataset::push_model_input(
            m.layout(),
            &last,
            &action,
            [&m.state_norm, &m.action_norm],
            &mut self.features,
            &mut self.x,
        );
        // The members' summed predictions of the velocities.
        let predicted = &mut self.predicted;
        predicted.iter_mut().for_each(|p| *p = 0.0);
        for member in &self.members {
            let y = kernel::forward(kernel, member, &self.x, m.input_dim(), 1, &mut self.buffers);
            for (p, &j) in predicted.iter_mut().zip(&self.velocities) {
                *p += m.delta_norm.invert(j, y[j]);
            }
        }
        let n = self.members.len().max(1) as f32;
        let g = self.cfg.gain;
        for (p, &j) in predicted.iter().zip(&self.velocities) {
            let residual = (state[j] - last[j]) - p / n;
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

    /// The payload's estimated push as an acceleration, m/s² (diagnostics).
    pub(super) fn payload_accel_m_s2(&self, dt_s: f32) -> Option<[f32; 3]> {
        let m = &*self.model;
        m.payload.then(|| {
            let b = DRONE_STATE_DIM * m.drones + 3;
            [0, 1, 2].map(|k| self.estimate[b + k] / dt_s)
        })
    }
}
