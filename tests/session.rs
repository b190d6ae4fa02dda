//! The dashboard's session without a terminal: its simulation thread publishes the episode
//! `start`/`end` events and answers `episode` queries like `fly`; a mode the operator chose holds
//! into the next episode; and the recording, with the held mode, replays bit for bit.

use skyhaul::control::Mode;
use skyhaul::tui::keys::KeyAction;
use skyhaul::tui::live::{spawn_simulation, LiveOptions, SimCommand, SimulationThread, SPEEDS};
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// A loopback port from `base`, spread by process id so parallel runs do not collide (each test
/// of this file has its own base: they may run side by side).
fn endpoint(base: u16) -> String {
    format!(
        "tcp/127.0.0.1:{}",
        base + (std::process::id() % 5000) as u16
    )
}

/// A dashboard simulation publishing as session `id`, and a client subscribed to its events
/// before it starts.
struct Watched {
    dashboard: Arc<std::sync::Mutex<skyhaul::tui::dashboard::Dashboard>>,
    tx: std::sync::mpsc::Sender<SimCommand>,
    sim: std::thread::JoinHandle<Result<Option<skyhaul::record::Recorded>, skyhaul::tui::TuiError>>,
    client: zenoh::Session,
    events: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
}

fn watched_dashboard(id: &str, port_base: u16, mut opts: LiveOptions) -> Watched {
    let bus_opts = skyhaul::bus::BusOptions {
        listen: vec![endpoint(port_base)],
        connect: vec![],
        ..Default::default()
    };
    let bus = skyhaul::bus::Bus::open(&bus_opts, id, &opts.scenario).unwrap();
    let client = skyhaul::bus::open_session(&skyhaul::bus::BusOptions {
        listen: vec![],
        connect: vec![endpoint(port_base)],
        ..Default::default()
    })
    .unwrap();
    let events = client
        .declare_subscriber(format!("skyhaul/{id}/event"))
        .wait()
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    opts.bus = Some(Arc::new(bus));
    let SimulationThread {
        dashboard,
        commands,
        handle,
        ..
    } = spawn_simulation(opts).unwrap();
    Watched {
        dashboard,
        tx: commands,
        sim: handle,
        client,
        events,
    }
}

fn wait_until(what: &str, timeout: Duration, mut ok: impl FnMut() -> bool) {
    let start = Instant::now();
    while !ok() {
        assert!(start.elapsed() < timeout, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Tiny models, learned fast.
fn learning(
    scenario: &skyhaul::scenario::Scenario,
    prefix: &std::path::Path,
) -> skyhaul::tui::learning::LiveLearning {
    let mut planner = skyhaul::pets::planner::PlannerConfig::for_scenario(scenario, 3);
    planner.horizon = 4;
    planner.sequences = 8;
    planner.particles = 1;
    planner.iterations = 1;
    planner.elites = 2;
    planner.threads = 1;
    skyhaul::tui::learning::LiveLearning {
        train: skyhaul::pets::model::TrainConfig {
            ensemble: 2,
            hidden_layers: 1,
            hidden_units: 16,
            epochs: 3,
            threads: 1,
            ..Default::default()
        },
        planner,
        models_prefix: prefix.to_path_buf(),
        window_s: 3600.0,
    }
}

#[test]
fn a_dashboard_session_publishes_episodes_holds_the_mode_and_replays() {
    let mut scenario = skyhaul::scenario::Scenario::embedded_default();
    scenario.episode.duration_s = 1.0;
    let dir = tempfile::tempdir().unwrap();
    let record = dir.path().join("dashboard.mcap");
    let opts = LiveOptions {
        scenario: scenario.clone(),
        seed: 77,
        record: Some(record.clone()),
        split: Default::default(),
        mode: Mode::Pid,
        command_line: "test".into(),
        // Flat out: the test should not wait for real time.
        speed: SPEEDS.len() - 1,
        bus: None,
        foxglove: None,
        mpc: Err("no model in this test".into()),
        learning: learning(&scenario, &dir.path().join("dashboard")),
        script: None,
    };
    let Watched {
        dashboard,
        tx,
        sim,
        client,
        events,
    } = watched_dashboard("dash", 40000, opts);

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
    let recorded = sim.join().unwrap().unwrap().expect("a recording");
    assert_eq!(recorded.files, std::slice::from_ref(&record));
    assert!(recorded.losses.is_empty(), "{:?}", recorded.losses);

    // Events leave on the bus's own thread, so the last may still be on its way when the
    // session has ended: read until the last episode's end arrives (or 10 s pass).
    let mut seen: Vec<(String, Option<u64>)> = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let ended = seen.last().is_some_and(|e| e.0 == "end");
        let wait = Duration::from_millis(if ended { 1 } else { 200 });
        match events.recv_timeout(wait) {
            Ok(Some(sample)) => {
                let v: serde_json::Value =
                    serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
                seen.push((
                    v["event"].as_str().unwrap_or("").to_string(),
                    v["episode"].as_u64(),
                ));
            }
            _ if ended || Instant::now() > deadline => break,
            _ => {}
        }
    }
    let _ = client.close().wait();
    assert_eq!(seen.first(), Some(&("start".into(), Some(0))), "{seen:?}");
    assert!(seen.contains(&("end".into(), Some(0))), "{seen:?}");
    assert!(seen.contains(&("start".into(), Some(1))), "{seen:?}");
    assert_eq!(seen.last().map(|e| e.0.as_str()), Some("end"), "{seen:?}");

    let rec = skyhaul::record::Recording::read(&record).unwrap();
    let outcome = skyhaul::session::replay(&rec, "dashboard.mcap", true).unwrap();
    assert!(outcome.episodes >= 2, "{outcome:?}");
    assert!(
        outcome.first_difference.is_none(),
        "{:?}",
        outcome.first_difference
    );
    // The second episode flew teleop from its first step.
    assert_eq!(outcome.summaries[1].controller, "teleop");
}

/// `f` in the dashboard: the chosen drone loses power (an operator input); the team detects
/// it, lets it go and flies on; the failure is an `event` on Zenoh and in the recording, which
/// replays bit for bit with `--replan`.
#[test]
fn the_operator_fails_a_drone_and_the_team_flies_on() {
    let mut scenario = skyhaul::scenario::Scenario::embedded_default();
    // Long enough that `f` lands mid-episode, flown at 16× so that the test sees it.
    scenario.episode.duration_s = 60.0;
    let dir = tempfile::tempdir().unwrap();
    let record = dir.path().join("fail.mcap");
    let opts = LiveOptions {
        scenario: scenario.clone(),
        seed: 9001,
        record: Some(record.clone()),
        split: Default::default(),
        mode: Mode::Pid,
        command_line: "test".into(),
        speed: SPEEDS.len() - 2,
        bus: None,
        foxglove: None,
        mpc: Err("no model in this test".into()),
        learning: learning(&scenario, &dir.path().join("fail")),
        script: None,
    };
    let Watched {
        dashboard,
        tx,
        sim,
        client,
        events,
    } = watched_dashboard("fail", 45000, opts);
    tx.send(SimCommand::Key(KeyAction::Pause)).unwrap();
    tx.send(SimCommand::Key(KeyAction::Select(1))).unwrap();
    tx.send(SimCommand::Key(KeyAction::Fail)).unwrap();
    tx.send(SimCommand::Key(KeyAction::Pause)).unwrap();
    wait_until(
        "the failure on the dashboard",
        Duration::from_secs(30),
        || {
            let d = dashboard.lock().unwrap();
            d.failed[1] && d.faults.contains("detected drone 1")
        },
    );
    // `n`: a new episode starts whole.
    tx.send(SimCommand::Key(KeyAction::Reset)).unwrap();
    wait_until("the next episode", Duration::from_secs(60), || {
        dashboard.lock().unwrap().episode >= 1
    });
    assert!(
        !dashboard.lock().unwrap().failed[1],
        "a new episode starts whole"
    );
    tx.send(SimCommand::Quit).unwrap();
    sim.join().unwrap().unwrap();

    let mut seen = Vec::new();
    while let Ok(Some(sample)) = events.try_recv() {
        let v: serde_json::Value = serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
        seen.push(v["event"].as_str().unwrap_or("").to_string());
    }
    let _ = client.close().wait();
    for want in ["fault", "detected", "released", "reformed"] {
        assert!(
            seen.iter().any(|e| e == want),
            "{want} not published: {seen:?}"
        );
    }
    let rec = skyhaul::record::Recording::read(&record).unwrap();
    let inputs: Vec<skyhaul::record::messages::InputMsg> =
        rec.decode(skyhaul::record::schema::INPUT.name).unwrap();
    assert!(inputs.iter().any(|i| matches!(
        &i.input,
        skyhaul::control::OperatorInput::Fault { drone: 1, .. }
    ) && i.source == "keyboard"));
    let outcome = skyhaul::session::replay(&rec, "fail.mcap", true).unwrap();
    assert!(
        outcome.first_difference.is_none(),
        "{:?}",
        outcome.first_difference
    );
    let first = &outcome.summaries[0];
    assert!(
        first.faults.len() == 1
            && first.faults[0].detected_after_s.is_some()
            && first.false_detections.is_empty(),
        "{first:?}"
    );
}

/// `l` in the dashboard: a model learned from the session's scripted teleop flight, flown with
/// `m`, saved beside the recording and attached to it; the session replays bit for bit with
/// `--replan`, the switch to the learned model included. The recording is split after every
/// episode (as the dashboard splits every hour): each piece carries the models learned before
/// it and names the planner flying at its start, so each replays alone with `--replan`.
#[test]
fn the_dashboard_learns_from_what_it_flew_and_flies_the_new_model() {
    let mut scenario = skyhaul::scenario::Scenario::embedded_default();
    scenario.episode.duration_s = 3.0;
    let dir = tempfile::tempdir().unwrap();
    let record = dir.path().join("learn.mcap");
    let script = skyhaul::control::script::InputScript::from_file(
        &std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/operator_flight.toml"),
    )
    .unwrap();
    let opts = LiveOptions {
        scenario: scenario.clone(),
        seed: 5,
        record: Some(record.clone()),
        split: skyhaul::record::SplitPolicy {
            every_s: Some(2.0),
            ..Default::default()
        },
        mode: Mode::Teleop,
        command_line: "test".into(),
        speed: SPEEDS.len() - 1,
        bus: None,
        foxglove: None,
        mpc: Err("no model yet".into()),
        learning: learning(&scenario, &dir.path().join("learn")),
        script: Some(script),
    };
    let SimulationThread {
        dashboard,
        commands: tx,
        handle: sim,
        ..
    } = spawn_simulation(opts).unwrap();

    // MPC is refused before there is a model.
    tx.send(SimCommand::Key(KeyAction::Mpc)).unwrap();
    wait_until("two episodes of teleop", Duration::from_secs(60), || {
        dashboard.lock().unwrap().episode >= 2
    });
    assert_eq!(dashboard.lock().unwrap().mode, "TELEOP");
    tx.send(SimCommand::Key(KeyAction::Learn)).unwrap();
    // `l` while it trains changes nothing: the next model is still model-2 (regression: it
    // used to count the refused `l` and name the next one model-3).
    tx.send(SimCommand::Key(KeyAction::Learn)).unwrap();
    wait_until("the learned model", Duration::from_secs(120), || {
        dashboard.lock().unwrap().learning.contains("model-1 flies")
    });
    let learned = dashboard.lock().unwrap().learning.clone();
    assert!(learned.contains("val mse"), "{learned}");
    match dashboard.lock().unwrap().learned.clone() {
        Some(Ok((name, rows))) => assert!(name == "model-1" && rows > 0, "{name} {rows}"),
        other => panic!("the dashboard does not say what was learned: {other:?}"),
    }
    tx.send(SimCommand::Key(KeyAction::Mpc)).unwrap();
    wait_until("MPC", Duration::from_secs(30), || {
        dashboard.lock().unwrap().mode == "MPC"
    });
    let episode = dashboard.lock().unwrap().episode;
    wait_until(
        "an episode flown by the learned model",
        Duration::from_secs(120),
        || dashboard.lock().unwrap().episode >= episode + 2,
    );
    // `l` again: a second model from everything, the MPC's flight included, flown at once.
    tx.send(SimCommand::Key(KeyAction::Learn)).unwrap();
    wait_until("the second model", Duration::from_secs(120), || {
        dashboard.lock().unwrap().learning.contains("model-2 flies")
    });
    let episode = dashboard.lock().unwrap().episode;
    wait_until(
        "an episode of the second model",
        Duration::from_secs(120),
        || dashboard.lock().unwrap().episode > episode,
    );
    // The settle log counts whole episodes per mode and model: the teleop ones before `l`,
    // and model-1's after the one `m` switched in the middle of.
    let settles = dashboard.lock().unwrap().settles.clone();
    assert!(
        settles.get("TELEOP").is_some_and(|m| m.episodes >= 2),
        "{settles:?}"
    );
    assert!(
        settles.get("MPC model-1").is_some_and(|m| m.episodes >= 1),
        "{settles:?}"
    );
    assert_eq!(
        dashboard.lock().unwrap().mpc_label.as_deref(),
        Some("MPC model-2")
    );
    tx.send(SimCommand::Quit).unwrap();
    sim.join().unwrap().unwrap();

    assert!(dir.path().join("learn.model-1.safetensors").exists());
    assert!(dir.path().join("learn.model-2.safetensors").exists());
    // One piece per episode, numbered from 0, each replaying alone with its controllers.
    let mut summaries = Vec::new();
    let mut selected = Vec::new();
    let mut last_names = Vec::new();
    for k in 0.. {
        let piece = skyhaul::record::piece_path(&record, k);
        if !piece.exists() {
            assert!(k >= 6, "only {k} pieces");
            break;
        }
        let rec = skyhaul::record::Recording::read(&piece).unwrap();
        let meta = &rec.metadata[skyhaul::record::schema::SESSION_METADATA];
        assert_eq!(meta["piece"], k.to_string());
        selected.push(
            meta.get(skyhaul::record::schema::SELECTED_PLANNER)
                .cloned()
                .unwrap_or_default(),
        );
        last_names = rec.attachments.iter().map(|a| a.name.clone()).collect();
        let name = piece.display().to_string();
        let outcome = skyhaul::session::replay(&rec, &name, true).unwrap();
        assert!(
            outcome.first_difference.is_none(),
            "{name}: {:?}",
            outcome.first_difference
        );
        assert_eq!(outcome.episodes, 1, "{name}");
        summaries.extend(outcome.summaries);
    }
    assert_eq!(last_names, ["model-1", "model-2"]);
    // Pieces after the first model flew start with it, the last with the second.
    assert!(selected.iter().any(|s| s == "model-1"), "{selected:?}");
    assert_eq!(selected.last().map(String::as_str), Some("model-2"));
    assert!(
        summaries.iter().any(|s| s.controller == "mpc"),
        "{summaries:?}"
    );
}

/// The dashboard's live Foxglove server (`skyhaul --foxglove`): a WebSocket client gets the
/// server info, an advertisement of exactly the recording's channels and, once it subscribes,
/// their messages — with no recording at all.
#[test]
fn the_dashboard_serves_its_channels_to_a_foxglove_client() {
    use tungstenite::client::IntoClientRequest;
    use tungstenite::Message;
    let mut scenario = skyhaul::scenario::Scenario::embedded_default();
    scenario.episode.duration_s = 2.0;
    let dir = tempfile::tempdir().unwrap();
    let live = skyhaul::bus::foxglove::FoxgloveLive::start("127.0.0.1", 0, &scenario, "test")
        .expect("a free loopback port");
    let url = live.address().to_string();
    let opts = LiveOptions {
        scenario: scenario.clone(),
        seed: 5,
        record: None,
        split: Default::default(),
        mode: Mode::Pid,
        command_line: "test".into(),
        // 4x: steady messages without flooding the client.
        speed: 4,
        bus: None,
        foxglove: Some(Arc::new(live)),
        mpc: Err("no model in this test".into()),
        learning: learning(&scenario, &dir.path().join("foxglove")),
        script: None,
    };
    let SimulationThread {
        commands, handle, ..
    } = spawn_simulation(opts).unwrap();
    let mut request = url.as_str().into_client_request().unwrap();
    request
        .headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let (mut socket, _) = tungstenite::connect(request).expect("the server answers");
    if let tungstenite::stream::MaybeTlsStream::Plain(tcp) = socket.get_mut() {
        tcp.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    }
    let (mut info, mut topics, mut received) = (None, Vec::new(), 0usize);
    let mut channel_of = std::collections::HashMap::new();
    let mut seen = std::collections::BTreeSet::new();
    let start = Instant::now();
    while received < 60 && start.elapsed() < Duration::from_secs(20) {
        match socket.read().expect("the server keeps talking") {
            Message::Text(text) => {
                let v: serde_json::Value = serde_json::from_str(text.as_str()).unwrap();
                match v["op"].as_str() {
                    Some("serverInfo") => info = Some(v),
                    Some("advertise") => {
                        let channels = v["channels"].as_array().unwrap().clone();
                        let subscriptions: Vec<serde_json::Value> = channels
                            .iter()
                            .map(|c| serde_json::json!({"id": c["id"], "channelId": c["id"]}))
                            .collect();
                        for c in &channels {
                            topics.push(c["topic"].as_str().unwrap().to_string());
                            channel_of.insert(
                                c["id"].as_u64().unwrap(),
                                c["topic"].as_str().unwrap().to_string(),
                            );
                        }
                        let subscribe =
                            serde_json::json!({"op": "subscribe", "subscriptions": subscriptions});
                        socket.send(Message::text(subscribe.to_string())).unwrap();
                    }
                    _ => {}
                }
            }
            Message::Binary(data) if data.first() == Some(&1) => {
                let id = u32::from_le_bytes(data[1..5].try_into().unwrap()) as u64;
                seen.insert(channel_of[&id].clone());
                received += 1;
            }
            _ => {}
        }
    }
    commands.send(SimCommand::Quit).unwrap();
    handle.join().unwrap().unwrap();
    let info = info.expect("server info first");
    assert_eq!(info["name"], "skyhaul test");
    topics.sort();
    let mut expected: Vec<String> = skyhaul::record::schema::ALL_TOPICS
        .iter()
        .map(|t| t.name.to_string())
        .collect();
    expected.sort();
    assert_eq!(topics, expected, "the recording's channels");
    assert!(received >= 60, "{received} messages");
    for topic in ["/tf", "/scene", "/skyhaul/state"] {
        assert!(seen.contains(topic), "nothing on {topic}: {seen:?}");
    }
}
