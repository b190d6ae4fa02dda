//! The real terminal UI in tmux: start `skyhaul`, take the sticks, fly forward, quit, and check
//! that the mode changed, the leader moved and the recording is finished. Skipped (with a
//! message) where tmux is missing outside CI; under `CI=true` a missing tmux fails them.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

/// Whether tmux runs here. Outside CI a missing tmux skips the test, saying so; under `CI=true`
/// it fails it, because CI must run the real terminal (`.ci/run` installs tmux).
fn tmux_available() -> bool {
    if Command::new("tmux").arg("-V").output().is_ok() {
        return true;
    }
    assert!(
        std::env::var("CI").map_or(true, |v| v != "true"),
        "tmux is not installed, and CI=true: the terminal UI test must run in CI"
    );
    eprintln!("SKIPPED: tmux is not installed (.ci/run installs it)");
    false
}

struct Tmux {
    socket: String,
    session: String,
}

impl Tmux {
    fn cmd(&self) -> Command {
        let mut c = Command::new("tmux");
        c.args(["-L", &self.socket]);
        c
    }

    fn send(&self, keys: &str) {
        assert!(self
            .cmd()
            .args(["send-keys", "-t", &self.session, keys])
            .status()
            .unwrap()
            .success());
    }

    fn screen(&self) -> String {
        let out = self
            .cmd()
            .args(["capture-pane", "-p", "-t", &self.session])
            .output()
            .unwrap();
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    fn alive(&self) -> bool {
        self.cmd()
            .args(["has-session", "-t", &self.session])
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false)
    }

    /// Waits until the program in the session has exited (the session closes with it).
    fn wait_gone(&self, what: &str) {
        let start = Instant::now();
        while self.alive() {
            assert!(
                start.elapsed() < Duration::from_secs(30),
                "{what} did not quit:\n{}",
                self.screen()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    fn wait_for(&self, what: &str, timeout: Duration) -> String {
        let start = Instant::now();
        loop {
            let screen = self.screen();
            if screen.contains(what) {
                return screen;
            }
            assert!(
                start.elapsed() < timeout,
                "`{what}` never appeared; screen:\n{screen}"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = self.cmd().arg("kill-server").output();
    }
}

/// The leader's position from the status line `leader (x, y, z) m`.
fn leader_position(screen: &str) -> [f32; 3] {
    let start = screen.find("leader (").expect("status line") + "leader (".len();
    let end = start + screen[start..].find(')').unwrap();
    let v: Vec<f32> = screen[start..end]
        .split(',')
        .map(|x| x.trim().parse().unwrap())
        .collect();
    [v[0], v[1], v[2]]
}

/// Starts the dashboard (`skyhaul` with `args`) in a detached 100×30 tmux session in `dir`, on
/// a tmux server of its own (`label` keeps the tests of this process apart).
fn start_dashboard(label: &str, dir: &Path, args: &[&str]) -> Tmux {
    start_dashboard_sized(label, dir, args, (100, 30))
}

/// [`start_dashboard`] in a terminal of `(columns, rows)`.
fn start_dashboard_sized(label: &str, dir: &Path, args: &[&str], size: (u16, u16)) -> Tmux {
    let tmux = Tmux {
        socket: format!("skyhaul-{label}-{}", std::process::id()),
        session: "ui".into(),
    };
    let ok = tmux
        .cmd()
        .args([
            "new-session",
            "-d",
            "-s",
            &tmux.session,
            "-x",
            &size.0.to_string(),
            "-y",
            &size.1.to_string(),
            "-c",
        ])
        .arg(dir)
        .arg(env!("CARGO_BIN_EXE_skyhaul"))
        .args(args)
        .status()
        .unwrap();
    assert!(ok.success());
    tmux
}

/// The only recording in `dir/recordings`, after checking it replays with the controllers
/// re-run bit for bit.
fn the_recording_replans(dir: &Path) -> std::path::PathBuf {
    let recordings: Vec<_> = std::fs::read_dir(dir.join("recordings"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    assert_eq!(recordings.len(), 1);
    let verify = Command::new(env!("CARGO_BIN_EXE_skyhaul"))
        .args(["replay", "--replan"])
        .arg(&recordings[0])
        .output()
        .unwrap();
    assert!(
        verify.status.success(),
        "{}{}",
        String::from_utf8_lossy(&verify.stdout),
        String::from_utf8_lossy(&verify.stderr)
    );
    recordings[0].clone()
}

#[test]
fn teleop_in_tmux_changes_mode_moves_the_leader_and_finishes_the_recording() {
    if !tmux_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let bin = env!("CARGO_BIN_EXE_skyhaul");
    let tmux = start_dashboard("teleop", dir.path(), &[]);
    tmux.wait_for("mode PID", Duration::from_secs(20));

    tmux.send("t");
    tmux.wait_for("mode TELEOP", Duration::from_secs(5));
    tmux.send("Space");
    std::thread::sleep(Duration::from_millis(1500));
    let before = leader_position(&tmux.screen());
    for _ in 0..50 {
        tmux.send("w");
        std::thread::sleep(Duration::from_millis(40));
    }
    std::thread::sleep(Duration::from_millis(300));
    let screen = tmux.screen();
    let after = leader_position(&screen);
    assert!(
        after[0] - before[0] > 0.3,
        "leader did not fly forward: {before:?} -> {after:?}\n{screen}"
    );
    assert!(screen.contains("TELEOP"));

    tmux.send("q");
    tmux.wait_gone("skyhaul");
    let file = the_recording_replans(dir.path());
    let out = Command::new(bin)
        .args(["inspect", "--json"])
        .arg(&file)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let inputs = report["channels"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["topic"] == "/skyhaul/operator_input")
        .unwrap();
    assert!(inputs["messages"].as_u64().unwrap() >= 3, "{inputs}");
    assert_eq!(
        report["episodes"][0]["summary"]["termination"],
        "interrupted"
    );
}

/// The dashboard flies MPC with the shipped model: `m` switches to it, the planner's time shows
/// in the status line, and the recording (which carries the model) replays with the planner
/// re-run bit for bit.
#[test]
fn mpc_mode_in_tmux_flies_the_shipped_model_and_replans() {
    if !tmux_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let tmux = start_dashboard("mpc", dir.path(), &["tui", "--no-zenoh", "--seed", "5"]);
    tmux.wait_for("mode PID", Duration::from_secs(20));
    tmux.send("m");
    tmux.wait_for("mode MPC", Duration::from_secs(10));
    std::thread::sleep(Duration::from_millis(2000));
    let screen = tmux.screen();
    assert!(screen.contains("mode MPC"), "{screen}");
    assert!(!screen.contains("plan 0.00 ms"), "{screen}");
    tmux.send("q");
    tmux.wait_gone("skyhaul");
    the_recording_replans(dir.path());
}

#[test]
fn attach_tui_shows_a_remote_session_read_only() {
    if !tmux_available() {
        return;
    }
    let bin = env!("CARGO_BIN_EXE_skyhaul");
    let endpoint = format!(
        "tcp/127.0.0.1:{}",
        30000 + (std::process::id() % 2000) as u16 * 10
    );
    let mut fly = Command::new(bin)
        .args([
            "fly",
            "--no-record",
            "--realtime",
            "1",
            "--duration",
            "20",
            "--session-id",
            "watched",
            "--zenoh-listen",
            &endpoint,
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let tmux = start_dashboard(
        "attach",
        dir.path(),
        &[
            "attach",
            "--tui",
            "--session",
            "watched",
            "--connect",
            &endpoint,
            "--wait",
            "20",
        ],
    );
    let screen = tmux.wait_for("mode PID", Duration::from_secs(25));
    let before = leader_position(&screen);
    std::thread::sleep(Duration::from_millis(2500));
    let after = leader_position(&tmux.screen());
    assert_ne!(before, after, "the remote leader never moved on screen");
    assert!(tmux.screen().contains("skyhaul/watched"));
    tmux.send("q");
    tmux.wait_gone("attach");
    let _ = fly.kill();
    let _ = fly.wait();
}

/// Learning from the keyboard, end to end, at 80×24: the dashboard flies teleop from the
/// scripted operator, `l` learns a (tiny) model from what it flew, `m` flies it (the swing
/// planner, at tiny sizes), the status shows the settle time of each mode's whole episodes,
/// `q` quits; the model is saved beside the recording, and the recording replays with
/// `--replan`, the switch included.
#[test]
fn the_dashboard_learns_from_a_scripted_teleop_flight_and_flies_it_in_tmux() {
    if !tmux_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/operator_flight.toml");
    let tmux = start_dashboard_sized(
        "learn",
        dir.path(),
        &[
            "--controller",
            "teleop",
            "--script",
            script,
            "--set",
            "episode.duration_s=7",
            "--no-zenoh",
            "--epochs",
            "3",
            "--ensemble",
            "2",
            "--layers",
            "1",
            "--units",
            "16",
            "--sequences",
            "8",
            "--horizon",
            "4",
            "--particles",
            "1",
            "--cem-iterations",
            "1",
            "--cem-elites",
            "2",
        ],
        (80, 24),
    );
    tmux.wait_for("mode TELEOP", Duration::from_secs(20));
    // 100 transitions are needed: 5 s at real time. Until then `l` says so.
    let start = Instant::now();
    loop {
        std::thread::sleep(Duration::from_millis(1000));
        tmux.send("l");
        std::thread::sleep(Duration::from_millis(300));
        let screen = tmux.screen();
        // (Tiny models train in a blink: the screen may already show it done.)
        if screen.contains("model-1") {
            break;
        }
        assert!(
            screen.contains("fly a little more first"),
            "`l` did nothing:\n{screen}"
        );
        assert!(start.elapsed() < Duration::from_secs(30), "{screen}");
    }
    let screen = tmux.wait_for("model-1 flies MPC", Duration::from_secs(60));
    assert!(screen.contains("saved to recordings/"), "{screen}");
    // The first 7 s episode was teleop from start to end: its settle time is on screen.
    tmux.wait_for("settle TELEOP", Duration::from_secs(20));
    tmux.send("m");
    tmux.wait_for("mode MPC", Duration::from_secs(5));
    // The episode `m` came in the middle of counts for neither; the next is model-1's.
    let screen = tmux.wait_for("MPC model-1", Duration::from_secs(60));
    assert!(screen.contains("settle TELEOP"), "{screen}");
    tmux.send("q");
    tmux.wait_gone("skyhaul");
    // The dashboard splits its recording (piece `NAME-000.mcap`); the model is named after the
    // recording, `NAME.model-1.safetensors`, whichever piece was open when it was learned.
    let file = the_recording_replans(dir.path());
    let name = file.file_stem().unwrap().to_string_lossy().into_owned();
    let base = name
        .strip_suffix("-000")
        .expect("the dashboard's first piece");
    let model = file.with_file_name(format!("{base}.model-1.safetensors"));
    assert!(model.exists(), "{} is missing", model.display());
}

/// A terminal that goes away (tmux killed, an SSH connection dropped) ends the dashboard within
/// seconds and leaves a finished recording (crossterm's poll would spin forever otherwise:
/// `src/tui/hangup.rs`).
#[test]
fn a_dashboard_whose_terminal_dies_finishes_its_recording_and_exits() {
    if !tmux_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let tmux = start_dashboard("hangup", dir.path(), &["--no-zenoh"]);
    tmux.wait_for("mode PID", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(500));
    let out = tmux
        .cmd()
        .args(["display", "-p", "-t", &tmux.session, "#{pane_pid}"])
        .output()
        .unwrap();
    let pid: u32 = String::from_utf8_lossy(&out.stdout).trim().parse().unwrap();
    let _ = tmux.cmd().arg("kill-server").output();
    let start = Instant::now();
    while Path::new(&format!("/proc/{pid}")).exists() {
        if let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) {
            if stat.split_whitespace().nth(2) == Some("Z") {
                break; // exited, not yet reaped
            }
        }
        assert!(
            start.elapsed() < Duration::from_secs(15),
            "the dashboard outlived its terminal"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let file = the_recording_replans(dir.path());
    let out = Command::new(env!("CARGO_BIN_EXE_skyhaul"))
        .args(["inspect", "--json"])
        .arg(&file)
        .output()
        .unwrap();
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(report["damage"].is_null(), "{report}");
}
