//! Zenoh on loopback only: a headless flight publishes while `skyhaul attach` receives; the
//! liveliness token comes and goes with the session; remote waypoints move the goal only when
//! accepted, and such a flight still replays bit for bit; a taken port is a clear error.

mod common;
use common::{skyhaul, text};
use std::path::Path;
use std::process::{Child, Output, Stdio};
use std::time::{Duration, Instant};
use zenoh::sample::SampleKind;
use zenoh::Wait;

/// A loopback port for test `k`, spread by process id so parallel runs do not collide.
fn port(k: u16) -> u16 {
    20000 + (std::process::id() % 2000) as u16 * 10 + k
}

fn endpoint(k: u16) -> String {
    format!("tcp/127.0.0.1:{}", port(k))
}

fn flight(k: u16, id: &str, extra: &[&str]) -> Child {
    skyhaul()
        .args([
            "fly",
            "--json",
            "--zenoh-listen",
            &endpoint(k),
            "--session-id",
            id,
        ])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// A client session connected to test `k`'s endpoint (retried until the flight listens).
fn client(k: u16) -> zenoh::Session {
    let opts = skyhaul::bus::BusOptions {
        listen: vec![],
        connect: vec![endpoint(k)],
        ..Default::default()
    };
    let start = Instant::now();
    loop {
        if let Ok(s) = skyhaul::bus::open_session(&opts) {
            return s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "could not connect to {}",
            endpoint(k)
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn wait_alive(session: &zenoh::Session, id: &str) {
    let start = Instant::now();
    while !skyhaul::bus::attach::live_sessions(session)
        .unwrap()
        .iter()
        .any(|s| s == id)
    {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "session {id} never appeared"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn attach_receives_the_state_stream_complete_and_in_order() {
    let fly = flight(
        1,
        "stream",
        // At 1x the flight lasts 12 s, so a slow start of `attach` on a loaded machine (CI runs
        // these tests side by side on two cores) still leaves most of the stream to check.
        &["--realtime", "1", "--duration", "12", "--no-record"],
    );
    let attach = skyhaul()
        .args([
            "attach",
            "--json",
            "--connect",
            &endpoint(1),
            "--session",
            "stream",
            "--wait",
            "20",
        ])
        .output()
        .unwrap();
    let fly_out = fly.wait_with_output().unwrap();
    assert!(fly_out.status.success(), "{}", text(&fly_out));
    assert!(attach.status.success(), "{}", text(&attach));
    let mut steps = Vec::new();
    for line in String::from_utf8(attach.stdout).unwrap().lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        if v["topic"] == "state" {
            assert_eq!(v["key"], "skyhaul/stream/state");
            steps.push(v["message"]["step"].as_u64().unwrap());
        }
    }
    assert!(!steps.is_empty(), "nothing received");
    assert!(
        steps.windows(2).all(|w| w[1] > w[0]),
        "out of order: {steps:?}"
    );
    let (first, last) = (steps[0], *steps.last().unwrap());
    let expected = last - first + 1;
    assert_eq!(last, 239, "the stream should run to the last step");
    assert!(first < 120, "attached late: first step {first}");
    assert!(
        steps.len() as f64 >= 0.99 * expected as f64,
        "received {} of {expected}",
        steps.len()
    );
}

#[test]
fn liveliness_token_appears_and_disappears_with_the_session() {
    let mut fly = flight(
        2,
        "lively",
        &["--realtime", "1", "--duration", "6", "--no-record"],
    );
    let session = client(2);
    let tokens = session
        .liveliness()
        .declare_subscriber("skyhaul/*/alive")
        .history(true)
        .wait()
        .unwrap();
    let mut appeared = false;
    let mut disappeared = false;
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(30) && !disappeared {
        if let Ok(Some(sample)) = tokens.recv_timeout(Duration::from_millis(200)) {
            assert_eq!(sample.key_expr().as_str(), "skyhaul/lively/alive");
            match sample.kind() {
                SampleKind::Put => appeared = true,
                SampleKind::Delete => disappeared = appeared,
            }
        }
    }
    assert!(appeared, "token never appeared");
    assert!(disappeared, "token never disappeared");
    assert!(fly.wait().unwrap().success());
    let _ = session.close().wait();
}

#[test]
fn queryables_answer_the_scenario_and_the_latest_state() {
    let mut fly = flight(
        3,
        "asked",
        &["--realtime", "1", "--duration", "20", "--no-record"],
    );
    let session = client(3);
    wait_alive(&session, "asked");
    std::thread::sleep(Duration::from_millis(500));
    let get = |key: &str| -> String {
        let replies = session
            .get(key)
            .timeout(Duration::from_secs(2))
            .wait()
            .unwrap();
        let reply = replies.recv().expect("a reply");
        let sample = reply.result().expect("an ok reply");
        String::from_utf8(sample.payload().to_bytes().to_vec()).unwrap()
    };
    let scenario = get("skyhaul/asked/scenario");
    assert!(scenario.contains("name = \"default\""), "{scenario}");
    let latest: serde_json::Value = serde_json::from_str(&get("skyhaul/asked/latest")).unwrap();
    assert_eq!(latest["drones"].as_array().unwrap().len(), 3);
    // A late attacher learns the current episode's seed and goal from the session itself.
    let episode: serde_json::Value = serde_json::from_str(&get("skyhaul/asked/episode")).unwrap();
    assert_eq!(episode["event"], "start");
    let base = skyhaul::scenario::Scenario::embedded_default().seeds.base;
    assert_eq!(
        episode["seed"].as_u64(),
        Some(skyhaul::episode::episode_seed(base, 0))
    );
    assert_eq!(episode["goal_m"].as_array().map(|g| g.len()), Some(3));
    let _ = session.close().wait();
    let _ = fly.kill();
    let _ = fly.wait();
}

fn remote_waypoint_flight(k: u16, id: &str, accept: bool, record: &Path) -> (Output, Output) {
    // 8 s at 1x: time for the client, the liveliness wait and `attach` to start on a loaded machine.
    let mut args = vec![
        "--realtime",
        "1",
        "--duration",
        "8",
        "--record",
        record.to_str().unwrap(),
    ];
    if accept {
        args.push("--accept-remote-commands");
    }
    let fly = flight(k, id, &args);
    // Wait until the flight is live, then send the command.
    let session = client(k);
    wait_alive(&session, id);
    let _ = session.close().wait();
    let send = skyhaul()
        .args([
            "attach",
            "--connect",
            &endpoint(k),
            "--session",
            id,
            "--waypoint",
            "1",
            "-1",
            "2.5",
        ])
        .output()
        .unwrap();
    (fly.wait_with_output().unwrap(), send)
}

fn recorded_inputs(file: &Path) -> Vec<serde_json::Value> {
    let rec = skyhaul::record::Recording::read(file).unwrap();
    rec.decode::<serde_json::Value>("/skyhaul/operator_input")
        .unwrap()
}

#[test]
fn remote_waypoint_moves_the_goal_when_accepted_and_replays() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("remote.mcap");
    let (fly, send) = remote_waypoint_flight(4, "accepting", true, &file);
    assert!(send.status.success(), "{}", text(&send));
    assert!(fly.status.success(), "{}", text(&fly));
    assert!(
        text(&fly).contains("remote command accepted"),
        "{}",
        text(&fly)
    );
    let inputs = recorded_inputs(&file);
    assert_eq!(inputs.len(), 1, "{inputs:?}");
    assert_eq!(inputs[0]["source"], "remote");
    assert_eq!(inputs[0]["input"]["kind"], "waypoint");
    assert_eq!(
        inputs[0]["input"]["goal_m"],
        serde_json::json!([1.0, -1.0, 2.5])
    );
    let summary: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&fly.stdout).lines().last().unwrap()).unwrap();
    assert_eq!(summary["goal_m"], serde_json::json!([1.0, -1.0, 2.5]));
    for flag in ["--verify", "--replan"] {
        let replay = skyhaul()
            .args(["replay", file.to_str().unwrap(), flag])
            .output()
            .unwrap();
        assert!(replay.status.success(), "{}", text(&replay));
    }
}

#[test]
fn remote_waypoint_is_ignored_without_acceptance() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("ignored.mcap");
    let (fly, send) = remote_waypoint_flight(5, "refusing", false, &file);
    assert!(send.status.success(), "{}", text(&send));
    assert!(fly.status.success(), "{}", text(&fly));
    assert!(
        text(&fly).contains("remote commands are off"),
        "{}",
        text(&fly)
    );
    assert!(recorded_inputs(&file).is_empty());
    let summary: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&fly.stdout).lines().last().unwrap()).unwrap();
    assert_ne!(summary["goal_m"], serde_json::json!([1.0, -1.0, 2.5]));
}

#[test]
fn malformed_commands_are_rejected_with_a_reason() {
    use skyhaul::bus::{parse_command, RemoteCommand};
    let bounds = ([-10.0, -10.0, 0.0], [10.0, 10.0, 10.0]);
    assert!(matches!(
        parse_command("skyhaul/x/cmd/waypoint", b"{\"goal_m\":[1,2,3]}", bounds),
        RemoteCommand::Accepted(_)
    ));
    for (key, payload, why) in [
        (
            "skyhaul/x/cmd/waypoint",
            &b"{\"goal\":[1,2,3]}"[..],
            "goal_m",
        ),
        ("skyhaul/x/cmd/waypoint", b"{\"goal_m\":[1,2]}", "goal_m"),
        (
            "skyhaul/x/cmd/waypoint",
            b"{\"goal_m\":[100,2,3]}",
            "outside",
        ),
        ("skyhaul/x/cmd/waypoint", b"not json", "expected"),
        (
            "skyhaul/x/cmd/mode",
            b"{\"mode\":\"fly\"}",
            "unknown variant",
        ),
        ("skyhaul/x/cmd/launch", b"{}", "unknown command"),
    ] {
        match parse_command(key, payload, bounds) {
            RemoteCommand::Rejected(reason) => assert!(reason.contains(why), "{key}: {reason}"),
            RemoteCommand::Accepted(i) => panic!("{key} {payload:?} accepted as {i:?}"),
        }
    }
}

#[test]
fn a_taken_port_is_a_clear_error() {
    let _taken = std::net::TcpListener::bind(("127.0.0.1", port(6))).unwrap();
    let out = skyhaul()
        .args([
            "fly",
            "--no-record",
            "--duration",
            "1",
            "--zenoh-listen",
            &endpoint(6),
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("cannot open the zenoh session") && err.contains(&port(6).to_string()),
        "{err}"
    );
}

#[test]
fn the_documented_user_password_config_admits_only_its_user() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = root.join("assets/zenoh-usrpwd.json5");
    let dir = tempfile::tempdir().unwrap();
    // The example names its dictionary relative to the repository root.
    let mut fly = skyhaul()
        .current_dir(root)
        .args([
            "fly",
            "--no-record",
            "--realtime",
            "1",
            "--duration",
            "30",
            "--session-id",
            "guarded",
        ])
        .args(["--zenoh-listen", &endpoint(7), "--zenoh-config"])
        .arg(&config)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let list = |config: Option<&Path>| -> String {
        let mut c = skyhaul();
        c.current_dir(root).args([
            "attach",
            "--list",
            "--json",
            "--wait",
            "3",
            "--connect",
            &endpoint(7),
        ]);
        if let Some(f) = config {
            c.arg("--zenoh-config").arg(f);
        }
        String::from_utf8(c.output().unwrap().stdout).unwrap()
    };
    let start = Instant::now();
    while !list(Some(&config)).contains("guarded") {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "the right credentials never saw the session"
        );
    }
    let wrong = dir.path().join("wrong.json5");
    let text = std::fs::read_to_string(&config)
        .unwrap()
        .replace("change-me", "wrong");
    std::fs::write(&wrong, text).unwrap();
    assert!(
        !list(Some(&wrong)).contains("guarded"),
        "a wrong password was admitted"
    );
    assert!(
        !list(None).contains("guarded"),
        "no credentials were admitted"
    );
    let _ = fly.kill();
    let _ = fly.wait();
}
