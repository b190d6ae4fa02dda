//! `skyhaul attach`: find live sessions by their liveliness tokens, then stream one session's
//! messages as JSON lines (or readable lines), or send it a command.

use super::{open_session, BusOptions, PREFIX};
use crate::control::Mode;
use serde_json::Value;
use std::io::Write;
use std::time::{Duration, Instant};
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

/// What `attach` does.
#[derive(Debug, Clone)]
pub struct AttachOptions {
    /// Network options (connect endpoints, config file).
    pub bus: BusOptions,
    /// The session to attach to (default: the only live one).
    pub session: Option<String>,
    /// JSON lines instead of readable lines.
    pub json: bool,
    /// Only list live sessions.
    pub list: bool,
    /// Stop after this many state messages.
    pub count: Option<u64>,
    /// How long to wait for a session to appear, s.
    pub wait_s: f64,
    /// Send this waypoint command and exit.
    pub waypoint: Option<[f64; 3]>,
    /// Send this mode command and exit.
    pub mode: Option<Mode>,
    /// Show the read-only dashboard instead of printing messages.
    pub tui: bool,
}

/// Why `attach` stopped.
#[derive(Debug, thiserror::Error)]
pub enum AttachError {
    /// The Zenoh session could not be opened or asked.
    #[error(transparent)]
    Bus(#[from] super::BusError),
    /// No session, or several, to attach to (the message says which).
    #[error("{0}")]
    Sessions(String),
    /// Writing to the output failed.
    #[error("output: {0}")]
    Output(#[from] std::io::Error),
    /// The output could not be encoded.
    #[error("output: {0}")]
    Json(#[from] serde_json::Error),
    /// The read-only dashboard failed.
    #[error("dashboard: {0}")]
    Dashboard(Box<dyn std::error::Error + Send + Sync>),
}

/// The ids of the sessions whose liveliness tokens are up.
pub fn live_sessions(session: &Session) -> Result<Vec<String>, super::BusError> {
    let replies = session
        .liveliness()
        .get(format!("{PREFIX}/*/alive"))
        .timeout(Duration::from_millis(500))
        .wait()
        .map_err(|e| super::BusError::Declare(format!("liveliness query: {e}")))?;
    let mut ids = Vec::new();
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            let key = sample.key_expr().as_str();
            if let Some(id) = key
                .strip_prefix(&format!("{PREFIX}/"))
                .and_then(|k| k.strip_suffix("/alive"))
            {
                ids.push(id.to_string());
            }
        }
    }
    ids.sort();
    ids.dedup();
    Ok(ids)
}

/// The start event of session `id`'s current episode (its seed, goal, controller), asked of the
/// session itself so that an attacher that missed the event knows it; None if it did not answer.
pub fn current_episode(session: &Session, id: &str) -> Option<Value> {
    let replies = session
        .get(format!("{PREFIX}/{id}/episode"))
        .timeout(Duration::from_secs(2))
        .wait()
        .ok()?;
    let reply = replies.recv().ok()?;
    let sample = reply.result().ok()?;
    serde_json::from_slice(&sample.payload().to_bytes()).ok()
}

/// What `attach --tui` runs once a session is chosen: the dashboard of a remote session, given
/// the open Zenoh session, the chosen session's id and the endpoint (the terminal UI's, passed in
/// so that the bus does not depend on the UI).
pub type AttachedDashboard<'a> =
    &'a dyn Fn(&Session, &str, &str) -> Result<(), Box<dyn std::error::Error + Send + Sync>>;

/// Runs `attach`; returns the process exit code. `dashboard` runs for `--tui`.
pub fn run_attach(
    opts: &AttachOptions,
    out: &mut dyn Write,
    dashboard: AttachedDashboard,
) -> Result<u8, AttachError> {
    let session = open_session(&opts.bus)?;
    let start = Instant::now();
    let chosen = loop {
        let ids = live_sessions(&session)?;
        if opts.list && (!ids.is_empty() || start.elapsed().as_secs_f64() >= opts.wait_s) {
            if opts.json {
                writeln!(out, "{}", serde_json::to_string(&ids)?)?;
            } else if ids.is_empty() {
                writeln!(out, "no live skyhaul sessions")?;
            } else {
                for id in &ids {
                    writeln!(out, "{id}")?;
                }
            }
            let _ = session.close().wait();
            return Ok(0);
        }
        let found = match &opts.session {
            Some(want) => ids.iter().find(|i| *i == want).cloned(),
            None if ids.len() == 1 => Some(ids[0].clone()),
            None if ids.len() > 1 => {
                return Err(AttachError::Sessions(format!(
                    "several live sessions ({}): pick one with --session",
                    ids.join(", ")
                )))
            }
            None => None,
        };
        if let Some(id) = found {
            break id;
        }
        if start.elapsed().as_secs_f64() >= opts.wait_s {
            return Err(AttachError::Sessions(format!(
                "no live skyhaul session{} reachable at {} after {:.0} s",
                opts.session
                    .as_ref()
                    .map(|s| format!(" `{s}`"))
                    .unwrap_or_default(),
                opts.bus.connect.join(", "),
                opts.wait_s
            )));
        }
        std::thread::sleep(Duration::from_millis(200));
    };

    if opts.waypoint.is_some() || opts.mode.is_some() {
        if let Some(goal) = opts.waypoint {
            let key = format!("{PREFIX}/{chosen}/cmd/waypoint");
            session
                .put(&key, serde_json::json!({ "goal_m": goal }).to_string())
                .wait()
                .map_err(|e| super::BusError::Declare(e.to_string()))?;
            writeln!(out, "sent {key} {goal:?}")?;
        }
        if let Some(mode) = opts.mode {
            let key = format!("{PREFIX}/{chosen}/cmd/mode");
            session
                .put(&key, serde_json::json!({ "mode": mode }).to_string())
                .wait()
                .map_err(|e| super::BusError::Declare(e.to_string()))?;
            writeln!(out, "sent {key} {}", mode.name())?;
        }
        // Give the messages time to leave before the session closes.
        std::thread::sleep(Duration::from_millis(200));
        let _ = session.close().wait();
        return Ok(0);
    }

    if opts.tui {
        let endpoint = opts.bus.connect.join(",");
        let result = dashboard(&session, &chosen, &endpoint);
        let _ = session.close().wait();
        result.map_err(AttachError::Dashboard)?;
        return Ok(0);
    }
    let data = session
        .declare_subscriber(format!("{PREFIX}/{chosen}/*"))
        .wait()
        .map_err(|e| super::BusError::Declare(e.to_string()))?;
    let alive = session
        .liveliness()
        .declare_subscriber(format!("{PREFIX}/{chosen}/alive"))
        .wait()
        .map_err(|e| super::BusError::Declare(e.to_string()))?;
    if !opts.json {
        writeln!(out, "attached to {chosen}")?;
    }
    // The current episode first: its start event went out before we subscribed.
    if let Some(start) = current_episode(&session, &chosen) {
        let key = format!("{PREFIX}/{chosen}/episode");
        if opts.json {
            writeln!(
                out,
                "{}",
                serde_json::json!({ "key": key, "topic": "episode", "message": start })
            )?;
        } else {
            writeln!(out, "{}", readable("event", &start))?;
        }
    }
    let mut states = 0u64;
    loop {
        if let Ok(Some(sample)) = alive.try_recv() {
            if sample.kind() == SampleKind::Delete {
                if !opts.json {
                    writeln!(out, "session {chosen} ended")?;
                }
                break;
            }
        }
        let Ok(Some(sample)) = data.recv_timeout(Duration::from_millis(100)) else {
            continue;
        };
        let key = sample.key_expr().as_str().to_string();
        let topic = key.rsplit('/').next().unwrap_or("").to_string();
        let payload = sample.payload().to_bytes();
        let message: Value = serde_json::from_slice(&payload)
            .unwrap_or_else(|_| Value::String(String::from_utf8_lossy(&payload).into_owned()));
        if opts.json {
            writeln!(
                out,
                "{}",
                serde_json::json!({ "key": key, "topic": topic, "message": message })
            )?;
        } else {
            writeln!(out, "{}", readable(&topic, &message))?;
        }
        out.flush()?;
        if topic == "state" {
            states += 1;
            if opts.count.is_some_and(|n| states >= n) {
                break;
            }
        }
    }
    let _ = session.close().wait();
    Ok(0)
}

fn readable(topic: &str, m: &Value) -> String {
    let num = |v: &Value| {
        v.as_f64()
            .map(|x| format!("{x:+.2}"))
            .unwrap_or_else(|| "?".into())
    };
    let v3 = |v: &Value| format!("({}, {}, {})", num(&v[0]), num(&v[1]), num(&v[2]));
    match topic {
        "state" => format!(
            "state   ep {} step {:>5} t {:>7.2} s  leader {}  payload {}",
            m["episode"],
            m["step"],
            m["time_s"].as_f64().unwrap_or(0.0),
            v3(&m["drones"][0]["position_m"]),
            if m["payload"].is_null() {
                "none".into()
            } else {
                v3(&m["payload"]["position_m"])
            }
        ),
        "metrics" => format!(
            "metrics ep {} step {:>5}  goal error {} m  max swing {}°",
            m["episode"],
            m["step"],
            num(&m["goal_error_m"]),
            num(&m["max_swing_deg"])
        ),
        "reward" => format!(
            "reward  ep {} step {:>5}  {}  return {}",
            m["episode"],
            m["step"],
            num(&m["reward"]),
            num(&m["return"])
        ),
        "action" => format!(
            "action  ep {} step {:>5}  {} {}",
            m["episode"], m["step"], m["controller"], m["sticks"]
        ),
        _ => format!("{topic:<7} {m}"),
    }
}
