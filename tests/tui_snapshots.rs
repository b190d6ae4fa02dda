//! The dashboard rendered into ratatui's TestBackend, compared with reviewed snapshots (insta):
//! flying, paused in teleop, too small, larger, and replaying a golden recording.

use ratatui::backend::TestBackend;
use ratatui::Terminal;
use skyhaul::control::modal::ModalController;
use skyhaul::control::{Mode, OperatorInput};
use skyhaul::episode::EpisodeRunner;
use skyhaul::scenario::Scenario;
use skyhaul::tui::draw::{draw, LIVE_KEYS, REPLAY_KEYS};
use skyhaul::tui::Dashboard;

/// A dashboard after `steps` control steps of the default scenario, fed as the live loop does.
fn flown(steps: u64, mode: Mode, inputs: &[(u64, OperatorInput)]) -> Dashboard {
    let s = Scenario::embedded_default();
    let mut runner = EpisodeRunner::new(&s, 0, 1).unwrap();
    let mut controller = ModalController::new(&s, mode);
    let mut d = Dashboard::new(&s, runner.sim().true_state(), runner.goal_m());
    d.start_episode(
        0,
        1,
        runner.sim().true_state(),
        runner.goal_m(),
        runner.sim().cable_geometry(),
    );
    for step in 0..steps {
        let now: Vec<OperatorInput> = inputs
            .iter()
            .filter(|(k, _)| *k == step)
            .map(|(_, i)| i.clone())
            .collect();
        let report = runner.step(&mut controller, &now).unwrap();
        d.push_report(&report, runner.sim().cable_geometry());
    }
    d.mode = skyhaul::control::Controller::name(&controller).to_uppercase();
    d.recording = "recordings/20261212T000000Z-default-1.mcap".into();
    d.realtime_factor = 1.0;
    d.planning_ms = 0.08;
    d
}

fn render(d: &Dashboard, keys: &str, width: u16, height: u16) -> String {
    let mut terminal = Terminal::new(TestBackend::new(width, height)).unwrap();
    terminal.draw(|f| draw(f, d, keys)).unwrap();
    terminal.backend().to_string()
}

#[test]
fn flying_pid_at_80x24() {
    let mut d = flown(120, Mode::Pid, &[]);
    // This session's whole episodes per mode, at their longest: every field fits 80 columns.
    for (label, settle_s) in [
        ("TELEOP", 14.2),
        ("PID", 9.0),
        ("PID", 9.1),
        ("MPC model-12", 5.0),
        ("MPC model-12", 4.8),
    ] {
        d.settles.record(label, settle_s);
    }
    d.mpc_label = Some("MPC model-12".into());
    insta::assert_snapshot!(render(&d, LIVE_KEYS, 80, 24));
}

#[test]
fn flying_pid_at_120x40() {
    let d = flown(200, Mode::Pid, &[]);
    insta::assert_snapshot!(render(&d, LIVE_KEYS, 120, 40));
}

#[test]
fn paused_in_teleop() {
    let sticks = OperatorInput::Sticks {
        roll: 0.0,
        pitch: 0.35,
        yaw_rate: 0.0,
        climb: 0.0,
    };
    let mut d = flown(60, Mode::Teleop, &[(5, sticks)]);
    d.paused = true;
    d.teleop_axes = [0.0, 0.35, 0.0, 0.0];
    d.message = "took the sticks: TELEOP".into();
    insta::assert_snapshot!(render(&d, LIVE_KEYS, 80, 24));
}

#[test]
fn too_small_terminal_says_so() {
    let d = flown(1, Mode::Pid, &[]);
    let screen = render(&d, LIVE_KEYS, 60, 15);
    assert!(screen.contains("terminal too small: 60×15"));
    insta::assert_snapshot!(screen);
}

#[test]
fn replaying_a_golden_recording() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("recordings/golden/default-pid.mcap");
    let rec = skyhaul::record::Recording::read(&path).unwrap();
    let player = skyhaul::tui::replay::Player::new(&rec, "default-pid.mcap").unwrap();
    assert_eq!(player.frames.len(), 160);
    let mut d = player.dashboard_at(99);
    d.speed = "1×".into();
    d.realtime_factor = 1.0;
    let screen = render(&d, REPLAY_KEYS, 80, 24);
    assert!(screen.contains("REPLAY") && screen.contains("step 100/160"));
    insta::assert_snapshot!(screen);
}

#[test]
fn a_failed_drone_is_drawn_red_and_named_on_the_status_line() {
    let fail = OperatorInput::Fault {
        drone: 1,
        fault: "power".into(),
    };
    let d = flown(40, Mode::Pid, &[(10, fail)]);
    assert!(d.failed[1] && !d.failed[0], "{:?}", d.failed);
    let screen = render(&d, LIVE_KEYS, 120, 40);
    assert!(screen.contains("1✗"), "{screen}");
    assert!(screen.contains("drone 1 failed (power)"), "{screen}");
    assert!(screen.contains("detected drone 1"), "{screen}");
    let mut terminal = Terminal::new(TestBackend::new(120, 40)).unwrap();
    terminal.draw(|f| draw(f, &d, LIVE_KEYS)).unwrap();
    let buffer = terminal.backend().buffer();
    let red = buffer
        .content()
        .iter()
        .any(|c| c.symbol() == "✗" && c.fg == ratatui::style::Color::Red);
    assert!(red, "the failed drone's mark is red");
}
