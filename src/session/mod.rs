//! A flight session: the one loop that flies episodes and hands every step to the recorder and
//! the bus. `fly`, the dashboard, [`replay`] and the bench's recording figure all fly through
//! it, so a session records, publishes, ends and replays episodes the same way wherever it runs.
//!
//! What a session does not own: where inputs come from (an input script, the keyboard, remote
//! commands) and pacing policy; the caller passes inputs to [`Session::step`] and paces with a
//! [`Pacer`]. The wall clock appears only in the pacer, never in the simulation or controllers.

use crate::bus::{foxglove::FoxgloveLive, Bus};
use crate::control::modal::ModalController;
use crate::control::{Controller, Mode, OperatorInput, Stick, TeamDecision};
use crate::episode::{episode_seed, EpisodeRunner, EpisodeSummary, StepReport};
use crate::record::messages::EpisodeEventMsg;
use crate::record::{RecordError, Recorder};
use crate::scenario::Scenario;
use crate::sim::SimError;
use std::panic::AssertUnwindSafe;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

pub mod replay;
pub use replay::{replay, ReplayOutcome};

/// What can end a session early.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// The simulation could not start or step an episode.
    #[error("episode {episode}: {source}")]
    Sim {
        /// The episode.
        episode: u64,
        /// What went wrong.
        source: SimError,
    },
    /// The recording could not be written.
    #[error("recording: {0}")]
    Record(#[from] RecordError),
}

/// A session's parts.
pub struct SessionParts {
    /// The scenario flown.
    pub scenario: Scenario,
    /// The session's base seed (episode `k` flies [`episode_seed`]`(base, k)`).
    pub base_seed: u64,
    /// The controller, with its start mode.
    pub controller: ModalController,
    /// Where the session is recorded, if anywhere.
    pub recorder: Option<Recorder>,
    /// The session's bus, if Zenoh is on.
    pub bus: Option<Arc<Bus>>,
    /// The live Foxglove server (`--foxglove`).
    pub foxglove: Option<Arc<FoxgloveLive>>,
    /// Whether a mode the operator switched to holds into the next episode (the dashboard) or
    /// every episode starts in the controller's start mode (`fly`, whose inputs are per episode).
    pub hold_mode: bool,
}

/// A running session: the current episode and everything its steps go to.
pub struct Session {
    scenario: Scenario,
    base_seed: u64,
    controller: ModalController,
    recorder: Option<Recorder>,
    bus: Option<Arc<Bus>>,
    foxglove: Option<Arc<FoxgloveLive>>,
    hold_mode: bool,
    runner: EpisodeRunner,
    /// Whether the current episode's end was recorded and published.
    ended: bool,
    /// Inputs the session itself adds to the next step (the held mode), with their source.
    carried: Vec<(OperatorInput, &'static str)>,
}

impl Session {
    /// Starts the session's first episode.
    pub fn start(parts: SessionParts) -> Result<Session, SessionError> {
        let seed = episode_seed(parts.base_seed, 0);
        Session::start_at(parts, 0, seed)
    }

    /// Starts the session at episode `episode` flown from `seed` (a replay starts where the
    /// recording did).
    pub fn start_at(parts: SessionParts, episode: u64, seed: u64) -> Result<Session, SessionError> {
        let runner = new_runner(&parts.scenario, episode, seed)?;
        let mut session = Session {
            scenario: parts.scenario,
            base_seed: parts.base_seed,
            controller: parts.controller,
            recorder: parts.recorder,
            bus: parts.bus,
            foxglove: parts.foxglove,
            hold_mode: parts.hold_mode,
            runner,
            ended: false,
            carried: Vec::new(),
        };
        session.begin_episode()?;
        Ok(session)
    }

    /// The current episode.
    pub fn runner(&self) -> &EpisodeRunner {
        &self.runner
    }

    /// The controller.
    pub fn controller(&self) -> &ModalController {
        &self.controller
    }

    /// The scenario.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The bus, if Zenoh is on.
    pub fn bus(&self) -> Option<&Bus> {
        self.bus.as_deref()
    }

    /// Where the session records, if it does.
    pub fn recording_path(&self) -> Option<PathBuf> {
        self.recorder.as_ref().map(|r| r.path().to_path_buf())
    }

    /// What a failing disk has lost of the recording so far (empty: nothing, or no recording).
    pub fn recording_losses(&self) -> Vec<crate::record::RecordingLoss> {
        self.recorder
            .as_ref()
            .map(|r| r.losses())
            .unwrap_or_default()
    }

    /// Adds an MPC planner under `name` (a model learned in the session) and attaches its
    /// model and settings to the recording, so that replay can fly it too. An
    /// `OperatorInput::Model` input chooses it.
    pub fn add_planner(
        &mut self,
        name: &str,
        planner: Box<dyn Controller>,
        attachment: &[u8],
    ) -> Result<(), SessionError> {
        if let Some(r) = self.recorder.as_mut() {
            r.attach_model(name, attachment)?;
        }
        self.controller.add_planner(name, planner);
        Ok(())
    }

    /// Whether the current episode has ended (call [`Session::end_episode`]).
    pub fn episode_done(&self) -> bool {
        self.runner.is_done()
    }

    /// Ends the current episode from outside (Ctrl-C, a reset); the next step does not fly.
    pub fn interrupt(&mut self, why: &str) {
        self.runner.interrupt(why);
    }

    /// Flies one control step with `inputs` (each with its source: `keyboard`, `script`,
    /// `remote`), records and publishes it. A panic in the controller or the physics ends the
    /// episode in the recording (`interrupted`, with the panic's message) and then propagates.
    pub fn step(
        &mut self,
        inputs: &[(OperatorInput, &'static str)],
    ) -> Result<StepReport, SessionError> {
        self.fly(inputs, None)
    }

    /// Flies one control step with recorded actions (a replay without `--replan`): the
    /// controller is not consulted and no observation is drawn.
    pub fn step_recorded(
        &mut self,
        inputs: &[(OperatorInput, &'static str)],
        actions: Vec<Stick>,
        releases: Vec<usize>,
        decisions: Vec<TeamDecision>,
    ) -> Result<StepReport, SessionError> {
        self.fly(inputs, Some((actions, releases, decisions)))
    }

    /// Brings the controller to where a recorded step's diagnostics say it was (how far a
    /// deadline-limited plan got), so that re-running it reproduces the step.
    pub fn follow_recorded(&mut self, diagnostics: &serde_json::Value) {
        self.controller.follow_recorded(diagnostics);
    }

    fn fly(
        &mut self,
        inputs: &[(OperatorInput, &'static str)],
        recorded: Option<(Vec<Stick>, Vec<usize>, Vec<TeamDecision>)>,
    ) -> Result<StepReport, SessionError> {
        let mut all: Vec<(OperatorInput, &'static str)> = std::mem::take(&mut self.carried);
        all.extend(inputs.iter().cloned());
        let (inputs, sources): (Vec<OperatorInput>, Vec<&str>) = all.into_iter().unzip();
        let episode = self.runner.episode();
        let runner = &mut self.runner;
        let controller = &mut self.controller;
        let stepped = std::panic::catch_unwind(AssertUnwindSafe(|| match recorded {
            Some((actions, releases, decisions)) => {
                runner.step_replayed(&inputs, actions, releases, &decisions)
            }
            None => runner.step(controller, &inputs),
        }));
        let report = match stepped {
            Ok(r) => r.map_err(|source| SessionError::Sim { episode, source })?,
            Err(panic) => {
                let why = panic
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| panic.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "panic".into());
                self.runner.interrupt(&format!("panic: {why}"));
                let _ = self.end_episode();
                if let Some(r) = self.recorder.take() {
                    let _ = r.finish();
                }
                std::panic::resume_unwind(panic);
            }
        };
        if let Some(r) = self.recorder.as_mut() {
            r.step(episode, &report, &sources)?;
        }
        if let Some(f) = &self.foxglove {
            let sources: Vec<String> = sources.iter().map(|s| s.to_string()).collect();
            f.step(episode, &report, &sources);
        }
        if let Some(b) = &self.bus {
            b.publish_step(episode, &report);
            let seed = self.runner.seed();
            for e in &report.events {
                b.publish_event(&EpisodeEventMsg::of_team_event(episode, seed, &report, e));
            }
        }
        Ok(report)
    }

    /// Ends the current episode (it must be done, or is interrupted): records and publishes its
    /// end and returns its summary. Calling it twice returns the same summary.
    pub fn end_episode(&mut self) -> Result<EpisodeSummary, SessionError> {
        self.runner.interrupt("the session ended");
        let summary = self.runner.summary();
        if !self.ended {
            self.ended = true;
            if let Some(r) = self.recorder.as_mut() {
                r.episode_end(&summary)?;
            }
            if let Some(f) = &self.foxglove {
                f.episode_end(&summary);
            }
            if let Some(b) = &self.bus {
                b.publish_event(&self.event(Some(summary.clone())));
            }
        }
        Ok(summary)
    }

    /// Ends the current episode if it has not ended and starts the next one.
    pub fn next_episode(&mut self) -> Result<(), SessionError> {
        let next = self.runner.episode() + 1;
        let held = self.controller.chosen_mode();
        self.next_episode_at(next, episode_seed(self.base_seed, next))?;
        // The reset went back to the start mode; the operator's choice is an input of the new
        // episode's first step, so the recording (and its replay) holds it too.
        if self.hold_mode && held != self.controller.mode() {
            self.carried
                .push((OperatorInput::Mode { mode: held }, "session"));
        }
        Ok(())
    }

    /// Ends the current episode if it has not ended and starts episode `episode` flown from
    /// `seed` (a replay follows the recorded episodes and seeds).
    pub fn next_episode_at(&mut self, episode: u64, seed: u64) -> Result<(), SessionError> {
        self.end_episode()?;
        self.runner = new_runner(&self.scenario, episode, seed)?;
        self.ended = false;
        self.begin_episode()
    }

    /// The mode the next step flies in (the held mode where one is carried over).
    pub fn mode(&self) -> Mode {
        self.carried
            .iter()
            .rev()
            .find_map(|(i, _)| match i {
                OperatorInput::Mode { mode } => Some(*mode),
                _ => None,
            })
            .unwrap_or_else(|| self.controller.mode())
    }

    /// Ends the current episode (interrupted if it was still flying), finishes the recording
    /// and closes the bus. Returns what was recorded: the files (one, or the pieces kept) and
    /// what a failing disk lost.
    pub fn finish(mut self, why: &str) -> Result<Option<crate::record::Recorded>, SessionError> {
        self.runner.interrupt(why);
        self.end_episode()?;
        let path = match self.recorder.take() {
            Some(r) => Some(r.finish()?),
            None => None,
        };
        if let Some(b) = self.bus.take().and_then(|b| Arc::try_unwrap(b).ok()) {
            b.close();
        }
        // The server stops when its last owner lets it go (the dashboard's options hold one).
        drop(self.foxglove.take());
        Ok(path)
    }

    fn begin_episode(&mut self) -> Result<(), SessionError> {
        self.controller.reset();
        // One start event, for the recording and the bus.
        let start = self.event(None);
        if let Some(r) = self.recorder.as_mut() {
            let planner = self.controller.planner_name();
            r.episode_started(start.clone(), self.runner.sim().true_state(), planner)?;
        }
        if let Some(b) = &self.bus {
            b.publish_event(&start);
        }
        if let Some(f) = &self.foxglove {
            f.episode_start(&start, &self.runner.sim().true_state());
        }
        Ok(())
    }

    /// The episode event for the bus (the bus also answers queries for the latest `start`).
    fn event(&self, summary: Option<EpisodeSummary>) -> EpisodeEventMsg {
        EpisodeEventMsg::of_runner(&self.runner, self.controller.name(), summary)
    }
}

fn new_runner(s: &Scenario, episode: u64, seed: u64) -> Result<EpisodeRunner, SessionError> {
    EpisodeRunner::new(s, episode, seed).map_err(|source| SessionError::Sim { episode, source })
}

/// Paces control steps to the wall clock at a (changeable) multiple of real time. A pacer that
/// fell more than a quarter second behind does not try to catch up.
#[derive(Debug, Clone)]
pub struct Pacer {
    period: Duration,
    next: Instant,
}

impl Pacer {
    /// A pacer for control steps of `control_dt_s` simulated seconds.
    pub fn new(control_dt_s: f32) -> Pacer {
        Pacer {
            period: Duration::from_secs_f64(control_dt_s as f64),
            next: Instant::now(),
        }
    }

    /// At `rate` × real time: `Ok` when the next step is due (and counts it), or how long to
    /// wait for it. An infinite rate is always due.
    pub fn due(&mut self, rate: f64) -> Result<(), Duration> {
        if !rate.is_finite() {
            return Ok(());
        }
        let now = Instant::now();
        if now < self.next {
            return Err(self.next - now);
        }
        self.next += self.period.div_f64(rate);
        if self.next + Duration::from_millis(250) < now {
            self.next = now;
        }
        Ok(())
    }

    /// Blocks until the next step at `rate` × real time is due.
    pub fn wait(&mut self, rate: f64) {
        while let Err(d) = self.due(rate) {
            std::thread::sleep(d);
        }
    }

    /// Starts counting from now (after a pause).
    pub fn restart(&mut self) {
        self.next = Instant::now();
    }
}
