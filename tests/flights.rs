//! Closed-loop flights of the PID team on the shipped scenarios.

mod common;

use common::shipped;
use skyhaul::control::team::TeamController;
use skyhaul::episode::{episode_seed, run_episode, EpisodeSummary};

fn fly(name: &str, episodes: u64, base_seed: u64) -> Vec<EpisodeSummary> {
    let s = shipped(name);
    let mut controller = TeamController::new(&s);
    (0..episodes)
        .map(|e| {
            run_episode(
                &s,
                &mut controller,
                e,
                episode_seed(base_seed, e),
                &mut |_| {},
            )
            .unwrap()
        })
        .collect()
}

#[test]
fn pid_team_reaches_ten_random_waypoints_in_a_row_in_wind() {
    let summaries = fly("default", 10, 1);
    for s in &summaries {
        assert!(
            s.success,
            "episode {} (seed {}) failed: {s:?}",
            s.episode, s.seed
        );
        assert!(
            s.final_payload_error_m < 0.5,
            "episode {}: final error {} m",
            s.episode,
            s.final_payload_error_m
        );
        assert!(
            s.max_swing_deg < 20.0,
            "episode {}: swing {}°",
            s.episode,
            s.max_swing_deg
        );
        assert_eq!(s.termination, "timeout");
        assert!(s.held_at_end, "episode {}: {s:?}", s.episode);
    }
    // The goals really are different places.
    let goals: std::collections::BTreeSet<_> = summaries
        .iter()
        .map(|s| format!("{:?}", s.goal_m))
        .collect();
    assert_eq!(goals.len(), 10);
}

#[test]
fn pid_flies_every_shipped_scenario() {
    for name in ["single", "single_payload", "quad"] {
        for s in fly(name, 3, 100) {
            assert!(s.success, "{name} episode {}: {s:?}", s.episode);
            assert!(s.final_payload_error_m < 0.5, "{name}: {s:?}");
        }
    }
}

/// The team flies to the goal, holds it, then (after 15 s) flies 3 m away from it.
struct HoldThenLeave {
    team: TeamController,
    steps: u64,
}

impl skyhaul::control::Controller for HoldThenLeave {
    fn name(&self) -> &'static str {
        "hold_then_leave"
    }
    fn reset(&mut self) {
        self.team.reset();
        self.steps = 0;
    }
    fn act(
        &mut self,
        state: &skyhaul::sim::state::TeamState,
        goal_m: rapier3d::glamx::Vec3,
        actions: &mut [skyhaul::control::Stick],
    ) {
        self.steps += 1;
        let away = if self.steps > 300 {
            rapier3d::glamx::Vec3::new(3.0, 0.0, 0.0)
        } else {
            rapier3d::glamx::Vec3::ZERO
        };
        self.team.act(state, goal_m + away, actions);
    }
}

#[test]
fn an_episode_that_held_the_goal_and_left_it_succeeded_but_did_not_hold_at_end() {
    let s = shipped("default");
    let mut controller = HoldThenLeave {
        team: TeamController::new(&s),
        steps: 0,
    };
    let summary = run_episode(&s, &mut controller, 0, episode_seed(1, 0), &mut |_| {}).unwrap();
    assert!(summary.success, "{summary:?}");
    assert!(!summary.held_at_end, "{summary:?}");
    assert!(summary.final_payload_error_m > 2.0, "{summary:?}");
}

#[test]
fn stop_on_success_ends_early_with_success() {
    let mut s = shipped("single");
    s.episode.stop_on_success = true;
    let mut controller = TeamController::new(&s);
    let summary = run_episode(&s, &mut controller, 0, 3, &mut |_| {}).unwrap();
    assert!(summary.success);
    assert!(summary.held_at_end);
    assert_eq!(summary.termination, "success");
    assert!(summary.sim_time_s < s.episode.duration_s as f64);
}

#[test]
fn waypoint_lists_are_flown_in_turn() {
    let mut s = shipped("single");
    s.goal.box_min_m = None;
    s.goal.box_max_m = None;
    s.goal.waypoints_m = vec![[1.0, 1.0, 2.0], [-2.0, 0.0, 3.0]];
    assert_eq!(
        skyhaul::episode::episode_goal(&s, 0, 7).to_array(),
        [1.0, 1.0, 2.0]
    );
    assert_eq!(
        skyhaul::episode::episode_goal(&s, 1, 7).to_array(),
        [-2.0, 0.0, 3.0]
    );
    assert_eq!(
        skyhaul::episode::episode_goal(&s, 2, 7).to_array(),
        [1.0, 1.0, 2.0]
    );
}

/// The disturbance fixtures of issue 11 (`tests/fixtures/`): valid scenarios the default model
/// fits, which the PID team holds (the MPC's figures on them are in docs/experiments.md).
#[test]
fn the_pid_team_holds_the_disturbance_fixtures() {
    let model = skyhaul::pets::model::Ensemble::load(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/models/default.safetensors"),
    )
    .unwrap();
    for name in ["windy", "heavy"] {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures")
            .join(format!("{name}.toml"));
        let s = skyhaul::scenario::Scenario::from_file(&path).unwrap_or_else(|e| panic!("{e}"));
        model.check_fits(&s).unwrap();
        let mut controller = TeamController::new(&s);
        for e in 0..3 {
            let summary =
                run_episode(&s, &mut controller, e, episode_seed(9001, e), &mut |_| {}).unwrap();
            assert!(summary.held_at_end, "{name}: {summary:?}");
        }
    }
}

/// `assets/operator_flight.toml` is the keyboard pilot's flight (regenerate it with
/// `SKYHAUL_UPDATE_ASSETS=1 cargo test --test flights the_operator_flight_asset`), it stays in
/// the world for its 2 simulated minutes, and the script alone flies exactly the pilot's flight.
#[test]
fn the_operator_flight_asset_is_the_keyboard_pilots_flight() {
    use skyhaul::control::modal::ModalController;
    use skyhaul::control::pilot::*;
    use skyhaul::control::script::InputScript;
    use skyhaul::control::{Controller, Mode};
    use skyhaul::episode::EpisodeRunner;
    let mut s = skyhaul::scenario::Scenario::default();
    s.episode.duration_s = OPERATOR_FLIGHT_EPISODE_S;
    let mut pilot = KeyboardPilot::new(&s, OPERATOR_FLIGHT_SEED);
    let flown: Vec<EpisodeSummary> = (0..OPERATOR_FLIGHT_EPISODES)
        .map(|e| {
            let seed = episode_seed(OPERATOR_FLIGHT_SEED, e);
            run_episode(&s, &mut pilot, e, seed, &mut |_| {}).unwrap()
        })
        .collect();
    let text = pilot
        .script()
        .to_toml_string(OPERATOR_FLIGHT_COMMENT)
        .unwrap();
    let asset_path = common::root().join("assets/operator_flight.toml");
    if std::env::var_os("SKYHAUL_UPDATE_ASSETS").is_some() {
        std::fs::write(&asset_path, &text).unwrap();
    }
    let asset = std::fs::read_to_string(&asset_path)
        .unwrap()
        .replace("\r\n", "\n");
    assert!(
        text == asset,
        "assets/operator_flight.toml is not the pilot's flight: regenerate it"
    );
    for f in &flown {
        assert_eq!(f.termination, "timeout", "episode {}: {f:?}", f.episode);
    }
    assert_eq!(
        flown.len() as f32 * OPERATOR_FLIGHT_EPISODE_S,
        120.0,
        "2 simulated minutes"
    );
    // The script flies the same flight through the ordinary teleop controller.
    let script =
        InputScript::from_file(&common::root().join("assets/operator_flight.toml")).unwrap();
    assert!(script.input.len() > 100, "a real flight, not a few inputs");
    let mut teleop = ModalController::new(&s, Mode::Teleop);
    for f in &flown {
        let mut runner = EpisodeRunner::new(&s, f.episode, f.seed).unwrap();
        teleop.reset();
        while !runner.is_done() {
            let inputs = script.at(f.episode, runner.steps());
            runner.step(&mut teleop, &inputs).unwrap();
        }
        let again = runner.summary();
        assert_eq!(again.return_.to_bits(), f.return_.to_bits());
        assert_eq!(
            again.final_payload_error_m.to_bits(),
            f.final_payload_error_m.to_bits()
        );
    }
}
