//! A drone fails: the failure happens where and when the scenario says, the controllers see it
//! from their observations alone, the team re-forms and flies on, and a recording with a
//! failure replays bit for bit, the controllers included.

mod common;
use common::{run, text};
use skyhaul::control::modal::ModalController;
use skyhaul::control::Mode;
use skyhaul::episode::{run_episode, EpisodeRunner};
use skyhaul::scenario::Scenario;

/// The embedded default with one failure of `kind` on `drone` at `at_s`.
fn with_fault(base: Scenario, kind: &str, drone: usize, at_s: f32) -> Scenario {
    let extra = if kind == "sensor" {
        ", duration_s = 1.0"
    } else {
        ""
    };
    base.with_overrides(&[format!(
        "faults=[{{kind=\"{kind}\", drone={drone}, at_s={at_s}{extra}}}]"
    )])
    .unwrap()
}

fn fly(s: &Scenario, seed: u64) -> skyhaul::episode::EpisodeSummary {
    let mut c = ModalController::new(s, Mode::Pid);
    run_episode(s, &mut c, 0, seed, &mut |_| {}).unwrap()
}

#[test]
fn each_failure_is_detected_and_the_team_carries_on() {
    let mut base = Scenario::default();
    base.episode.duration_s = 14.0;
    for (kind, drone) in [("rotor", 0), ("power", 1), ("cable", 2), ("sensor", 0)] {
        let s = with_fault(base.clone(), kind, drone, 4.0);
        let summary = fly(&s, 9001);
        let f = &summary.faults;
        assert_eq!(f.len(), 1, "{kind}: {summary:?}");
        assert_eq!((f[0].fault.drone, f[0].fault.kind.name()), (drone, kind));
        assert!(
            (f[0].fault.at_s - 4.0).abs() < 0.01,
            "{kind}: at {}",
            f[0].fault.at_s
        );
        let after = f[0]
            .detected_after_s
            .unwrap_or_else(|| panic!("{kind} not detected"));
        assert!(
            after > 0.0 && after < 1.0,
            "{kind}: detected after {after} s"
        );
        assert_eq!(summary.detected_after_s, Some(after));
        assert!(summary.false_detections.is_empty(), "{kind}: {summary:?}");
        assert!(!summary.payload_touched_ground, "{kind}");
        assert!(summary.held_at_end, "{kind}: {summary:?}");
    }
}

#[test]
fn whether_a_failed_drone_lets_go_is_the_controllers_choice() {
    // By default a drone without power lets go of its cable; with
    // `failover.release_failed_drone = false` it hangs on and the team carries it too.
    let mut base = Scenario::default();
    base.episode.duration_s = 8.0;
    let s = with_fault(base, "power", 1, 3.0);
    let hanging = s
        .with_overrides(&["failover.release_failed_drone=false".into()])
        .unwrap();
    for (s, attached) in [(&s, false), (&hanging, true)] {
        let mut runner = EpisodeRunner::new(s, 0, 9001).unwrap();
        let mut c = ModalController::new(s, Mode::Pid);
        let mut released = Vec::new();
        while !runner.is_done() {
            released.extend(runner.step(&mut c, &[]).unwrap().releases);
        }
        assert_eq!(runner.sim().is_attached(1), attached);
        assert_eq!(released, if attached { vec![] } else { vec![1] });
        assert!(runner.sim().is_lost(1));
    }
}

#[test]
fn the_check_raises_no_false_alarm_in_a_whole_flight() {
    // A failure scheduled for the very end keeps the check judging through the whole flight:
    // nothing may be declared before it.
    for name in ["default", "quad"] {
        let s = common::shipped(name);
        let end = s.episode.duration_s - 0.1;
        let s = with_fault(s, "sensor", 0, end);
        for seed in [9001, 9002, 9003] {
            let summary = fly(&s, seed);
            assert!(
                summary.false_detections.is_empty(),
                "{name} {seed}: {summary:?}"
            );
            assert!(summary.held_at_end, "{name} {seed}: {summary:?}");
        }
    }
}

#[test]
fn without_failures_the_check_changes_nothing() {
    // A scenario without `[[faults]]` flies bit for bit as the PID team alone.
    let s = Scenario::default();
    let mut modal = ModalController::new(&s, Mode::Pid);
    let mut team = skyhaul::control::team::TeamController::new(&s);
    let a = run_episode(&s, &mut modal, 0, 9001, &mut |_| {}).unwrap();
    let b = run_episode(&s, &mut team, 0, 9001, &mut |_| {}).unwrap();
    assert_eq!(
        a.final_payload_error_m.to_bits(),
        b.final_payload_error_m.to_bits()
    );
    assert_eq!(a.return_.to_bits(), b.return_.to_bits());
}

#[test]
fn the_fault_is_drawn_from_the_seed_and_the_same_every_time() {
    let s = Scenario::default()
        .with_overrides(&["faults=[{kind=\"any\", window_s=[5.0, 15.0]}]".into()])
        .unwrap();
    let a = EpisodeRunner::new(&s, 0, 42).unwrap();
    let b = EpisodeRunner::new(&s, 0, 42).unwrap();
    let c = EpisodeRunner::new(&s, 0, 43).unwrap();
    assert_eq!(a.sim().pending_faults(), b.sim().pending_faults());
    assert_ne!(a.sim().pending_faults(), c.sim().pending_faults());
    let f = a.sim().pending_faults()[0];
    assert!((5.0..=15.0).contains(&f.at_s) && f.drone < 3);
}

#[test]
fn a_recording_with_a_failure_replays_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("fault.mcap");
    // The leader loses a rotor: detection, release, a new leader, the team re-formed.
    let o = run(&[
        "fly", "--no-zenoh", "--json", "--episodes", "2", "--seed", "9001", "--duration", "8",
        "--record", rec.to_str().unwrap(), "--set",
        "faults=[{kind=\"rotor\", drone=0, at_s=3.0}, {kind=\"sensor\", drone=2, at_s=5.0, duration_s=0.5}]",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let line: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&o.stdout).lines().next().unwrap()).unwrap();
    assert_eq!(line["faults"].as_array().unwrap().len(), 2, "{line}");
    assert!(line["detected_after_s"].as_f64().unwrap() < 1.0, "{line}");
    assert_eq!(line["held_at_end"], true, "{line}");
    for flag in ["--verify", "--replan"] {
        let r = run(&["replay", rec.to_str().unwrap(), flag]);
        assert!(r.status.success(), "{flag}: {}", text(&r));
        assert!(text(&r).contains("bit for bit"), "{}", text(&r));
    }
    // The failure, the detection, the release and the new team are events of the recording.
    let recording = skyhaul::record::Recording::read(&rec).unwrap();
    let events: Vec<skyhaul::record::messages::EpisodeEventMsg> = recording
        .decode(skyhaul::record::schema::EPISODE.name)
        .unwrap();
    let kinds: Vec<&str> = events
        .iter()
        .filter(|e| e.episode == 0)
        .map(|e| e.event.as_str())
        .collect();
    for want in ["start", "fault", "detected", "released", "reformed", "end"] {
        assert!(kinds.contains(&want), "{want} missing: {kinds:?}");
    }
    let reformed = events.iter().find(|e| e.event == "reformed").unwrap();
    let team = &reformed.team.as_ref().unwrap().detail;
    assert_ne!(team["leader"], 0, "the leader role moved: {team}");
    assert_eq!(team["carrying"].as_array().unwrap().len(), 2, "{team}");
    // Without re-running the controllers, the replay takes their recorded decisions: the same
    // summaries (detection times, the re-formed team's metrics) as the flight.
    let outcome = skyhaul::session::replay(&recording, "fault.mcap", false).unwrap();
    let ends: Vec<_> = events.iter().filter_map(|e| e.summary.clone()).collect();
    assert_eq!(outcome.summaries.len(), ends.len());
    for (replayed, flown) in outcome.summaries.iter().zip(&ends) {
        assert_eq!(replayed.faults, flown.faults);
        assert_eq!(
            replayed.mean_formation_error_m,
            flown.mean_formation_error_m
        );
        assert_eq!(replayed.max_swing_deg, flown.max_swing_deg);
        assert_eq!(replayed.held_at_end, flown.held_at_end);
    }
    // The recording's actions carry the release.
    let actions: Vec<skyhaul::record::messages::ActionMsg> = recording
        .decode(skyhaul::record::schema::ACTION.name)
        .unwrap();
    assert!(
        actions.iter().any(|a| a.releases == [0]),
        "the release is recorded"
    );
}

#[test]
fn the_mpc_hands_over_to_the_re_formed_team_and_replans_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("mpc-fault.mcap");
    let o = run(&[
        "fly",
        "--no-zenoh",
        "--json",
        "--controller",
        "mpc",
        "--episodes",
        "1",
        "--seed",
        "9001",
        "--duration",
        "6",
        "--record",
        rec.to_str().unwrap(),
        "--set",
        "faults=[{kind=\"power\", drone=1, at_s=2.0}]",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let line: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&o.stdout).trim()).unwrap();
    assert_eq!(line["controller"], "pid", "{line}");
    assert_eq!(line["held_at_end"], true, "{line}");
    let r = run(&["replay", rec.to_str().unwrap(), "--replan"]);
    assert!(r.status.success(), "{}", text(&r));
}

#[test]
fn shares_of_the_payload_are_computed_for_any_team() {
    use skyhaul::control::team::payload_shares_kg;
    for name in ["default", "quad"] {
        let s = common::shipped(name);
        let n = s.team.drones;
        let all = payload_shares_kg(&s, &vec![true; n]);
        // The force balance of the hover cables (the payload's anchors are not quite
        // symmetric about its centre): near an equal share, summing to the payload.
        let equal = s.payload.mass_kg / n as f32;
        assert!(
            all.iter().all(|x| (x - equal).abs() < 0.15 * equal),
            "{name}: {all:?}"
        );
        assert!((all.iter().sum::<f32>() - s.payload.mass_kg).abs() < 1e-4);
        for lost in 0..n {
            let carrying: Vec<bool> = (0..n).map(|i| i != lost).collect();
            let shares = payload_shares_kg(&s, &carrying);
            assert_eq!(shares[lost], 0.0);
            let total: f32 = shares.iter().sum();
            assert!(
                (total - s.payload.mass_kg).abs() < 1e-4,
                "{name}: {shares:?}"
            );
            if n == 3 {
                // Two left: they share it.
                assert!(
                    shares
                        .iter()
                        .enumerate()
                        .all(|(i, x)| i == lost || *x > 0.2),
                    "{shares:?}"
                );
            } else {
                // Three corners of a square: the lever rule, the corner opposite carries nothing.
                let opposite = (lost + 2) % 4;
                assert!(
                    shares[opposite] < 0.05 && shares.iter().filter(|x| **x > 0.8).count() == 2,
                    "{name} lost {lost}: {shares:?}"
                );
            }
        }
    }
}
