//! Recording and replay, end to end through the command line: every shipped scenario records and
//! replays bit for bit, golden recordings still replay, kill -9 and SIGTERM leave readable
//! files, and bad files get clear errors.

mod common;
use common::{root, run, skyhaul, text};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn every_shipped_scenario_records_and_replays_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["default", "single", "single_payload", "quad"] {
        let file = dir.path().join(format!("{name}.mcap"));
        let scenario = root().join(format!("scenarios/{name}.toml"));
        let fly = run(&[
            "fly",
            "--no-zenoh",
            "--scenario",
            s(&scenario),
            "--episodes",
            "2",
            "--duration",
            "4",
            "--json",
            "--record",
            s(&file),
        ]);
        assert!(fly.status.success(), "{name}: {}", text(&fly));
        let verify = run(&["replay", s(&file), "--verify"]);
        assert!(verify.status.success(), "{name}: {}", text(&verify));
        assert!(
            text(&verify).contains("2 episodes, 160 steps replayed bit for bit"),
            "{}",
            text(&verify)
        );
        let replan = run(&["replay", s(&file), "--replan"]);
        assert!(replan.status.success(), "{name}: {}", text(&replan));
    }
}

#[test]
fn golden_recordings_replay_bit_for_bit() {
    let dir = root().join("recordings/golden");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    files.sort();
    assert!(
        files.len() >= 5,
        "golden recordings missing in {}",
        dir.display()
    );
    assert!(
        files.iter().any(|f| s(f).contains("teleop")),
        "no teleoperation golden recording"
    );
    for f in files {
        let out = run(&["replay", s(&f), "--replan"]);
        assert!(out.status.success(), "{}: {}", f.display(), text(&out));
    }
}

#[test]
fn replay_names_the_first_differing_step_and_field() {
    use skyhaul::record::messages::StateMsg;
    use skyhaul::record::Recording;
    use skyhaul::session::replay;
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("a.mcap");
    let fly = run(&[
        "fly",
        "--no-zenoh",
        "--episodes",
        "1",
        "--duration",
        "2",
        "--json",
        "--record",
        s(&file),
    ]);
    assert!(fly.status.success());
    let mut rec = Recording::read(&file).unwrap();
    // Nudge one recorded value of step 7 by one ulp.
    let state_channel = *rec
        .channels
        .iter()
        .find(|(_, (c, _))| c.topic == "/skyhaul/state")
        .unwrap()
        .0;
    let m = rec
        .messages
        .iter_mut()
        .filter(|m| m.channel_id == state_channel)
        .nth(7)
        .unwrap();
    let mut msg: StateMsg = serde_json::from_slice(&m.data).unwrap();
    let v = &mut msg.drones[1].velocity_m_s[2];
    v.0 = f32::from_bits(v.0.to_bits() + 1);
    m.data = serde_json::to_vec(&msg).unwrap();
    let outcome = replay(&rec, "edited", false).unwrap();
    let d = outcome.first_difference.expect("a difference");
    assert_eq!(
        (d.episode, d.step, d.channel.as_str(), d.field.as_str()),
        (0, 7, "/skyhaul/state", "drones[1].velocity_m_s[2]")
    );
}

/// Starts a long flight that records to `file` and waits until some chunks are on disk.
fn start_long_flight(file: &Path) -> std::process::Child {
    let child = skyhaul()
        .args([
            "fly",
            "--no-zenoh",
            "--episodes",
            "100000",
            "--json",
            "--record",
            s(file),
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    // Flushed at least once a second: wait for data beyond the header, and at least 1.5 s.
    while start.elapsed() < Duration::from_millis(1500)
        || std::fs::metadata(file).map(|m| m.len()).unwrap_or(0) < 100_000
    {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "recording never grew"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    child
}

#[test]
fn sigkill_mid_flight_leaves_a_readable_file_that_recovers() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("killed.mcap");
    let mut child = start_long_flight(&file);
    child.kill().unwrap(); // SIGKILL on Unix
    child.wait().unwrap();

    let inspect = run(&["inspect", s(&file)]);
    assert_eq!(inspect.status.code(), Some(1), "{}", text(&inspect));
    let report = text(&inspect);
    assert!(report.contains("damage:"), "{report}");
    assert!(report.contains("/skyhaul/state"), "{report}");

    let recovered = dir.path().join("recovered.mcap");
    let rec = run(&["recover", s(&file), "-o", s(&recovered)]);
    assert!(rec.status.success(), "{}", text(&rec));
    let inspect = run(&["inspect", s(&recovered), "--json"]);
    assert!(inspect.status.success(), "{}", text(&inspect));
    let report: serde_json::Value = serde_json::from_slice(&inspect.stdout).unwrap();
    assert!(report["messages"].as_u64().unwrap() > 1000);
    assert!(report["damage"].is_null());
    let verify = run(&["replay", s(&recovered), "--verify"]);
    assert!(verify.status.success(), "{}", text(&verify));
}

#[test]
fn sigterm_finishes_the_recording_and_names_the_interruption() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("terminated.mcap");
    let mut child = start_long_flight(&file);
    let kill = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130));
    let inspect = run(&["inspect", s(&file), "--json"]);
    assert!(inspect.status.success(), "{}", text(&inspect));
    let report: serde_json::Value = serde_json::from_slice(&inspect.stdout).unwrap();
    let episodes = report["episodes"].as_array().unwrap();
    let last = episodes.last().unwrap();
    assert_eq!(last["summary"]["termination"], "interrupted", "{last}");
    let verify = run(&["replay", s(&file), "--verify"]);
    assert!(verify.status.success(), "{}", text(&verify));
}

#[test]
fn not_an_mcap_file_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("x.mcap");
    std::fs::write(&file, b"name = \"a scenario, not a recording\"\n").unwrap();
    for cmd in ["inspect", "replay"] {
        let out = run(&[cmd, s(&file)]);
        assert_eq!(out.status.code(), Some(2), "{cmd}: {}", text(&out));
        assert!(text(&out).contains("not an MCAP file"), "{}", text(&out));
    }
    let missing = run(&["inspect", "/nonexistent/y.mcap"]);
    assert_eq!(missing.status.code(), Some(2));
    assert!(text(&missing).contains("/nonexistent/y.mcap"));
}

/// A one-episode, one-second flight recorded into `dir`.
fn one_second_recording(dir: &Path) -> PathBuf {
    let file = dir.join("a.mcap");
    let fly = run(&[
        "fly",
        "--no-zenoh",
        "--episodes",
        "1",
        "--duration",
        "1",
        "--json",
        "--record",
        s(&file),
    ]);
    assert!(fly.status.success(), "{}", text(&fly));
    file
}

#[test]
fn recording_of_another_format_version_is_refused() {
    use skyhaul::record::{recover, Recording};
    let dir = tempfile::tempdir().unwrap();
    let mut rec = Recording::read(&one_second_recording(dir.path())).unwrap();
    let session = rec.metadata.get_mut("skyhaul.session").unwrap();
    session.insert("format_version".into(), "999".into());
    session.insert("skyhaul_version".into(), "9.9.9".into());
    let old = dir.path().join("old.mcap");
    recover(&rec, &old).unwrap();
    let out = run(&["replay", s(&old), "--verify"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out).contains("format 999") && text(&out).contains("reads format 1"),
        "{}",
        text(&out)
    );
    let out = run(&["inspect", s(&old)]);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        text(&out).contains("episodes:"),
        "inspect still reports: {}",
        text(&out)
    );
}

#[test]
fn recording_of_another_simulation_version_is_refused_by_name() {
    use skyhaul::record::{recover, Recording};
    let dir = tempfile::tempdir().unwrap();
    let mut rec = Recording::read(&one_second_recording(dir.path())).unwrap();
    assert_eq!(
        rec.simulation_version().unwrap(),
        skyhaul::sim::SIMULATION_VERSION,
        "a new recording stores the version that made it"
    );
    // A recording from before the version was stored is version 1.
    let session = rec.metadata.get_mut("skyhaul.session").unwrap();
    session.remove("simulation_version");
    let unversioned = dir.path().join("unversioned.mcap");
    recover(&rec, &unversioned).unwrap();
    assert_eq!(
        Recording::read(&unversioned)
            .unwrap()
            .simulation_version()
            .unwrap(),
        1
    );
    let session = rec.metadata.get_mut("skyhaul.session").unwrap();
    let other = skyhaul::sim::SIMULATION_VERSION + 1;
    session.insert("simulation_version".into(), other.to_string());
    let newer = dir.path().join("newer.mcap");
    recover(&rec, &newer).unwrap();
    refused_by_version_but_read(&newer, other);
}

/// `replay --verify` of `file` (made by simulation version `recorded`) is refused with both
/// versions named; reading it is not simulating it, so `inspect` still reports it.
fn refused_by_version_but_read(file: &Path, recorded: u32) {
    let out = run(&["replay", s(file), "--verify"]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    let want = format!(
        "recorded by simulation version {recorded} and this skyhaul simulates version {}",
        skyhaul::sim::SIMULATION_VERSION
    );
    assert!(text(&out).contains(&want), "{}", text(&out));
    let out = run(&["inspect", s(file)]);
    assert!(
        out.status.success() && text(&out).contains("episodes:"),
        "{}",
        text(&out)
    );
}

/// `tests/fixtures/v1-default-pid.mcap` is the golden PID recording of the default scenario as
/// simulation version 1 made it (5 ms steps, overlap-only collisions): a real old file, not an
/// edited header, is refused by name, and still reads.
#[test]
fn a_version_1_golden_recording_is_refused_naming_both_versions() {
    const { assert!(skyhaul::sim::SIMULATION_VERSION >= 2) };
    refused_by_version_but_read(&root().join("tests/fixtures/v1-default-pid.mcap"), 1);
}

#[test]
fn truncated_and_bit_flipped_files_get_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("a.mcap");
    assert!(run(&[
        "fly",
        "--no-zenoh",
        "--episodes",
        "2",
        "--duration",
        "5",
        "--json",
        "--record",
        s(&file)
    ])
    .status
    .success());
    let bytes = std::fs::read(&file).unwrap();

    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let out = run(&["inspect", s(&cut)]);
    assert_eq!(out.status.code(), Some(1));
    assert!(text(&out).contains("cut short"), "{}", text(&out));
    let out = run(&["replay", s(&cut), "--verify"]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    assert!(text(&out).contains("cut short"), "{}", text(&out));

    let mut flipped = bytes.clone();
    let at = bytes.len() / 2;
    flipped[at] ^= 0x5a;
    let bad = dir.path().join("flipped.mcap");
    std::fs::write(&bad, &flipped).unwrap();
    let out = run(&["inspect", s(&bad)]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    assert!(text(&out).contains("damage:"), "{}", text(&out));
}

#[test]
fn recorder_dropped_without_finish_still_writes_a_valid_file() {
    use skyhaul::control::modal::ModalController;
    use skyhaul::control::Mode;
    use skyhaul::episode::EpisodeRunner;
    use skyhaul::record::{Recorder, Recording, SessionInfo};
    use skyhaul::scenario::Scenario;
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("dropped.mcap");
    let s = Scenario::embedded_default();
    let info = SessionInfo {
        scenario_toml: s.to_toml_string(),
        scenario_name: s.name.clone(),
        base_seed: 1,
        episodes: 1,
        controller: "pid".into(),
        command_line: "test".into(),
    };
    {
        let mut recorder = Recorder::create(&file, &s, &info).unwrap();
        let mut runner = EpisodeRunner::new(&s, 0, 1).unwrap();
        let mut controller = ModalController::new(&s, Mode::Pid);
        recorder.episode_start(&runner, "pid").unwrap();
        for _ in 0..10 {
            let report = runner.step(&mut controller, &[]).unwrap();
            recorder.step(0, &report, &[]).unwrap();
        }
        // Dropped here, as during a panic's unwinding.
    }
    let rec = Recording::read(&file).unwrap();
    assert_eq!(rec.damage, None);
    assert_eq!(rec.messages_on("/skyhaul/state").count(), 10);
}

/// The names of the files in `dir`, sorted.
fn file_names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// `fly --record-split-s`: a new piece at the first episode boundary after the limit, each piece
/// a whole recording (replays alone); `replay` and `inspect` take the folder and check that the
/// pieces join up; `--record-keep` deletes the oldest.
#[test]
fn a_split_recording_is_pieces_that_each_replay_and_join_up() {
    let dir = tempfile::tempdir().unwrap();
    let base = dir.path().join("long.mcap");
    // Episodes of 2 s, a split after 3 s: pieces of two episodes.
    let fly = run(&[
        "fly",
        "--no-zenoh",
        "--episodes",
        "5",
        "--duration",
        "2",
        "--json",
        "--record",
        s(&base),
        "--record-split-s",
        "3",
    ]);
    assert!(fly.status.success(), "{}", text(&fly));
    assert_eq!(
        file_names(dir.path()),
        ["long-000.mcap", "long-001.mcap", "long-002.mcap"]
    );
    assert!(
        text(&fly).contains("recorded to 3 pieces"),
        "{}",
        text(&fly)
    );
    let piece = |k: usize| dir.path().join(format!("long-{k:03}.mcap"));
    let alone = run(&["replay", s(&piece(1)), "--replan"]);
    assert!(alone.status.success(), "{}", text(&alone));
    assert!(
        text(&alone).contains("2 episodes, 80 steps replayed bit for bit"),
        "{}",
        text(&alone)
    );
    let all = run(&["replay", "--verify", s(dir.path())]);
    assert!(all.status.success(), "{}", text(&all));
    assert!(
        text(&all).contains("3 pieces: 5 episodes, 200 steps replayed bit for bit"),
        "{}",
        text(&all)
    );
    let inspect = run(&["inspect", s(dir.path())]);
    assert!(inspect.status.success(), "{}", text(&inspect));
    assert!(text(&inspect).contains("piece 2 of a split recording"));
    assert!(
        text(&inspect).contains("3 pieces:") && text(&inspect).contains("5 episodes, 10.00 s"),
        "{}",
        text(&inspect)
    );

    // A missing piece in the middle is named, by replay and by inspect.
    std::fs::remove_file(piece(1)).unwrap();
    for args in [vec!["replay", "--verify"], vec!["inspect"]] {
        let out = run(&[args.as_slice(), &[s(dir.path())]].concat());
        assert!(!out.status.success(), "{}", text(&out));
        assert!(
            text(&out).contains("is piece 0") && text(&out).contains("piece 2: a piece is missing"),
            "{}",
            text(&out)
        );
    }
}

/// `--record-split-mb` splits by size; `--record-keep 2` leaves the two newest pieces, which
/// still replay and join up.
#[test]
fn a_recording_split_by_size_keeps_the_newest_pieces() {
    let dir = tempfile::tempdir().unwrap();
    let base = dir.path().join("size.mcap");
    // About 0.12 MB per 2 s episode of the default scenario: a piece per episode.
    let fly = run(&[
        "fly",
        "--no-zenoh",
        "--episodes",
        "4",
        "--duration",
        "2",
        "--json",
        "--record",
        s(&base),
        "--record-split-mb",
        "0.05",
        "--record-keep",
        "2",
    ]);
    assert!(fly.status.success(), "{}", text(&fly));
    assert_eq!(file_names(dir.path()), ["size-002.mcap", "size-003.mcap"]);
    let all = run(&["replay", "--verify", s(dir.path())]);
    assert!(all.status.success(), "{}", text(&all));
    assert!(
        text(&all).contains("2 pieces: 2 episodes, 80 steps replayed bit for bit"),
        "{}",
        text(&all)
    );
    // Bad limits are refused by name.
    for (flags, says) in [
        (vec!["--record-split-s=-1"], "--record-split-s must be"),
        (vec!["--record-keep", "2"], "--record-keep needs"),
        (
            vec!["--record-split-s", "5", "--record-keep", "0"],
            "at least 1",
        ),
    ] {
        let out = run(&[
            &["fly", "--no-zenoh", "--episodes", "1", "--duration", "1"][..],
            &flags,
        ]
        .concat());
        assert!(!out.status.success(), "{flags:?}");
        assert!(text(&out).contains(says), "{flags:?}: {}", text(&out));
    }
}
