//! The read-only dashboard of a remote session (`skyhaul attach --tui`): the same views, fed by
//! the session's Zenoh messages instead of a local simulation.

use super::dashboard::Dashboard;
use super::draw::draw;
use crate::record::messages::{ActionMsg, MetricsMsg, RewardMsg, StateMsg};
use crate::scenario::Scenario;
use crate::sim::CableGeometry;
use rapier3d::glamx::Vec3;
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

/// Key help of the attached dashboard.
pub const ATTACHED_KEYS: &str = "read-only view of a remote session · q quit";

/// Shows session `id` until it ends or the user quits.
pub fn run_attached(
    session: &Session,
    id: &str,
    endpoint: &str,
    interrupted: &'static AtomicBool,
) -> Result<(), super::TuiError> {
    // A terminal that goes away leaves the loop stuck in crossterm: the watchdog ends it.
    let watchdog = super::hangup::watch(interrupted, || {})?;
    let replies = session
        .get(format!("skyhaul/{id}/scenario"))
        .timeout(Duration::from_secs(3))
        .wait()
        .map_err(|e| super::TuiError::Other(format!("{e}")))?;
    let reply = replies.recv().map_err(|_| {
        super::TuiError::Other(format!("session {id} did not answer for its scenario"))
    })?;
    let sample = reply.result().map_err(|e| {
        super::TuiError::Other(format!("scenario query: {:?}", e.payload().try_to_string()))
    })?;
    let text = sample
        .payload()
        .try_to_string()
        .map_err(|e| super::TuiError::Other(format!("{e}")))?
        .into_owned();
    let scenario = Scenario::from_toml_str(&text, &format!("skyhaul/{id}/scenario"))?;
    let cables = CableGeometry::nominal(&scenario).map_err(super::TuiError::Other)?;
    let start = crate::sim::Simulation::new(&scenario, scenario.seeds.base)?.true_state();
    // The current episode's start event, asked for: it went out before we attached.
    let current = crate::bus::attach::current_episode(session, id);
    let goal = current
        .as_ref()
        .and_then(|e| serde_json::from_value::<[f32; 3]>(e["goal_m"].clone()).ok())
        .map(Vec3::from_array)
        .unwrap_or(Vec3::ZERO);
    let mut d = Dashboard::new(&scenario, start, goal);
    d.zenoh = format!("{endpoint} skyhaul/{id}");
    d.recording = "(remote)".into();
    d.mode = current
        .as_ref()
        .and_then(|e| e["controller"].as_str())
        .map(|c| c.to_uppercase())
        .unwrap_or_else(|| "ATTACHED".into());
    d.seed = current
        .as_ref()
        .and_then(|e| e["seed"].as_u64())
        .unwrap_or(0);
    let data = session
        .declare_subscriber(format!("skyhaul/{id}/*"))
        .wait()
        .map_err(|e| super::TuiError::Other(format!("{e}")))?;
    let alive = session
        .liveliness()
        .declare_subscriber(format!("skyhaul/{id}/alive"))
        .wait()
        .map_err(|e| super::TuiError::Other(format!("{e}")))?;

    let mut terminal = ratatui::try_init()?;
    let result = (|| -> Result<(), super::TuiError> {
        let mut latest_state: Option<StateMsg> = None;
        let mut latest_reward: Option<RewardMsg> = None;
        let mut episode = u64::MAX;
        let mut last_draw = Instant::now() - Duration::from_secs(1);
        let mut drawn = u64::MAX;
        // The session's real-time factor: simulated over wall time of the states received.
        let mut rate_window: Option<(Instant, f64)> = None;
        loop {
            if interrupted.load(Ordering::SeqCst) {
                return Ok(());
            }
            if let Ok(Some(s)) = alive.try_recv() {
                if s.kind() == SampleKind::Delete {
                    d.message = format!("session {id} ended — press q");
                    d.version += 1;
                }
            }
            while let Ok(Some(sample)) = data.try_recv() {
                let key = sample.key_expr().as_str().to_string();
                let bytes = sample.payload().to_bytes();
                match key.rsplit('/').next().unwrap_or("") {
                    "state" => {
                        latest_state = serde_json::from_slice(&bytes).ok();
                        if let Some(t) = latest_state.as_ref().map(|s| s.time_s) {
                            match rate_window {
                                Some((since, t0)) if t >= t0 => {
                                    let wall = since.elapsed().as_secs_f64();
                                    if wall >= 0.5 {
                                        d.realtime_factor = (t - t0) / wall;
                                        rate_window = Some((Instant::now(), t));
                                    }
                                }
                                // First state, or a new episode started from t = 0.
                                _ => rate_window = Some((Instant::now(), t)),
                            }
                        }
                    }
                    "reward" => latest_reward = serde_json::from_slice(&bytes).ok(),
                    "event" => {
                        let v: serde_json::Value =
                            serde_json::from_slice(&bytes).unwrap_or_default();
                        if v["event"] == "start" {
                            d.seed = v["seed"].as_u64().unwrap_or(0);
                        } else if v["event"] == "end" {
                            let s = &v["summary"];
                            d.message = format!(
                                "episode {} ended: {} · success {} · held at end {} · final \
                                 error {:.2} m",
                                v["episode"],
                                s["termination"].as_str().unwrap_or("?"),
                                s["success"],
                                s["held_at_end"],
                                s["final_payload_error_m"].as_f64().unwrap_or(f64::NAN)
                            );
                        }
                    }
                    "action" => {
                        if let Ok(a) = serde_json::from_slice::<ActionMsg>(&bytes) {
                            d.mode = a.controller.to_uppercase();
                        }
                    }
                    "metrics" => {
                        let (Ok(m), Some(s)) = (
                            serde_json::from_slice::<MetricsMsg>(&bytes),
                            latest_state.as_ref(),
                        ) else {
                            continue;
                        };
                        if m.episode != episode {
                            episode = m.episode;
                            let seed = d.seed;
                            d.start_episode(m.episode, seed, s.to_state(), Vec3::ZERO, &cables);
                        }
                        let metrics = m.to_step_metrics();
                        let (reward, ret) = latest_reward
                            .as_ref()
                            .map(|r| (r.reward.0, r.return_.0))
                            .unwrap_or((f32::NAN, f32::NAN));
                        let goal = m.goal();
                        d.push_step(
                            s.time_s,
                            s.to_state(),
                            metrics,
                            reward,
                            ret,
                            goal,
                            &cables,
                            m.cables_taut.clone(),
                        );
                        d.settled_since_s = m.settled_since_s;
                    }
                    _ => {}
                }
            }
            watchdog.heartbeat().beat();
            if event::poll(Duration::from_millis(20))? {
                if let Event::Key(k) = event::read()? {
                    let quit = k.kind != KeyEventKind::Release
                        && (matches!(k.code, KeyCode::Char('q') | KeyCode::Esc)
                            || (k.code == KeyCode::Char('c')
                                && k.modifiers.contains(KeyModifiers::CONTROL)));
                    if quit {
                        return Ok(());
                    }
                }
            }
            if d.version != drawn && last_draw.elapsed() >= Duration::from_millis(33) {
                terminal.draw(|f| draw(f, &d, ATTACHED_KEYS))?;
                drawn = d.version;
                last_draw = Instant::now();
            }
        }
    })();
    ratatui::restore();
    result
}
