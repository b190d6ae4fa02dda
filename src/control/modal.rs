//! The session controller: one mode active at a time (teleop, PID or, where a planner was
//! given, MPC), switched live by operator input. Switching resets the mode that takes over, so
//! it starts from the present state.

use super::team::TeamController;
use super::teleop::TeleopController;
use super::{Controller, Mode, OperatorInput, Stick};
use crate::scenario::Scenario;
use crate::sim::state::TeamState;
use rapier3d::glamx::Vec3;

/// Teleop, PID and an optional planner behind one controller; `OperatorInput::Mode` switches
/// between them. A switch to MPC without a planner is ignored (the caller says why).
pub struct ModalController {
    mode: Mode,
    initial_mode: Mode,
    teleop: TeleopController,
    pid: TeamController,
    planner: Option<Box<dyn Controller>>,
}

impl std::fmt::Debug for ModalController {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ModalController")
            .field("mode", &self.mode)
            .field("planner", &self.planner.as_ref().map(|p| p.name()))
            .finish_non_exhaustive()
    }
}

impl ModalController {
    /// A modal controller for a scenario, starting in `mode` (teleop or PID).
    pub fn new(s: &Scenario, mode: Mode) -> ModalController {
        Self::with_planner(s, mode, None)
    }

    /// A modal controller whose MPC mode is `planner`. Starting in MPC without one starts in PID.
    pub fn with_planner(
        s: &Scenario,
        mode: Mode,
        planner: Option<Box<dyn Controller>>,
    ) -> ModalController {
        let mode = if mode == Mode::Mpc && planner.is_none() {
            Mode::Pid
        } else {
            mode
        };
        ModalController {
            mode,
            initial_mode: mode,
            teleop: TeleopController::new(s),
            pid: TeamController::new(s),
            planner,
        }
    }

    /// The active mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    fn active(&mut self) -> &mut dyn Controller {
        match (self.mode, self.planner.as_deref_mut()) {
            (Mode::Mpc, Some(p)) => p,
            (Mode::Teleop, _) => &mut self.teleop,
            _ => &mut self.pid,
        }
    }
}

impl Controller for ModalController {
    fn name(&self) -> &'static str {
        self.mode.name()
    }

    fn reset(&mut self) {
        self.mode = self.initial_mode;
        self.teleop.reset();
        self.pid.reset();
        if let Some(p) = self.planner.as_mut() {
            p.reset();
        }
    }

    fn on_input(&mut self, input: &OperatorInput) {
        if let OperatorInput::Mode { mode } = input {
            let available = *mode != Mode::Mpc || self.planner.is_some();
            if *mode != self.mode && available {
                self.mode = *mode;
                self.active().reset();
            }
        }
        // Stick inputs reach teleop whatever the mode, so that taking over starts from them.
        self.teleop.on_input(input);
        self.pid.on_input(input);
        if let Some(p) = self.planner.as_mut() {
            p.on_input(input);
        }
    }

    fn act(&mut self, state: &TeamState, goal_m: Vec3, actions: &mut [Stick]) {
        self.active().act(state, goal_m, actions);
    }

    fn follow_recorded(&mut self, diagnostics: &serde_json::Value) {
        if let Some(p) = self.planner.as_mut() {
            p.follow_recorded(diagnostics);
        }
    }

    fn diagnostics(&self) -> serde_json::Value {
        match (self.mode, self.planner.as_ref()) {
            (Mode::Mpc, Some(p)) => p.diagnostics(),
            (Mode::Teleop, _) => self.teleop.diagnostics(),
            _ => self.pid.diagnostics(),
        }
    }
}
