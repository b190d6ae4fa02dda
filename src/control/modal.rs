//! The session controller: one mode active at a time (teleop, PID or, where a planner was
//! given, MPC), switched live by operator input. Switching resets the mode that takes over, so
//! it starts from the present state. The MPC mode may have several planners (the model a
//! session started with and models learned in it), each by name; `OperatorInput::Model`
//! chooses which one flies.

use super::fault::FaultMonitor;
use super::team::TeamController;
use super::teleop::TeleopController;
use super::{Controller, Mode, OperatorInput, Stick, TeamDecision};
use crate::scenario::Scenario;
use crate::sim::state::TeamState;
use rapier3d::glamx::Vec3;

/// Teleop, PID and optional planners behind one controller; `OperatorInput::Mode` switches
/// between the modes, `OperatorInput::Model` between the planners. A switch to MPC without a
/// planner is ignored (the caller says why).
pub struct ModalController {
    mode: Mode,
    initial_mode: Mode,
    teleop: TeleopController,
    pid: TeamController,
    /// The planners by name, in the order they came.
    planners: Vec<(String, Box<dyn Controller>)>,
    /// The one that flies the MPC mode (it stays chosen across episodes).
    selected: Option<usize>,
    /// Failures: the check on every drone, whatever the mode, and the team it leaves.
    failover: Failover,
}

/// A team that lost drones: the PID team re-formed around the payload flies on (the MPC's
/// models and teleop are of the whole team, so they hand over to it for the rest of the
/// episode).
#[derive(Debug, Clone)]
struct Failover {
    scenario: Scenario,
    monitor: FaultMonitor,
    last_actions: Vec<Stick>,
    flying: Vec<bool>,
    carrying: Vec<bool>,
    /// Whether failures can happen in this episode: the scenario has `[[faults]]`, or an
    /// operator injected one. Elsewhere the check only follows the flight, so a session without
    /// failures flies exactly as it would without the check.
    judging: bool,
    /// Whether the team re-formed this episode (then only PID flies).
    reformed: bool,
    /// The mode flown when the failure forced PID (what the operator had chosen).
    mode_before: Option<Mode>,
    decisions: Vec<TeamDecision>,
}

impl Failover {
    fn new(s: &Scenario) -> Failover {
        Failover {
            scenario: s.clone(),
            monitor: FaultMonitor::new(s),
            last_actions: Vec::new(),
            flying: vec![true; s.team.drones],
            carrying: vec![s.payload.enabled; s.team.drones],
            judging: !s.faults.is_empty(),
            reformed: false,
            mode_before: None,
            decisions: Vec::new(),
        }
    }
}

/// The name of the planner a session starts with (and of its model's attachment).
pub const START_PLANNER: &str = "model";

impl std::fmt::Debug for ModalController {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ModalController")
            .field("mode", &self.mode)
            .field("planner", &self.planner_name())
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
        let selected = planner.as_ref().map(|_| 0);
        ModalController {
            mode,
            initial_mode: mode,
            teleop: TeleopController::new(s),
            pid: TeamController::new(s),
            planners: planner
                .into_iter()
                .map(|p| (START_PLANNER.to_string(), p))
                .collect(),
            selected,
            failover: Failover::new(s),
        }
    }

    /// Adds a planner under `name` (replacing one of that name); only an
    /// `OperatorInput::Model` input chooses it (an input is recorded, so replay chooses it at
    /// the same step).
    pub fn add_planner(&mut self, name: &str, planner: Box<dyn Controller>) {
        match self.planners.iter().position(|(n, _)| n == name) {
            Some(i) => self.planners[i].1 = planner,
            None => self.planners.push((name.to_string(), planner)),
        }
    }

    /// The name of the planner that flies the MPC mode, if any.
    pub fn planner_name(&self) -> Option<&str> {
        self.selected.map(|i| self.planners[i].0.as_str())
    }

    /// The active mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The mode the operator chose: the one flown, or, after a failure forced PID, the one
    /// flown before it (a dashboard holds it into the next episode).
    pub fn chosen_mode(&self) -> Mode {
        self.failover.mode_before.unwrap_or(self.mode)
    }

    fn planner(&mut self) -> Option<&mut Box<dyn Controller>> {
        self.selected.map(|i| &mut self.planners[i].1)
    }

    fn active(&mut self) -> &mut dyn Controller {
        if self.mode == Mode::Mpc {
            if let Some(i) = self.selected {
                return self.planners[i].1.as_mut();
            }
        }
        match self.mode {
            Mode::Teleop => &mut self.teleop,
            _ => &mut self.pid,
        }
    }
}

impl ModalController {
    /// Checks every drone on the new observation; a drone declared failed re-forms the team
    /// (and one that cannot fly lets go of its cable if the scenario says so).
    fn watch(&mut self, state: &TeamState) {
        let f = &mut self.failover;
        if f.last_actions.is_empty() {
            return;
        }
        let mut changed = false;
        for (i, cause) in f.monitor.observe(state, &f.last_actions, f.judging) {
            f.decisions.push(TeamDecision::Detected {
                drone: i,
                cause: cause.name().into(),
            });
            if cause.grounds_the_drone() {
                f.flying[i] = false;
                if f.carrying[i] && f.scenario.failover.release_failed_drone {
                    f.decisions.push(TeamDecision::Release { drone: i });
                }
                // One that hangs on carries nothing the others can count on.
                f.carrying[i] = false;
                changed = true;
            } else if cause == super::fault::FailureCause::NoCableLoad {
                f.carrying[i] = false;
                changed = true;
            }
        }
        if !changed {
            return;
        }
        if self.mode != Mode::Pid {
            // The PID team takes over from the present state.
            self.failover.mode_before.get_or_insert(self.mode);
            self.mode = Mode::Pid;
            self.pid.reset();
        }
        let f = &mut self.failover;
        let reformed = self.pid.reform(&f.scenario, &f.flying, &f.carrying);
        if let TeamDecision::Reformed { shares_kg, .. } = &reformed {
            for (i, share) in shares_kg.iter().enumerate() {
                f.monitor.set_share(i, *share);
            }
        }
        f.decisions.push(reformed);
        f.reformed = true;
    }
}

impl Controller for ModalController {
    fn name(&self) -> &'static str {
        self.mode.name()
    }

    fn reset(&mut self) {
        self.mode = self.initial_mode;
        self.teleop.reset();
        if self.failover.reformed {
            self.pid = TeamController::new(&self.failover.scenario);
        }
        self.failover = Failover::new(&self.failover.scenario);
        self.pid.reset();
        for (_, p) in &mut self.planners {
            p.reset();
        }
    }

    fn on_input(&mut self, input: &OperatorInput) {
        match input {
            OperatorInput::Mode { mode } => {
                // After a failure only the re-formed PID team flies.
                let available = (*mode != Mode::Mpc || self.selected.is_some())
                    && (!self.failover.reformed || *mode == Mode::Pid);
                if *mode != self.mode && available {
                    self.mode = *mode;
                    self.active().reset();
                }
            }
            OperatorInput::Fault { .. } => self.failover.judging = true,
            OperatorInput::Model { name } => {
                if let Some(i) = self.planners.iter().position(|(n, _)| n == name) {
                    if self.selected != Some(i) {
                        self.selected = Some(i);
                        // The new planner takes over from the present state.
                        self.planners[i].1.reset();
                    }
                }
            }
            _ => {}
        }
        // Stick inputs reach teleop whatever the mode, so that taking over starts from them.
        self.teleop.on_input(input);
        self.pid.on_input(input);
        for (_, p) in &mut self.planners {
            p.on_input(input);
        }
    }

    fn act(&mut self, state: &TeamState, goal_m: Vec3, actions: &mut [Stick]) {
        self.watch(state);
        self.active().act(state, goal_m, actions);
    }

    fn applied(&mut self, actions: &[Stick]) {
        self.failover.last_actions = actions.to_vec();
    }

    fn take_decisions(&mut self) -> Vec<TeamDecision> {
        std::mem::take(&mut self.failover.decisions)
    }

    fn follow_recorded(&mut self, diagnostics: &serde_json::Value) {
        if let Some(p) = self.planner() {
            p.follow_recorded(diagnostics);
        }
    }

    fn diagnostics(&self) -> serde_json::Value {
        match (self.mode, self.selected) {
            (Mode::Mpc, Some(i)) => self.planners[i].1.diagnostics(),
            (Mode::Teleop, _) => self.teleop.diagnostics(),
            _ => self.pid.diagnostics(),
        }
    }
}
