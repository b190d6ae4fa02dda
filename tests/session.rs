//! The dashboard's session without a terminal: its simulation thread publishes the episode
//! `start`/`end` events and answers `episode` queries like `fly`; a mode the operator chose holds
//! into the next episode; and the recording, with the held mode, replays bit for bit.

use skyhaul::control::Mode;
use skyhaul::tui::dashboard::Dashboard;
use skyhaul::tui::keys::KeyAction;
use skyhaul::tui::live::{simulation_loop, LiveOptions, SimCommand, SPEEDS};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// A loopback port for this test file, spread by process id so parallel runs do not collide.
fn endpoint() -> String {
    format!(
        "tcp/127.0.0.1:{}",
        40000 + (std::process::id() % 5000) as u16
    )
}

fn wait_until(what: &str, timeout: Duration, mut ok: impl FnMut() -> bool) {
    let start = Instant::now();
    while !ok() {
        assert!(start.elapsed() < timeout, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn a_dashboard_session_publishes_episodes_holds_the_mode_and_replays() {
    let mut scenario = skyhaul::scenario::Scenario::embedded_default();
    scenario.episode.duration_s = 1.0;
    let dir = tempfile::tempdir().unwrap();
    let record = dir.path().join("dashboard.mcap");
    let bus_opts = skyhaul::bus::BusOptions {
        listen: vec![endpoint()],
        connect: vec![],
        ..Default::default()
    };
    let bus = skyhaul::bus::Bus::open(&bus_opts, "dash", &scenario).unwrap();
    let client = skyhaul::bus::open_session(&skyhaul::bus::BusOptions {
        listen: vec![],
        connect: vec![endpoint()],
        ..Default::default()
    })
    .unwrap();
    let events = client
        .declare_subscriber("skyhaul/dash/event")
        .wait()
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));

    let opts = LiveOptions {
        scenario: scenario.clone(),
        seed: 77,
        record: Some(record.clone()),
        mode: Mode::Pid,
        command_line: "test".into(),
        // Flat out: the test should not wait for real time.
        speed: SPEEDS.len() - 1,
        bus: Some(Arc::new(bus)),
        mpc: Err("no model in this test".into()),
    };
    let first = skyhaul::episode::EpisodeRunner::new(&scenario, 0, 1).unwrap();
    let dashboard = Arc::new(Mutex::new(Dashboard::new(
        &scenario,
        first.sim().true_state(),
        first.goal_m(),
    )));
    let (tx, rx) = mpsc::channel();
    let sim_dashboard = dashboard.clone();
    let sim = std::thread::spawn(move || simulation_loop(opts, sim_dashboard, rx));

    // Pause, switch to teleop, and let the episode end in that mode.
    tx.send(SimCommand::Key(KeyAction::Pause)).unwrap();
    tx.send(SimCommand::Key(KeyAction::Teleop)).unwrap();
    tx.send(SimCommand::Key(KeyAction::Step)).unwrap();
    wait_until("teleop", Duration::from_secs(10), || {
        dashboard.lock().unwrap().mode == "TELEOP"
    });
    tx.send(SimCommand::Key(KeyAction::Pause)).unwrap();
    wait_until("the second episode", Duration::from_secs(30), || {
        dashboard.lock().unwrap().episode >= 1
    });
    // The operator's mode held into the new episode.
    std::thread::sleep(Duration::from_millis(50));
    assert_eq!(dashboard.lock().unwrap().mode, "TELEOP");

    // A late attacher asks for the current episode.
    let replies = client
        .get("skyhaul/dash/episode")
        .timeout(Duration::from_secs(2))
        .wait()
        .unwrap();
    let reply = replies.recv().unwrap();
    let sample = reply.result().unwrap();
    let current: serde_json::Value = serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
    assert_eq!(current["event"], "start");
    assert!(current["episode"].as_u64().unwrap() >= 1, "{current}");
    let seed = skyhaul::episode::episode_seed(77, current["episode"].as_u64().unwrap());
    assert_eq!(current["seed"].as_u64(), Some(seed), "{current}");

    tx.send(SimCommand::Quit).unwrap();
    let path = sim.join().unwrap().unwrap().expect("a recording");
    assert_eq!(path, record);

    let mut seen = Vec::new();
    while let Ok(Some(sample)) = events.try_recv() {
        let v: serde_json::Value = serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
        seen.push((
            v["event"].as_str().unwrap_or("").to_string(),
            v["episode"].as_u64(),
        ));
    }
    let _ = client.close().wait();
    assert_eq!(seen.first(), Some(&("start".into(), Some(0))), "{seen:?}");
    assert!(seen.contains(&("end".into(), Some(0))), "{seen:?}");
    assert!(seen.contains(&("start".into(), Some(1))), "{seen:?}");
    assert_eq!(seen.last().map(|e| e.0.as_str()), Some("end"), "{seen:?}");

    let rec = skyhaul::record::Recording::read(&record).unwrap();
    let outcome = skyhaul::record::replay(&rec, "dashboard.mcap", true).unwrap();
    assert!(outcome.episodes >= 2, "{outcome:?}");
    assert!(
        outcome.first_difference.is_none(),
        "{:?}",
        outcome.first_difference
    );
    // The second episode flew teleop from its first step.
    assert_eq!(outcome.summaries[1].controller, "teleop");
}
