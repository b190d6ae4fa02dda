//! The MPC end to end with a tiny model (CI sizes): collect PID data, train, fly MPC with the
//! recording holding the model, and replay it with the planner re-run bit for bit.

mod common;
use common::{last_json_line, run, text};
use std::process::Output;

/// `fly` MPC with the tiny model at tiny planner sizes (12 sequences, 3 particles, horizon 4,
/// 3 elites), recorded to `file`, with `extra` flags.
fn fly_tiny_mpc(model: &str, file: &str, extra: &[&str]) -> Output {
    let mut args = vec![
        "fly",
        "--no-zenoh",
        "--controller",
        "mpc",
        "--model",
        model,
        "--sequences",
        "12",
        "--particles",
        "3",
        "--horizon",
        "4",
        "--cem-elites",
        "3",
        "--json",
        "--record",
        file,
    ];
    args.extend_from_slice(extra);
    run(&args)
}

/// Collects a little PID data into `data` and trains a tiny ensemble on it into `model`.
fn tiny_model(data: &str, model: &str) {
    let collect = run(&[
        "collect",
        "--episodes",
        "2",
        "--duration",
        "5",
        "--action-noise",
        "0.1",
        "-o",
        data,
    ]);
    assert!(collect.status.success(), "{}", text(&collect));
    let train = run(&[
        "train",
        "--data",
        data,
        "--ensemble",
        "2",
        "--layers",
        "2",
        "--units",
        "16",
        "--epochs",
        "3",
        "-o",
        model,
    ]);
    assert!(train.status.success(), "{}", text(&train));
}

#[test]
fn mpc_flight_records_its_model_and_replans_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let p = |f: &str| dir.path().join(f).to_str().unwrap().to_string();
    tiny_model(&p("d.safetensors"), &p("m.safetensors"));
    // The residual preset plans corrections of the PID law (whose integrators and reference
    // replay must rebuild); the third flight also scores against a moving reference with
    // integral action, the fourth plans the leader's stick itself, the fifth is the swing
    // planner spelled out in flags over the residual preset, the sixth the default (the swing
    // preset, with the disturbance observer whose estimate replay must rebuild step by step and
    // the lean limit), the last the thesis's random shooting on the stick.
    let cases: [(&str, &[&str]); 7] = [
        ("cem", &["--planner", "residual", "--residual-tilt", "0.3"]),
        ("random", &["--planner", "residual"]),
        (
            "cem",
            &[
                "--planner",
                "residual",
                "--reference-speed",
                "1.0",
                "--payload-ki",
                "0.3",
            ],
        ),
        ("cem", &["--planner", "residual", "--residual-tilt", "0"]),
        (
            "icem",
            &[
                "--planner",
                "residual",
                "--plan-reference",
                "0.5",
                "--reference-speed",
                "0",
                "--inject-pid",
                "--knot-steps",
                "2",
                "--mean-rollouts",
                "--disturbance-gain",
                "0.1",
            ],
        ),
        ("icem", &["--near-goal-horizon", "3"]),
        ("random", &["--planner", "thesis"]),
    ];
    for (k, (optimizer, flags)) in cases.into_iter().enumerate() {
        let file = p(&format!("mpc-{k}.mcap"));
        let mut extra = vec![
            "--optimizer",
            optimizer,
            "--cem-iterations",
            "2",
            "--duration",
            "1.5",
        ];
        extra.extend_from_slice(flags);
        let fly = fly_tiny_mpc(&p("m.safetensors"), &file, &extra);
        assert!(fly.status.success(), "{}", text(&fly));
        let summary = last_json_line(&fly);
        assert_eq!(summary["controller"], "mpc");
        let replan = run(&["replay", &file, "--replan"]);
        assert!(replan.status.success(), "{optimizer}: {}", text(&replan));
        assert!(
            text(&replan).contains("physics and controllers"),
            "{}",
            text(&replan)
        );
    }
}

/// A paced flight whose planning deadline is always spent (`--realtime 1000`: 40 µs per plan)
/// runs one CEM iteration per step where the settings ask for three; the recording says so per
/// step, and `--replan` (no deadline) follows it bit for bit. It also plans on 2 threads and
/// replans on 1.
#[test]
fn a_live_flight_cut_short_by_its_deadline_replans_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let p = |f: &str| dir.path().join(f).to_str().unwrap().to_string();
    tiny_model(&p("d.safetensors"), &p("m.safetensors"));
    let file = p("live.mcap");
    let fly = fly_tiny_mpc(
        &p("m.safetensors"),
        &file,
        &[
            "--cem-iterations",
            "3",
            "--threads",
            "2",
            "--realtime",
            "1000",
            "--duration",
            "1",
        ],
    );
    assert!(fly.status.success(), "{}", text(&fly));
    let rec = skyhaul::record::Recording::read(std::path::Path::new(&file)).unwrap();
    let diagnostics: Vec<skyhaul::record::messages::ControllerMsg> = rec
        .decode(skyhaul::record::schema::CONTROLLER.name)
        .unwrap();
    assert!(!diagnostics.is_empty());
    assert!(
        diagnostics
            .iter()
            .all(|d| d.diagnostics["iterations"].as_u64() == Some(1)),
        "every plan ran out of time after one iteration"
    );
    let replan = run(&["replay", &file, "--replan"]);
    assert!(replan.status.success(), "{}", text(&replan));
    assert!(
        text(&replan).contains("physics and controllers"),
        "{}",
        text(&replan)
    );
}

/// A bf16 flight (AMX) records its precision and replans bit for bit on this CPU; without AMX
/// the flight is refused with the reason.
#[test]
fn a_bf16_flight_replans_bit_for_bit_where_amx_runs() {
    let dir = tempfile::tempdir().unwrap();
    let p = |f: &str| dir.path().join(f).to_str().unwrap().to_string();
    tiny_model(&p("d.safetensors"), &p("m.safetensors"));
    let file = p("bf16.mcap");
    let fly = fly_tiny_mpc(
        &p("m.safetensors"),
        &file,
        &["--precision", "bf16", "--threads", "2", "--duration", "1.5"],
    );
    if !skyhaul::nn::amx::available() {
        assert!(!fly.status.success());
        assert!(text(&fly).contains("AMX"), "{}", text(&fly));
        return;
    }
    assert!(fly.status.success(), "{}", text(&fly));
    let replan = run(&["replay", &file, "--replan"]);
    assert!(replan.status.success(), "{}", text(&replan));
    assert!(
        text(&replan).contains("physics and controllers"),
        "{}",
        text(&replan)
    );
}

#[test]
fn mpc_without_a_fitting_model_says_why() {
    let out = run(&[
        "fly",
        "--no-zenoh",
        "--no-record",
        "--controller",
        "mpc",
        "--scenario",
        concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/pentagon_heavy.toml"
        ),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out).contains("no model fits scenario `pentagon_heavy`: none is shipped for it"),
        "{}",
        text(&out)
    );
}

#[test]
fn a_model_for_another_team_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = |f: &str| dir.path().join(f).to_str().unwrap().to_string();
    tiny_model(&p("d.safetensors"), &p("m.safetensors"));
    let quad = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/quad.toml");
    let out = run(&[
        "fly",
        "--no-zenoh",
        "--no-record",
        "--controller",
        "mpc",
        "--model",
        &p("m.safetensors"),
        "--scenario",
        quad,
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out).contains("trained for scenario `default` (3 drones"),
        "{}",
        text(&out)
    );
}

/// One episode of `fly --controller mpc` from seed 424242 without `--model`, on the scenario
/// file `scenarios/NAME.toml` (`None`: the embedded default, `default`); it must say it uses
/// the shipped model of that name. Returns the episode's summary.
fn fly_the_shipped_model(name: Option<&str>) -> serde_json::Value {
    let scenario = name.map(|n| format!("{}/scenarios/{n}.toml", env!("CARGO_MANIFEST_DIR")));
    let mut args = vec!["fly", "--no-zenoh", "--no-record"];
    if let Some(file) = &scenario {
        args.extend(["--scenario", file]);
    }
    args.extend(["--controller", "mpc", "--seed", "424242", "--json"]);
    let fly = run(&args);
    assert!(fly.status.success(), "{}", text(&fly));
    let model = name.unwrap_or("default");
    assert!(
        String::from_utf8_lossy(&fly.stderr)
            .contains(&format!("using the shipped model `{model}`")),
        "{}",
        text(&fly)
    );
    last_json_line(&fly)
}

/// The model shipped for `default.toml` (assets/models/default.safetensors, made by `skyhaul learn`,
/// command in the README) flies at once without `--model`: on a seed never used in training the
/// team carries the payload to its goal and holds it there.
#[test]
fn the_shipped_model_carries_the_payload() {
    let episode = &fly_the_shipped_model(None);
    assert_eq!(episode["termination"], "timeout", "{episode}");
    assert_eq!(episode["success"], true, "{episode}");
    assert!(
        episode["final_payload_error_m"].as_f64().unwrap() < 0.5,
        "{episode}"
    );
}

/// The default model and planner in conditions the model never saw (`tests/fixtures/`: a
/// stronger, gustier wind; a 1.7× payload with randomized masses) hold the goal at the end of
/// every episode and end within 2× the PID team's error on the same seeds (issue 11; the full
/// 20-episode figures are in the README).
#[test]
fn the_shipped_model_holds_where_it_was_not_trained() {
    let fixtures = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let model =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/models/default.safetensors");
    for fixture in ["windy.toml", "heavy.toml"] {
        let scenario = fixtures.join(fixture);
        let fly = |controller: &str| {
            let out = run(&[
                "fly",
                "--no-zenoh",
                "--no-record",
                "--scenario",
                scenario.to_str().unwrap(),
                "--model",
                model.to_str().unwrap(),
                "--controller",
                controller,
                "--episodes",
                "2",
                "--seed",
                "9001",
                "--json",
            ]);
            assert!(out.status.success(), "{}", text(&out));
            let episodes: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
                .lines()
                .map(|l| serde_json::from_str(l).unwrap())
                .collect();
            assert_eq!(episodes.len(), 2);
            episodes
        };
        let mean_error = |e: &[serde_json::Value]| {
            e.iter()
                .map(|e| e["final_payload_error_m"].as_f64().unwrap())
                .sum::<f64>()
                / e.len() as f64
        };
        let (mpc, pid) = (fly("mpc"), fly("pid"));
        for e in &mpc {
            assert_eq!(e["held_at_end"], true, "{fixture}: {e}");
        }
        assert!(
            mean_error(&mpc) <= 2.0 * mean_error(&pid),
            "{fixture}: MPC {} m against PID {} m",
            mean_error(&mpc),
            mean_error(&pid)
        );
    }
}

/// The models shipped for the single-drone scenarios fly without `--model` and hold the goal.
#[test]
fn the_single_drone_models_are_shipped() {
    for name in ["single_payload", "single"] {
        let episode = &fly_the_shipped_model(Some(name));
        assert_eq!(episode["success"], true, "{name}: {episode}");
        assert_eq!(episode["held_at_end"], true, "{name}: {episode}");
    }
}

/// `--oracle` plans with the simulator as the model (the check that separates planner and reward
/// from learning): it flies, its recording attaches the planner's settings, and `--replan`
/// re-makes its plans bit for bit from them and the recorded scenario (before 2026-12-24 it
/// said the model was not attached). Planned on 2 threads, with the observer, whose residuals
/// come from the simulator's own prediction.
#[test]
fn the_oracle_plans_with_the_simulator() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("oracle.mcap");
    let file = file.to_str().unwrap();
    let fly = run(&[
        "fly",
        "--no-zenoh",
        "--controller",
        "mpc",
        "--oracle",
        "--particles",
        "1",
        "--sequences",
        "6",
        "--horizon",
        "3",
        "--disturbance-gain",
        "0.1",
        "--threads",
        "2",
        "--duration",
        "1",
        "--json",
        "--record",
        file,
    ]);
    assert!(fly.status.success(), "{}", text(&fly));
    let summary = last_json_line(&fly);
    assert_eq!(summary["controller"], "mpc");
    assert_eq!(summary["steps"], 20);
    let verify = run(&["replay", file, "--verify"]);
    assert!(verify.status.success(), "{}", text(&verify));
    let replan = run(&["replay", file, "--replan"]);
    assert!(replan.status.success(), "{}", text(&replan));
    assert!(
        text(&replan).contains("20 steps replayed bit for bit (physics and controllers)"),
        "{}",
        text(&replan)
    );
}
