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

/// Freezes a process (SIGSTOP): it keeps its connection and never reads again.
fn freeze(child: &Child) {
    let ok = std::process::Command::new("kill")
        .args(["-STOP", &child.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill -STOP failed");
}

#[test]
fn a_stalled_subscriber_neither_stops_the_flight_nor_costs_a_live_one_an_event() {
    use std::io::BufRead;
    // 30 episodes of 20 s flat out: tens of MB of samples, far beyond what the frozen
    // subscriber's socket buffers hold.
    let episodes = 30;
    let mut fly = flight(
        8,
        "stalled",
        &[
            "--episodes",
            &episodes.to_string(),
            "--duration",
            "20",
            "--no-record",
            "--realtime",
            "16",
        ],
    );
    let live = client(8);
    wait_alive(&live, "stalled");
    let (starts, ends) = (
        std::sync::Arc::new(std::sync::Mutex::new(Vec::new())),
        std::sync::Arc::new(std::sync::Mutex::new(Vec::new())),
    );
    let (s2, e2) = (starts.clone(), ends.clone());
    let _events = live
        .declare_subscriber("skyhaul/stalled/event")
        .callback(move |sample| {
            let v: serde_json::Value =
                serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
            match v["event"].as_str() {
                Some("start") => s2.lock().unwrap().push(v["episode"].as_u64().unwrap()),
                Some("end") => e2.lock().unwrap().push(v["episode"].as_u64().unwrap()),
                _ => {}
            }
        })
        .wait()
        .unwrap();
    // The stalled subscriber: `attach` frozen once it has printed its first message.
    let mut stalled = skyhaul()
        .args(["attach", "--json", "--connect", &endpoint(8)])
        .args(["--session", "stalled", "--wait", "20"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut first = String::new();
    std::io::BufReader::new(stalled.stdout.as_mut().unwrap())
        .read_line(&mut first)
        .unwrap();
    assert!(first.contains("skyhaul/stalled/"), "{first}");
    freeze(&stalled);
    // Episode 0 may have started before the live subscriber: count from the first it saw.
    let flown = {
        let mut out = String::new();
        let stdout = fly.stdout.take().unwrap();
        std::io::BufReader::new(stdout)
            .lines()
            .for_each(|l| out.push_str(&(l.unwrap() + "\n")));
        out
    };
    let status = fly.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(&mut fly.stderr.take().unwrap(), &mut err).unwrap();
    assert!(status.success(), "{err}");
    assert_eq!(flown.lines().count(), episodes, "{flown}");
    // The session closes its bus only after putting every queued event.
    std::thread::sleep(Duration::from_millis(500));
    let frozen = std::fs::read_to_string(format!("/proc/{}/stat", stalled.id()))
        .unwrap()
        .rsplit(')')
        .next()
        .unwrap()
        .trim_start()
        .starts_with('T');
    let _ = stalled.kill();
    let _ = stalled.wait();
    assert!(frozen, "the stalled subscriber should have stayed frozen");
    let starts = starts.lock().unwrap().clone();
    let first_seen = *starts
        .first()
        .expect("no start event reached the live subscriber");
    let expected: Vec<u64> = (first_seen..episodes as u64).collect();
    assert_eq!(starts, expected, "a start event was lost or reordered");
    let mut ends = ends.lock().unwrap().clone();
    ends.retain(|e| *e >= first_seen);
    assert_eq!(ends, expected, "an end event was lost or reordered");
}

/// `assets/zenoh-tls.json5` with its certificates from `tests/fixtures/tls` (made by
/// `tools/make_tls_certs.sh` for localhost / 127.0.0.1) and its dictionary by absolute path;
/// `(user, password)` replace the ones the file presents.
fn tls_config(dir: &Path, name: &str, (user, password): (&str, &str)) -> std::path::PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let certs = root.join("tests/fixtures/tls");
    let text = std::fs::read_to_string(root.join("assets/zenoh-tls.json5"))
        .unwrap()
        .replace("\"tls/", &format!("\"{}/", certs.display()))
        .replace(
            "\"assets/zenoh-credentials.txt\"",
            &format!(
                "\"{}\"",
                root.join("assets/zenoh-credentials.txt").display()
            ),
        );
    let text = text
        .replace("user: \"pilot\"", &format!("user: \"{user}\""))
        .replace(
            "password: \"change-me\"",
            &format!("password: \"{password}\""),
        );
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

/// Whether Python has `zenoh` (eclipse-zenoh, tools/requirements-bus.txt); under `CI=true`
/// its absence fails the test instead of skipping it.
fn python_zenoh() -> bool {
    let ok = std::process::Command::new("python3")
        .args(["-c", "import zenoh"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "python3 cannot import zenoh: pip install -r tools/requirements-bus.txt"
        );
        eprintln!(
            "skipped: python3 cannot import zenoh (pip install -r tools/requirements-bus.txt)"
        );
    }
    ok
}

/// What `tools/zenoh_subscribe_check.py` received in 3 s at `endpoint`.
fn python_subscriber(endpoint: &str, who: Option<(&str, &str)>) -> serde_json::Value {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut c = std::process::Command::new("python3");
    c.arg(root.join("tools/zenoh_subscribe_check.py"))
        .args([endpoint, "tls", "3", "--ca"])
        .arg(root.join("tests/fixtures/tls/ca-cert.pem"));
    if let Some((user, password)) = who {
        c.args(["--user", user, "--password", password]);
    }
    let out = c.output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    serde_json::from_slice(out.stdout.trim_ascii())
        .unwrap_or_else(|e| panic!("{e}: {}", text(&out)))
}

#[test]
fn the_tls_config_admits_a_python_subscriber_with_credentials_and_refuses_others() {
    if !python_zenoh() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let session_config = tls_config(dir.path(), "session.json5", ("pilot", "change-me"));
    let tls = format!("tls/127.0.0.1:{}", port(9));
    let mut fly = skyhaul()
        .args(["fly", "--no-record", "--realtime", "1", "--duration", "40"])
        .args([
            "--session-id",
            "tls",
            "--zenoh-listen",
            &tls,
            "--zenoh-config",
        ])
        .arg(&session_config)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let admitted = loop {
        let got = python_subscriber(&tls, Some(("viewer", "look-only")));
        if got["received"]["state"].as_u64().unwrap_or(0) > 0 {
            break got;
        }
        assert!(
            start.elapsed() < Duration::from_secs(25),
            "the right credentials never received a state: {got}"
        );
    };
    assert!(
        admitted["received"]["metrics"].as_u64().unwrap_or(0) > 0,
        "{admitted}"
    );
    for (who, what) in [
        (Some(("viewer", "wrong")), "a wrong password"),
        (None, "no credentials"),
    ] {
        let got = python_subscriber(&tls, who);
        assert_eq!(
            got["received"]["state"].as_u64().unwrap_or(0),
            0,
            "{what} was admitted: {got}"
        );
    }
    // Plain TCP to a TLS endpoint does not get in either.
    let plain = python_subscriber(
        &format!("tcp/127.0.0.1:{}", port(9)),
        Some(("viewer", "look-only")),
    );
    assert_eq!(
        plain["received"]["state"].as_u64().unwrap_or(0),
        0,
        "{plain}"
    );
    let _ = fly.kill();
    let _ = fly.wait();
}

#[test]
fn the_access_list_lets_a_viewer_read_but_not_command() {
    let dir = tempfile::tempdir().unwrap();
    let session_config = tls_config(dir.path(), "session.json5", ("pilot", "change-me"));
    let viewer = tls_config(dir.path(), "viewer.json5", ("viewer", "look-only"));
    let tls = format!("tls/127.0.0.1:{}", port(10));
    let mut fly = skyhaul()
        .args(["fly", "--no-record", "--realtime", "1", "--duration", "40"])
        .args(["--accept-remote-commands", "--session-id", "acl"])
        .args(["--zenoh-listen", &tls, "--zenoh-config"])
        .arg(&session_config)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let attach = |config: &Path, extra: &[&str]| {
        skyhaul()
            .args([
                "attach",
                "--connect",
                &tls,
                "--session",
                "acl",
                "--wait",
                "20",
            ])
            .arg("--zenoh-config")
            .arg(config)
            .args(extra)
            .output()
            .unwrap()
    };
    // The viewer reads the stream...
    let read = attach(&viewer, &["--json", "--count", "3"]);
    assert!(read.status.success(), "{}", text(&read));
    assert!(text(&read).contains("skyhaul/acl/state"), "{}", text(&read));
    // ...but its waypoint never reaches the session, while the pilot's does.
    let sent = attach(&viewer, &["--waypoint", "1.5", "-1.5", "2.5"]);
    assert!(sent.status.success(), "{}", text(&sent));
    std::thread::sleep(Duration::from_secs(1));
    let pilot = attach(&session_config, &["--waypoint", "-1.5", "1.5", "2.0"]);
    assert!(pilot.status.success(), "{}", text(&pilot));
    std::thread::sleep(Duration::from_secs(1));
    let _ = fly.kill();
    let out = fly.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    let accepted: Vec<&str> = err
        .lines()
        .filter(|l| l.contains("remote command accepted"))
        .collect();
    assert_eq!(accepted.len(), 1, "{err}");
    assert!(accepted[0].contains("-1.5"), "the pilot's waypoint: {err}");
}
