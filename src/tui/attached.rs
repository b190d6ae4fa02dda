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
    interrupted: &AtomicBool,
) -> anyhow::Result<()> {
    let replies = session
        .get(format!("skyhaul/{id}/scenario"))
        .timeout(Duration::from_secs(3))
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let reply = replies
        .recv()
        .map_err(|_| anyhow::anyhow!("session {id} did not answer for its scenario"))?;
    let sample = reply
        .result()
        .map_err(|e| anyhow::anyhow!("scenario query: {:?}", e.payload().try_to_string()))?;
    let text = sample
        .payload()
        .try_to_string()
        .map_err(|e| anyhow::anyhow!("{e}"))?
        .into_owned();
    let scenario = Scenario::from_toml_str(&text, &format!("skyhaul/{id}/scenario"))?;
    let cables = CableGeometry::nominal(&scenario).map_err(anyhow::Error::msg)?;
    let start = crate::sim::Simulation::new(&scenario, scenario.seeds.base)?.true_state();
    let mut d = Dashboard::new(&scenario, start, Vec3::ZERO);
    d.zenoh = format!("{endpoint} skyhaul/{id}");
    d.recording = "(remote)".into();
    d.mode = "ATTACHED".into();
    let data = session
        .declare_subscriber(format!("skyhaul/{id}/*"))
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let alive = session
        .liveliness()
        .declare_subscriber(format!("skyhaul/{id}/alive"))
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;

    let mut terminal = ratatui::try_init()?;
    let result = (|| -> anyhow::Result<()> {
        let mut latest_state: Option<StateMsg> = None;
        let mut latest_reward: Option<RewardMsg> = None;
        let mut episode = u64::MAX;
        let mut last_draw = Instant::now() - Duration::from_secs(1);
        let mut drawn = u64::MAX;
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
                    "state" => latest_state = serde_json::from_slice(&bytes).ok(),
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
                    }
                    _ => {}
                }
            }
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
