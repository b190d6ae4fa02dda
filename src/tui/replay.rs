//! Replay in the dashboard: plays a recording's states back with pause, step, speed and seek.

use super::dashboard::{Dashboard, HISTORY_S};
use super::draw::{draw, REPLAY_KEYS};
use super::keys::{replay_action, KeyAction};
use super::live::{speed_label, REAL_TIME, SPEEDS};
use crate::metrics::StepMetrics;
use crate::record::messages::{ActionMsg, EpisodeEventMsg, MetricsMsg, RewardMsg, StateMsg};
use crate::record::{schema, Recording};
use crate::scenario::Scenario;
use crate::sim::CableGeometry;
use rapier3d::glamx::Vec3;
use ratatui::crossterm::event::{self, Event};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// One recorded control step, ready to show.
#[derive(Debug, Clone)]
pub struct ReplayFrame {
    /// Episode.
    pub episode: u64,
    /// Its seed.
    pub seed: u64,
    /// Simulated time in the episode, s.
    pub time_s: f64,
    /// State after the step.
    pub state: crate::sim::state::TeamState,
    /// Metrics after the step.
    pub metrics: StepMetrics,
    /// Reward and return.
    pub reward: f32,
    /// Return so far.
    pub return_: f32,
    /// Goal, m.
    pub goal_m: Vec3,
    /// Taut cables.
    pub cables_taut: Vec<bool>,
    /// Since when the carried point had stayed within the settle radius, s.
    pub settled_since_s: Option<f64>,
    /// The controller that flew it.
    pub controller: String,
}

/// A recording prepared for playback.
pub struct Player {
    /// Every step of every episode, in order.
    pub frames: Vec<ReplayFrame>,
    /// The recorded scenario.
    pub scenario: Scenario,
    /// Cable geometry for drawing.
    pub cables: CableGeometry,
    /// The file's name.
    pub name: String,
}

impl Player {
    /// Prepares a recording; fails when it is not a skyhaul recording.
    pub fn new(rec: &Recording, name: &str) -> Result<Player, super::TuiError> {
        let session = rec.session(name)?;
        let scenario = Scenario::from_recorded_toml(&session.scenario_toml, name)?;
        let decode = super::TuiError::Other;
        let states: Vec<StateMsg> = rec.decode(schema::STATE.name).map_err(decode)?;
        let metrics: Vec<MetricsMsg> = rec.decode(schema::METRICS.name).map_err(decode)?;
        let rewards: Vec<RewardMsg> = rec.decode(schema::REWARD.name).map_err(decode)?;
        let actions: Vec<ActionMsg> = rec.decode(schema::ACTION.name).map_err(decode)?;
        let events: Vec<EpisodeEventMsg> = rec.decode(schema::EPISODE.name).map_err(decode)?;
        let seeds: BTreeMap<u64, u64> = events.iter().map(|e| (e.episode, e.seed)).collect();
        let key = |e: u64, s: u64| (e, s);
        let metrics: BTreeMap<_, _> = metrics
            .into_iter()
            .map(|m| (key(m.episode, m.step), m))
            .collect();
        let rewards: BTreeMap<_, _> = rewards
            .into_iter()
            .map(|m| (key(m.episode, m.step), m))
            .collect();
        let actions: BTreeMap<_, _> = actions
            .into_iter()
            .map(|m| (key(m.episode, m.step), m))
            .collect();
        let frames = states
            .iter()
            .map(|s| {
                let m = metrics.get(&key(s.episode, s.step));
                let r = rewards.get(&key(s.episode, s.step));
                ReplayFrame {
                    episode: s.episode,
                    seed: seeds.get(&s.episode).copied().unwrap_or(0),
                    time_s: s.time_s,
                    state: s.to_state(),
                    metrics: m.map(|m| m.to_step_metrics()).unwrap_or(StepMetrics {
                        swing_deg: Vec::new(),
                        formation_error_m: Vec::new(),
                        goal_error_m: f32::NAN,
                        pendulum_deg: f32::NAN,
                        carried_speed_m_s: f32::NAN,
                    }),
                    reward: r.map(|r| r.reward.0).unwrap_or(f32::NAN),
                    return_: r.map(|r| r.return_.0).unwrap_or(f32::NAN),
                    goal_m: m.map(|m| m.goal()).unwrap_or(Vec3::ZERO),
                    cables_taut: m.map(|m| m.cables_taut.clone()).unwrap_or_default(),
                    settled_since_s: m.and_then(|m| m.settled_since_s),
                    controller: actions
                        .get(&key(s.episode, s.step))
                        .map(|a| a.controller.clone())
                        .unwrap_or_default(),
                }
            })
            .collect();
        let cables = CableGeometry::nominal(&scenario).map_err(super::TuiError::Other)?;
        Ok(Player {
            frames,
            scenario,
            cables,
            name: name.to_string(),
        })
    }

    /// The dashboard showing frame `index` (with the charts of the seconds before it).
    pub fn dashboard_at(&self, index: usize) -> Dashboard {
        let Some(frame) = self.frames.get(index) else {
            let mut d = Dashboard::new(
                &self.scenario,
                crate::sim::state::TeamState {
                    drones: Vec::new(),
                    payload: None,
                },
                Vec3::ZERO,
            );
            d.mode = "REPLAY".into();
            d.message = "the recording holds no steps".into();
            return d;
        };
        let mut d = Dashboard::new(&self.scenario, frame.state.clone(), frame.goal_m);
        d.mode = "REPLAY".into();
        d.recording = self.name.clone();
        d.episode = frame.episode;
        d.seed = frame.seed;
        let first = self.frames[..=index]
            .iter()
            .rposition(|f| f.episode != frame.episode || f.time_s < frame.time_s - HISTORY_S)
            .map(|i| i + 1)
            .unwrap_or(0);
        for f in &self.frames[first..=index] {
            d.push_step(
                f.time_s,
                f.state.clone(),
                f.metrics.clone(),
                f.reward,
                f.return_,
                f.goal_m,
                &self.cables,
                f.cables_taut.clone(),
            );
            d.settled_since_s = f.settled_since_s;
        }
        d.message = format!("flown by {}", frame.controller.to_uppercase());
        d.replay_position = Some((index + 1, self.frames.len()));
        d
    }
}

/// Plays a recording in the terminal until the operator quits.
pub fn run_replay(
    player: &Player,
    interrupted: &'static AtomicBool,
) -> Result<(), super::TuiError> {
    // A terminal that goes away leaves the loop stuck in crossterm: the watchdog ends it.
    let watchdog = super::hangup::watch(interrupted, || {})?;
    let mut terminal = ratatui::try_init()?;
    let result = replay_loop(&mut terminal, player, interrupted, watchdog.heartbeat());
    ratatui::restore();
    result
}

fn replay_loop(
    terminal: &mut ratatui::DefaultTerminal,
    player: &Player,
    interrupted: &AtomicBool,
    heartbeat: &super::hangup::Heartbeat,
) -> Result<(), super::TuiError> {
    let n = player.frames.len();
    let steps_per_s = 1.0 / player.scenario.world.control_dt_s as f64;
    let mut position = 0.0f64;
    let mut speed = REAL_TIME;
    let mut paused = false;
    let mut last = Instant::now();
    let mut shown = usize::MAX;
    let mut force = true;
    loop {
        heartbeat.beat();
        if interrupted.load(Ordering::SeqCst) {
            return Ok(());
        }
        if event::poll(Duration::from_millis(33))? {
            match event::read()? {
                Event::Key(key) => match replay_action(&key) {
                    Some(KeyAction::Quit) => return Ok(()),
                    Some(KeyAction::Pause) => paused = !paused,
                    Some(KeyAction::Step) => {
                        paused = true;
                        position = (position.floor() + 1.0).min(n.saturating_sub(1) as f64);
                    }
                    Some(KeyAction::Faster) => speed = (speed + 1).min(SPEEDS.len() - 2),
                    Some(KeyAction::Slower) => speed = speed.saturating_sub(1),
                    Some(KeyAction::SeekBack) => position = (position - 5.0 * steps_per_s).max(0.0),
                    Some(KeyAction::SeekForward) => {
                        position = (position + 5.0 * steps_per_s).min(n.saturating_sub(1) as f64)
                    }
                    Some(KeyAction::Home) => position = 0.0,
                    Some(KeyAction::End) => position = n.saturating_sub(1) as f64,
                    _ => {}
                },
                Event::Resize(_, _) => force = true,
                _ => {}
            }
        }
        let dt = last.elapsed().as_secs_f64();
        last = Instant::now();
        if !paused {
            position =
                (position + dt * steps_per_s * SPEEDS[speed]).min(n.saturating_sub(1) as f64);
        }
        let index = position as usize;
        if index != shown || force {
            let mut d = player.dashboard_at(index);
            d.paused = paused;
            d.speed = speed_label(speed);
            d.realtime_factor = if paused { 0.0 } else { SPEEDS[speed] };
            terminal.draw(|f| draw(f, &d, REPLAY_KEYS))?;
            shown = index;
            force = false;
        }
    }
}
