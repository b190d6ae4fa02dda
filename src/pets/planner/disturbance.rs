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
    buffers: kernel::Buffers,
    x: Vec<f32>,
    features: Vec<f32>,
}

impl Observer {
    pub(super) fn new(cfg: DisturbanceObserver, model: std::sync::Arc<Ensemble>) -> Observer {
        let bodies = model.drones + usize::from(model.payload);
        let velocities = (0..bodies)
            .flat_map(|b| (3..6).map(move |k| DRONE_STATE_DIM * b + k))
            .filter(|&j| j < model.state_dim)
            .collect();
        Observer {
            cfg,
            members: model.members.iter().map(PackedMember::pack).collect(),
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
    }

    /// Takes the residual of the step that led to `state`: the observed change of each
    /// velocity less the members' mean prediction from the last state and action.
    pub(super) fn observe(&mut self, kernel: KernelPath, state: &[f32]) {
        let Some((last, action)) = self.last.take() else {
            return;
        };
        let m = &*self.model;
        self.x.clear();
        crate::pets::dataset::model_features(
            &last,
            m.drones,
            m.payload,
            m.leader,
            &mut self.features,
        );
        self.x.extend(
            self.features
                .iter()
                .enumerate()
                .map(|(i, v)| m.state_norm.apply(i, *v)),
        );
        self.x.extend(
            action
                .iter()
                .enumerate()
                .map(|(i, v)| m.action_norm.apply(i, *v)),
        );
        let mut predicted = vec![0.0f32; self.velocities.len()];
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
    }

    /// Keeps the state and the joint action flown from it for the next residual.
    pub(super) fn remember(&mut self, state: Vec<f32>, actions: &[Stick]) {
        let a = actions.iter().flat_map(|s| s.to_array()).collect();
        self.last = Some((state, a));
    }

    /// The push to add to value `j` at imagined step `t` (0 outside the velocities).
    #[inline(always)]
    pub(super) fn push_at(&self, t: usize, dt_s: f32) -> Vec<(usize, f32)> {
        let fade = self.cfg.fade(t, dt_s);
        self.velocities
            .iter()
            .map(|&j| (j, self.estimate[j] * fade))
            .collect()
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
