//! What the planner does differently while the payload holds near the goal: the near-goal
//! horizon (`PlannerConfig::near_goal`) and the pendulum limit raised by the payload's lean in
//! the wind (`PlannerConfig::lean_limit`).

use super::*;

/// Refuses hold settings that cannot work.
pub(super) fn check(cfg: &PlannerConfig) -> super::super::Result<()> {
    if let Some(l) = cfg.lean_limit {
        super::super::ensure!(
            l.gain > 0.0 && l.gain <= 1.0,
            "the lean limit's average weight must be in (0, 1]"
        );
    }
    if let Some(n) = cfg.near_goal {
        super::super::ensure!(
            (1..=cfg.horizon).contains(&n.horizon) && n.radius_m > 0.0,
            "a near-goal horizon needs 1 to {} steps (the horizon) and a positive radius",
            cfg.horizon
        );
    }
    Ok(())
}

impl MpcController {
    /// Before a plan from `state` toward `goal`: how many steps its rollouts run, and (with
    /// the lean limit) the lean learned so far.
    pub(super) fn prepare_hold(&mut self, state: &TeamState, goal: Vec3) {
        self.rollout_steps = match self.cfg.near_goal {
            Some(n) if (goal - state.carried_position_m(self.leader)).length() < n.radius_m => {
                n.horizon
            }
            _ => self.cfg.horizon,
        };
        if let Some(l) = self.cfg.lean_limit {
            self.observe_lean(state, goal, l.gain);
        }
    }

    /// `lean_limit`: averages the payload's lean from `state` if it holds near `goal`, and
    /// raises the rollouts' pendulum limit by it.
    fn observe_lean(&mut self, state: &TeamState, goal: Vec3, gain: f32) {
        let holding = state.payload.as_ref().is_some_and(|p| {
            (goal - p.position_m).length() < LEAN_HOLD_RADIUS_M
                && p.velocity_m_s.length() < LEAN_HOLD_SPEED_M_S
        });
        // Only while holding: the centroid is not computed on every plan in transit.
        let down = holding
            .then(|| crate::reward::pendulum_down(state))
            .flatten();
        if let Some(down) = down.filter(|d| d.length() > 1e-6) {
            let len = down.length();
            let direction = Vec3::new(down.x / len, down.y / len, 0.0);
            self.lean_xy += (direction - self.lean_xy) * gain;
        }
        self.observe_lean_shift();
    }

    /// Sets the limit's shift from the averaged lean (both rewards: the oracle's and the
    /// learned rollouts').
    pub(super) fn observe_lean_shift(&mut self) {
        let shift = libm::asinf(self.lean_xy.length().min(1.0));
        self.rewards.pendulum_limit_shift_rad = shift;
        self.imagined.set_pendulum_limit_shift(shift);
    }
}
