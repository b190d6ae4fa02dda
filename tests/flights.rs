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

#[test]
fn stop_on_success_ends_early_with_success() {
    let mut s = shipped("single");
    s.episode.stop_on_success = true;
    let mut controller = TeamController::new(&s);
    let summary = run_episode(&s, &mut controller, 0, 3, &mut |_| {}).unwrap();
    assert!(summary.success);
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
