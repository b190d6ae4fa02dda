//! The real terminal UI in tmux: start `skyhaul`, take the sticks, fly forward, quit, and check
//! that the mode changed, the leader moved and the recording is finished. Skipped (with a
//! message) where tmux is missing; `.ci/run` installs it.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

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
                start.elapsed() < Duration::from_secs(10),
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

#[test]
fn teleop_in_tmux_changes_mode_moves_the_leader_and_finishes_the_recording() {
    if Command::new("tmux").arg("-V").output().is_err() {
        eprintln!("SKIPPED: tmux is not installed (.ci/run installs it)");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let tmux = Tmux {
        socket: format!("skyhaul-test-{}", std::process::id()),
        session: "ui".into(),
    };
    let bin = env!("CARGO_BIN_EXE_skyhaul");
    let ok = tmux
        .cmd()
        .args([
            "new-session",
            "-d",
            "-s",
            &tmux.session,
            "-x",
            "100",
            "-y",
            "30",
            "-c",
        ])
        .arg(dir.path())
        .arg(bin)
        .status()
        .unwrap();
    assert!(ok.success());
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
    let recordings: Vec<_> = std::fs::read_dir(dir.path().join("recordings"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(recordings.len(), 1);
    let file: &Path = &recordings[0];
    let out = Command::new(bin)
        .args(["inspect", "--json"])
        .arg(file)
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
    let verify = Command::new(bin)
        .args(["replay", "--replan"])
        .arg(file)
        .output()
        .unwrap();
    assert!(
        verify.status.success(),
        "{}",
        String::from_utf8_lossy(&verify.stderr)
    );
}

#[test]
fn attach_tui_shows_a_remote_session_read_only() {
    if Command::new("tmux").arg("-V").output().is_err() {
        eprintln!("SKIPPED: tmux is not installed (.ci/run installs it)");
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
    let tmux = Tmux {
        socket: format!("skyhaul-attach-{}", std::process::id()),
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
            "100",
            "-y",
            "30",
        ])
        .arg(format!(
            "{bin} attach --tui --session watched --connect {endpoint} --wait 20"
        ))
        .status()
        .unwrap();
    assert!(ok.success());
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
