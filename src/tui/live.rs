//! The live dashboard: the simulation runs at a fixed rate in its own thread (the controllers,
//! and the MPC planner, run there, so a slow plan never freezes input or drawing); the UI
//! thread reads keys, sends them over a channel and redraws at most 30 times a second, only when
//! something changed.

use super::dashboard::Dashboard;
use super::draw::{draw, LIVE_KEYS};
use super::keys::{live_action, KeyAction, TeleopAxes};
use crate::control::modal::ModalController;
use crate::control::{Controller, Mode, OperatorInput};
use crate::episode::{episode_seed, EpisodeRunner};
use crate::record::{Recorder, SessionInfo};
use crate::scenario::Scenario;
use crate::session::{Pacer, Session, SessionParts};
use crate::sim::rng::uniform;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use ratatui::crossterm::event::{
    self, Event, KeyboardEnhancementFlags, PopKeyboardEnhancementFlags,
    PushKeyboardEnhancementFlags,
};
use ratatui::crossterm::execute;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, Sender, TryRecvError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Simulation speeds the operator steps through; `INFINITY` runs flat out.
pub const SPEEDS: [f64; 8] = [0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, f64::INFINITY];
/// Index of 1× in [`SPEEDS`].
pub const REAL_TIME: usize = 2;

/// How a live session starts.
#[derive(Clone)]
pub struct LiveOptions {
    /// The scenario.
    pub scenario: Scenario,
    /// Base seed.
    pub seed: u64,
    /// Record to this file (None: no recording).
    pub record: Option<PathBuf>,
    /// When the recording goes on in a new piece.
    pub split: crate::record::SplitPolicy,
    /// The mode the session starts in.
    pub mode: Mode,
    /// The command line, for the recording.
    pub command_line: String,
    /// Start at this speed index of [`SPEEDS`].
    pub speed: usize,
    /// The session's bus, if Zenoh is on.
    pub bus: Option<Arc<crate::bus::Bus>>,
    /// The live Foxglove server (`--foxglove`).
    pub foxglove: Option<Arc<crate::bus::foxglove::FoxgloveLive>>,
    /// The model and planner settings of the MPC mode, or why there is no MPC.
    pub mpc: Result<MpcSetup, String>,
    /// How `l` learns.
    pub learning: super::learning::LiveLearning,
    /// Scripted operator inputs (`--script`), at the session's episodes and steps.
    pub script: Option<crate::control::script::InputScript>,
}

/// What the MPC mode of a live session flies with.
#[derive(Clone)]
pub struct MpcSetup {
    /// The learned model.
    pub model: crate::pets::model::Ensemble,
    /// Planner settings.
    pub planner: crate::pets::planner::PlannerConfig,
    /// Where the model came from, for the status line.
    pub label: String,
}

/// Messages from the UI thread to the simulation thread.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SimCommand {
    /// A key's action.
    Key(KeyAction),
    /// The terminal reports key releases (kitty protocol).
    ReleasesReported(bool),
    /// Stop, finish the recording.
    Quit,
}

/// Speed label for the status line.
pub fn speed_label(i: usize) -> String {
    let s = SPEEDS[i];
    if s.is_infinite() {
        "max".into()
    } else {
        format!("{s}×")
    }
}

fn mode_label(mode: Mode) -> String {
    mode.name().to_uppercase()
}

/// The simulation thread: flies, records, fills the dashboard. Returns the recording's path.
pub fn simulation_loop(
    opts: LiveOptions,
    dashboard: Arc<Mutex<Dashboard>>,
    commands: Receiver<SimCommand>,
) -> Result<Option<crate::record::Recorded>, super::TuiError> {
    let s = &opts.scenario;
    let planner: Option<Box<dyn Controller>> = match &opts.mpc {
        Ok(m) => {
            // The dashboard flies live: plans stop refining at `live_share` of the period.
            let mut cfg = m.planner.clone();
            cfg.deadline_s = Some(cfg.live_deadline_s(s.world.control_dt_s, 1.0));
            Some(Box::new(crate::pets::planner::MpcController::new(
                s,
                m.model.clone(),
                cfg,
            )?))
        }
        Err(_) => None,
    };
    let controller = ModalController::with_planner(s, opts.mode, planner);
    let info = SessionInfo {
        scenario_toml: s.to_toml_string(),
        scenario_name: s.name.clone(),
        base_seed: opts.seed,
        episodes: 0,
        controller: opts.mode.name().to_string(),
        command_line: opts.command_line.clone(),
    };
    let recorder = match &opts.record {
        Some(p) => {
            let mut r = Recorder::create_split(p, s, &info, opts.split)?;
            // The MPC's model and settings, so that replay can re-run a switch to MPC.
            if let Ok(m) = &opts.mpc {
                r.attach_model(
                    crate::record::schema::MODEL_ATTACHMENT,
                    &crate::pets::planner::ModelAttachment::new(&m.model, &m.planner).to_bytes(),
                )?;
            }
            Some(r)
        }
        None => None,
    };
    let recording_label = opts
        .record
        .as_ref()
        .map(|p| match (opts.split.splits(), opts.split.every_s) {
            (false, _) => p.display().to_string(),
            (true, Some(s)) => format!(
                "{} (pieces -000, -001, …: a new one after {s} s)",
                p.display()
            ),
            (true, None) => format!("{} (pieces -000, -001, …)", p.display()),
        })
        .unwrap_or_else(|| "off".into());
    let mut waypoint_rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0x5ca1_ab1e);
    let mut session = Session::start(SessionParts {
        scenario: s.clone(),
        base_seed: opts.seed,
        controller,
        recorder,
        bus: opts.bus.clone(),
        foxglove: opts.foxglove.clone(),
        hold_mode: true,
    })?;
    let reset_dashboard = |d: &mut Dashboard, runner: &EpisodeRunner| {
        d.start_episode(
            runner.episode(),
            runner.seed(),
            runner.sim().true_state(),
            runner.goal_m(),
            runner.sim().cable_geometry(),
        );
    };
    {
        let mut d = dashboard.lock().expect("dashboard lock");
        reset_dashboard(&mut d, session.runner());
        d.recording = recording_label.clone();
        d.zenoh = opts
            .bus
            .as_ref()
            .map(|b| format!("{} skyhaul/{}", b.endpoint(), b.id()))
            .unwrap_or_else(|| "off".into());
        d.mode = mode_label(session.mode());
        d.learning = match &opts.mpc {
            Ok(m) => format!("model {} (m: MPC)", m.label),
            Err(_) => "no model".into(),
        };
        d.mpc_label = opts.mpc.as_ref().ok().map(|_| mode_label(Mode::Mpc));
    }

    let mut axes = TeleopAxes::default();
    let mut pending: Vec<(OperatorInput, &'static str)> = Vec::new();
    let mut speed = opts.speed.min(SPEEDS.len() - 1);
    let mut paused = false;
    let mut step_once = false;
    let mut message = String::new();
    let mut pacer = Pacer::new(s.world.control_dt_s);
    let mut rtf_window = (Instant::now(), 0.0f64);
    let mut realtime_factor = 0.0;
    let mut sim_elapsed = 0.0f64;
    let mut quit = false;
    let mut episode_flown = EpisodeModes::default();
    // What `l` learns from: every transition flown in the session.
    let window_rows = (opts.learning.window_s / s.world.control_dt_s as f64).ceil() as usize;
    let mut flown = crate::pets::dataset::DatasetBuilder::new(s).keeping_latest(window_rows);
    let mut trainer: Option<super::learning::Trainer> = None;
    let mut learned = 0usize;
    let mut mpc_available = opts.mpc.is_ok();
    // What a failing disk lost, as shown so far.
    let mut losses_shown = Vec::new();

    while !quit {
        loop {
            let command = match commands.try_recv() {
                Ok(c) => c,
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => {
                    quit = true;
                    break;
                }
            };
            match command {
                SimCommand::Quit => quit = true,
                SimCommand::ReleasesReported(r) => axes.releases_reported = r,
                SimCommand::Key(action) => match action {
                    KeyAction::Axis(i, dir) => {
                        if session.mode() != Mode::Teleop {
                            pending.push((OperatorInput::Mode { mode: Mode::Teleop }, "keyboard"));
                            message = "took the sticks: TELEOP".into();
                        }
                        axes.press(i, dir, session.runner().steps());
                    }
                    KeyAction::Release(i) => axes.release(i),
                    KeyAction::Hover => {
                        axes.centre();
                        pending.push((OperatorInput::Hover, "keyboard"));
                        message = "level and hover".into();
                    }
                    KeyAction::Waypoint => {
                        let (lo, hi) = (
                            s.goal.box_min_m.unwrap_or(s.world.bounds_min_m),
                            s.goal.box_max_m.unwrap_or(s.world.bounds_max_m),
                        );
                        let goal =
                            [0, 1, 2].map(|k| uniform(&mut waypoint_rng, lo[k], hi[k]) as f64);
                        pending.push((OperatorInput::Waypoint { goal_m: goal }, "keyboard"));
                        message = format!(
                            "new waypoint ({:.1}, {:.1}, {:.1})",
                            goal[0], goal[1], goal[2]
                        );
                    }
                    KeyAction::Teleop => {
                        pending.push((OperatorInput::Mode { mode: Mode::Teleop }, "keyboard"))
                    }
                    KeyAction::Pid => {
                        axes.centre();
                        pending.push((OperatorInput::Mode { mode: Mode::Pid }, "keyboard"));
                    }
                    KeyAction::Mpc => match &opts.mpc {
                        _ if mpc_available => {
                            axes.centre();
                            pending.push((OperatorInput::Mode { mode: Mode::Mpc }, "keyboard"));
                        }
                        Err(why) => message = format!("MPC unavailable: {why} (l: learn one)"),
                        Ok(_) => {}
                    },
                    KeyAction::Learn => {
                        let was_learning = trainer.is_some();
                        message = start_learning(s, &opts, &flown, &mut trainer, learned + 1);
                        // `l` while a model trains changes nothing (the next model keeps its
                        // number).
                        if !was_learning && trainer.is_some() {
                            learned += 1;
                            dashboard.lock().expect("dashboard lock").learned = None;
                        }
                    }
                    KeyAction::Select(i) if i < s.team.drones => {
                        dashboard.lock().expect("dashboard lock").selected = i;
                        message = format!("drone {i} selected (f: it loses power)");
                    }
                    KeyAction::Select(i) => message = format!("there is no drone {i}"),
                    KeyAction::Fail => {
                        let drone = dashboard.lock().expect("dashboard lock").selected;
                        let input = OperatorInput::Fault {
                            drone,
                            fault: "power".into(),
                        };
                        pending.push((input, "keyboard"));
                        message = format!("drone {drone} loses power");
                    }
                    KeyAction::Pause => paused = !paused,
                    KeyAction::Step => {
                        paused = true;
                        step_once = true;
                    }
                    KeyAction::Faster => speed = (speed + 1).min(SPEEDS.len() - 1),
                    KeyAction::Slower => speed = speed.saturating_sub(1),
                    KeyAction::Reset => {
                        session.interrupt("reset by the operator");
                        message = "episode reset".into();
                    }
                    KeyAction::Quit => quit = true,
                    KeyAction::SeekBack
                    | KeyAction::SeekForward
                    | KeyAction::Home
                    | KeyAction::End => {}
                },
            }
        }
        if quit {
            break;
        }
        if let Some(b) = &opts.bus {
            for command in b.poll_commands() {
                match command {
                    crate::bus::RemoteCommand::Accepted(input) => {
                        message = format!("remote command: {input:?}");
                        pending.push((input, "remote"));
                    }
                    crate::bus::RemoteCommand::Rejected(why) => {
                        message = format!("remote command rejected: {why}")
                    }
                }
            }
        }
        let runnable = !paused || step_once;
        if runnable && !session.episode_done() {
            // Pacing to the wall clock (outside the simulation, which only counts steps).
            if !step_once {
                if let Err(wait) = pacer.due(SPEEDS[speed]) {
                    std::thread::sleep(wait.min(Duration::from_millis(5)));
                    continue;
                }
            }
            if let Some(sticks) = axes.tick(session.runner().steps()) {
                pending.push((sticks, "keyboard"));
            }
            if let Some(script) = &opts.script {
                let (episode, step) = (session.runner().episode(), session.runner().steps());
                pending.extend(script.at(episode, step).into_iter().map(|i| (i, "script")));
            }
            let before = session.runner().sim().true_state();
            // A new waypoint mid-episode: its settle time no longer says how a mode flies.
            if pending
                .iter()
                .any(|(i, _)| matches!(i, OperatorInput::Waypoint { .. }))
            {
                episode_flown.mixed = true;
            }
            let started = Instant::now();
            let report = session.step(&pending)?;
            episode_flown.step(settle_label(&session));
            let planning_ms = started.elapsed().as_secs_f64() * 1e3;
            flown.push(&before, &report.actions, &report.state);
            pending.clear();
            step_once = false;
            sim_elapsed += s.world.control_dt_s as f64;
            let window = rtf_window.0.elapsed().as_secs_f64();
            if window >= 0.5 {
                realtime_factor = (sim_elapsed - rtf_window.1) / window;
                rtf_window = (Instant::now(), sim_elapsed);
            }
            if report.step.is_multiple_of(20) {
                let losses = session.recording_losses();
                if losses != losses_shown {
                    let last = losses.last().expect("losses only grow");
                    message = last.describe();
                    dashboard.lock().expect("dashboard lock").recording = match last.resumed_in {
                        Some(_) => format!("{recording_label} · {} lost span(s)", losses.len()),
                        None => format!("{recording_label} · STOPPED: {}", last.reason),
                    };
                    losses_shown = losses;
                }
            }
            let mut d = dashboard.lock().expect("dashboard lock");
            d.push_report(&report, session.runner().sim().cable_geometry());
            d.planning_ms = planning_ms;
            d.session_time_s = sim_elapsed;
            d.mode = mode_label(session.mode());
        } else if !runnable {
            std::thread::sleep(Duration::from_millis(10));
            rtf_window = (Instant::now(), sim_elapsed);
            realtime_factor = 0.0;
            pacer.restart();
        }
        if session.episode_done() {
            let summary = session.end_episode()?;
            let whole = std::mem::take(&mut episode_flown).whole();
            if let (Some(label), true) = (whole, summary.termination != "interrupted") {
                let mut d = dashboard.lock().expect("dashboard lock");
                d.settles.record(&label, summary.transport.settle_s);
                d.version += 1;
            }
            if message != "episode reset" {
                message = format!(
                    "episode {} ended: {} · success {} · held at end {} · final error {:.2} m",
                    summary.episode,
                    summary.termination,
                    summary.success,
                    summary.held_at_end,
                    summary.final_payload_error_m
                );
            }
            let forgotten_before = flown.forgotten;
            flown.end_episode();
            if forgotten_before == 0 && flown.forgotten > 0 {
                // The learning buffer is full: from now on its oldest rows make room.
                message = format!(
                    "{message} · learning buffer full: l keeps the latest {:.0} s ({} rows), older flight is let go",
                    opts.learning.window_s,
                    flown.rows()
                );
            }
            session.next_episode()?;
            axes.centre();
            pending.clear();
            let mut d = dashboard.lock().expect("dashboard lock");
            reset_dashboard(&mut d, session.runner());
        }
        if let Some(t) = trainer.as_mut() {
            while let Some(event) = t.poll() {
                let mut d = dashboard.lock().expect("dashboard lock");
                match event {
                    super::learning::TrainerEvent::Epoch(p) => {
                        d.learning = format!(
                            "training {} · epoch {}/{} · val mse {:.3} (constant {:.3}) · {} rows",
                            super::learning::model_name(t.k),
                            p.epoch,
                            p.epochs,
                            p.validation_mse,
                            p.constant_baseline_mse,
                            t.rows
                        );
                        d.version += 1;
                    }
                    super::learning::TrainerEvent::Done(result) => {
                        drop(d);
                        let (k, rows) = (t.k, t.rows);
                        trainer = None;
                        let text = match result {
                            Ok(done) => {
                                let (model, report) = *done;
                                let name = super::learning::model_name(k);
                                let path = opts.learning.model_path(k);
                                let saved = super::learning::save_model(&model, &path);
                                let mut cfg = opts.learning.planner.clone();
                                let attachment =
                                    crate::pets::planner::ModelAttachment::new(&model, &cfg)
                                        .to_bytes();
                                cfg.deadline_s =
                                    Some(cfg.live_deadline_s(s.world.control_dt_s, 1.0));
                                let planner =
                                    crate::pets::planner::MpcController::new(s, model, cfg)?;
                                session.add_planner(&name, Box::new(planner), &attachment)?;
                                pending
                                    .push((OperatorInput::Model { name: name.clone() }, "session"));
                                mpc_available = true;
                                message = match saved {
                                    Ok(()) => format!("{name} saved to {}", path.display()),
                                    Err(why) => format!("{name} not saved: {why}"),
                                };
                                let text = format!(
                                    "{name} flies MPC (m) · val mse {:.3} (constant {:.3}) · {rows} rows",
                                    report.validation_mse, report.constant_baseline_mse
                                );
                                (text, Ok((name, rows)))
                            }
                            Err(why) => {
                                message = format!("learning failed: {why}");
                                ("learning failed (l: again)".into(), Err(why.to_string()))
                            }
                        };
                        let mut d = dashboard.lock().expect("dashboard lock");
                        if let Ok((name, _)) = &text.1 {
                            d.mpc_label = Some(format!("{} {name}", mode_label(Mode::Mpc)));
                        }
                        (d.learning, d.learned) = (text.0, Some(text.1));
                        d.version += 1;
                        break;
                    }
                }
            }
        }
        let mut d = dashboard.lock().expect("dashboard lock");
        let changed = d.paused != paused
            || d.speed != speed_label(speed)
            || d.message != message
            || d.teleop_axes != axes.values();
        d.paused = paused;
        d.speed = speed_label(speed);
        d.message = message.clone();
        d.teleop_axes = axes.values();
        d.realtime_factor = realtime_factor;
        d.mode = mode_label(session.mode());
        if changed {
            d.version += 1;
        }
    }
    Ok(session.finish("the operator quit")?)
}

/// The settle log's label of what flies now: `TELEOP`, `PID`, `MPC` (the session's starting
/// model) or `MPC model-K` (one learned with `l`).
fn settle_label(session: &Session) -> String {
    let mode = mode_label(session.mode());
    match (session.mode(), session.controller().planner_name()) {
        (Mode::Mpc, Some(name)) if name != crate::control::modal::START_PLANNER => {
            format!("{mode} {name}")
        }
        _ => mode,
    }
}

/// Which modes flew the episode so far: one label from its first step to its end makes a whole
/// episode of that mode ([`super::dashboard::SettleLog`]).
#[derive(Debug, Default)]
struct EpisodeModes {
    label: Option<String>,
    mixed: bool,
}

impl EpisodeModes {
    /// A step flown by `label`.
    fn step(&mut self, label: String) {
        match &self.label {
            None => self.label = Some(label),
            Some(l) if *l != label => self.mixed = true,
            Some(_) => {}
        }
    }

    /// The episode's one mode, unless several (or a new waypoint) shared it.
    fn whole(self) -> Option<String> {
        self.label.filter(|_| !self.mixed)
    }
}

/// Starts learning model `k` on what the session flew; returns what to tell the operator.
fn start_learning(
    s: &Scenario,
    opts: &LiveOptions,
    flown: &crate::pets::dataset::DatasetBuilder,
    trainer: &mut Option<super::learning::Trainer>,
    k: usize,
) -> String {
    if let Some(t) = trainer {
        return format!("already learning {}", super::learning::model_name(t.k));
    }
    let data = flown.snapshot();
    if data.len() < super::learning::MIN_ROWS {
        return format!(
            "fly a little more first: {} of {} transitions",
            data.len(),
            super::learning::MIN_ROWS
        );
    }
    let rows = data.len();
    match super::learning::Trainer::start(k, data, s, &opts.learning.train) {
        Ok(t) => {
            *trainer = Some(t);
            // A long session's older flight is let go (`--learn-window-s`): say so.
            let window = match flown.forgotten {
                0 => String::new(),
                n => format!(
                    " (the latest {:.0} s; {n} older let go)",
                    opts.learning.window_s
                ),
            };
            format!(
                "learning {} from {rows} transitions{window}",
                super::learning::model_name(k)
            )
        }
        Err(e) => format!("cannot start learning: {e}"),
    }
}

/// Stops the simulation thread and waits for it (also during a panic's unwinding), so that the
/// recording is finished before the process ends.
struct SimulationGuard {
    commands: Sender<SimCommand>,
    handle: Option<JoinHandle<Result<Option<crate::record::Recorded>, super::TuiError>>>,
}

impl SimulationGuard {
    fn stop(&mut self) -> Result<Option<crate::record::Recorded>, super::TuiError> {
        let _ = self.commands.send(SimCommand::Quit);
        match self.handle.take() {
            Some(h) => match h.join() {
                Ok(result) => result,
                Err(_) => Err(super::TuiError::Other(
                    "the simulation thread panicked".into(),
                )),
            },
            None => Ok(None),
        }
    }
}

impl Drop for SimulationGuard {
    fn drop(&mut self) {
        let _ = self.stop();
    }
}

/// A live session's simulation thread and what it shares.
pub struct SimulationThread {
    /// What it draws into (the UI and the bench read it).
    pub dashboard: Arc<Mutex<Dashboard>>,
    /// Where keys and `Quit` go.
    pub commands: Sender<SimCommand>,
    /// Set when the thread has finished (its recording is closed).
    pub finished: Arc<AtomicBool>,
    /// The thread; it returns the recording's path.
    pub handle: JoinHandle<Result<Option<crate::record::Recorded>, super::TuiError>>,
}

/// Starts [`simulation_loop`] in its own thread, with a dashboard showing the first episode.
pub fn spawn_simulation(opts: LiveOptions) -> Result<SimulationThread, super::TuiError> {
    let first = EpisodeRunner::new(&opts.scenario, 0, episode_seed(opts.seed, 0))?;
    let dashboard = Arc::new(Mutex::new(Dashboard::new(
        &opts.scenario,
        first.sim().true_state(),
        first.goal_m(),
    )));
    drop(first);
    let (commands, rx) = mpsc::channel();
    let sim_dashboard = dashboard.clone();
    let finished = Arc::new(AtomicBool::new(false));
    let sim_finished = finished.clone();
    let handle = std::thread::Builder::new()
        .name("skyhaul-sim".into())
        .spawn(move || {
            let result = simulation_loop(opts, sim_dashboard, rx);
            sim_finished.store(true, Ordering::SeqCst);
            result
        })?;
    Ok(SimulationThread {
        dashboard,
        commands,
        finished,
        handle,
    })
}

/// Runs the live dashboard until the operator quits (or `interrupted` is set). Returns the
/// recording's path.
pub fn run_live(
    opts: LiveOptions,
    interrupted: &'static AtomicBool,
) -> Result<Option<crate::record::Recorded>, super::TuiError> {
    let SimulationThread {
        dashboard,
        commands: tx,
        finished,
        handle,
    } = spawn_simulation(opts)?;
    let mut guard = SimulationGuard {
        commands: tx.clone(),
        handle: Some(handle),
    };
    // If the terminal goes away the UI loop is stuck: the watchdog finishes the recording.
    let quit = tx.clone();
    let watchdog = super::hangup::watch(interrupted, move || {
        let _ = quit.send(SimCommand::Quit);
        let started = Instant::now();
        while !finished.load(Ordering::SeqCst) && started.elapsed() < Duration::from_secs(30) {
            std::thread::sleep(Duration::from_millis(20));
        }
    })?;

    let mut terminal = ratatui::try_init()?;
    let kitty = matches!(
        crossterm::terminal::supports_keyboard_enhancement(),
        Ok(true)
    );
    if kitty {
        let _ = execute!(
            std::io::stdout(),
            PushKeyboardEnhancementFlags(KeyboardEnhancementFlags::REPORT_EVENT_TYPES)
        );
    }
    let _ = tx.send(SimCommand::ReleasesReported(kitty));
    let ui = ui_loop(
        &mut terminal,
        &dashboard,
        &tx,
        interrupted,
        &guard,
        watchdog.heartbeat(),
    );
    drop(watchdog);
    if kitty {
        let _ = execute!(std::io::stdout(), PopKeyboardEnhancementFlags);
    }
    ratatui::restore();
    let recorded = guard.stop();
    ui?;
    recorded
}

fn ui_loop(
    terminal: &mut ratatui::DefaultTerminal,
    dashboard: &Arc<Mutex<Dashboard>>,
    tx: &Sender<SimCommand>,
    interrupted: &AtomicBool,
    guard: &SimulationGuard,
    heartbeat: &super::hangup::Heartbeat,
) -> Result<(), super::TuiError> {
    let frame_period = Duration::from_millis(33);
    let mut drawn_version = u64::MAX;
    let mut last_draw = Instant::now() - frame_period;
    let mut force = true;
    loop {
        heartbeat.beat();
        if interrupted.load(Ordering::SeqCst) {
            return Ok(());
        }
        if guard.handle.as_ref().is_some_and(|h| h.is_finished()) {
            return Err(super::TuiError::Other("the simulation stopped".into()));
        }
        let wait = frame_period.saturating_sub(last_draw.elapsed());
        if event::poll(wait)? {
            match event::read()? {
                Event::Key(key) => {
                    if let Some(action) = live_action(&key) {
                        if action == KeyAction::Quit {
                            return Ok(());
                        }
                        let _ = tx.send(SimCommand::Key(action));
                    }
                }
                Event::Resize(_, _) => force = true,
                _ => {}
            }
        }
        if last_draw.elapsed() < frame_period && !force {
            continue;
        }
        let d = dashboard.lock().expect("dashboard lock");
        if d.version != drawn_version || force {
            terminal.draw(|f| draw(f, &d, LIVE_KEYS))?;
            drawn_version = d.version;
            last_draw = Instant::now();
            force = false;
        }
    }
}
