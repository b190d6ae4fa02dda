//! The session controller: one mode active at a time (teleop or PID), switched live by operator
//! input. Switching resets the mode that takes over, so it starts from the present state.

use super::team::TeamController;
use super::teleop::TeleopController;
use super::{Controller, Mode, OperatorInput, Stick};
use crate::scenario::Scenario;
use crate::sim::state::TeamState;
use rapier3d::glamx::Vec3;

/// Teleop and PID behind one controller; `OperatorInput::Mode` switches between them.
#[derive(Debug, Clone)]
pub struct ModalController {
    mode: Mode,
    initial_mode: Mode,
    teleop: TeleopController,
    pid: TeamController,
}

impl ModalController {
    /// A modal controller for a scenario, starting in `mode`.
    pub fn new(s: &Scenario, mode: Mode) -> ModalController {
        ModalController {
            mode,
            initial_mode: mode,
            teleop: TeleopController::new(s),
            pid: TeamController::new(s),
        }
    }

    /// The active mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    fn active(&mut self) -> &mut dyn Controller {
        match self.mode {
            Mode::Teleop => &mut self.teleop,
            Mode::Pid => &mut self.pid,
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
    }

    fn on_input(&mut self, input: &OperatorInput) {
        if let OperatorInput::Mode { mode } = input {
            if *mode != self.mode {
                self.mode = *mode;
                self.active().reset();
            }
        }
        // Stick inputs reach teleop whatever the mode, so that taking over starts from them.
        self.teleop.on_input(input);
        self.pid.on_input(input);
    }

    fn act(&mut self, state: &TeamState, goal_m: Vec3, actions: &mut [Stick]) {
        self.active().act(state, goal_m, actions);
    }

    fn diagnostics(&self) -> serde_json::Value {
        match self.mode {
            Mode::Teleop => self.teleop.diagnostics(),
            Mode::Pid => self.pid.diagnostics(),
        }
    }
}
