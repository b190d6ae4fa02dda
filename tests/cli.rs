//! The command line, run as a user would.

mod common;
use common::{run, skyhaul, text};

#[test]
fn fly_json_prints_one_object_per_episode() {
    let out = skyhaul()
        .args([
            "fly",
            "--no-zenoh",
            "--no-record",
            "--controller",
            "pid",
            "--episodes",
            "2",
            "--seed",
            "5",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 2, "{text}");
    for (i, line) in lines.iter().enumerate() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        for key in [
            "episode",
            "seed",
            "success",
            "held_at_end",
            "final_payload_error_m",
            "max_swing_deg",
            "mean_formation_error_m",
            "return",
            "steps",
            "sim_time_s",
            "termination",
        ] {
            assert!(v.get(key).is_some(), "missing {key} in {line}");
        }
        assert_eq!(v["episode"], i as u64);
        assert_eq!(v["seed"], 5 + i as u64);
    }
}

#[test]
fn fly_table_on_a_scenario_file() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/single.toml");
    let out = skyhaul()
        .args(["fly", "--no-zenoh", "--scenario", path, "--no-record"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("final_err") && text.contains("success 1/1"),
        "{text}"
    );
}

#[test]
fn bad_scenario_exits_nonzero_naming_the_field() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/invalid_scenarios/negative_mass.toml"
    );
    let out = skyhaul()
        .args(["fly", "--no-zenoh", "--scenario", path, "--no-record"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("drone.mass_kg") && err.contains("negative_mass.toml:7"),
        "{err}"
    );
}

#[test]
fn check_reports_each_file() {
    let good = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/quad.toml");
    let bad = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/invalid_scenarios/too_heavy.toml"
    );
    let out = skyhaul().args(["check", good, bad]).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("quad.toml: ok") && text.contains("payload.mass_kg"),
        "{text}"
    );
}

#[test]
fn no_arguments_without_a_terminal_points_to_headless_commands() {
    let dir = tempfile::tempdir().unwrap();
    let out = skyhaul()
        .current_dir(dir.path())
        .stdin(std::process::Stdio::null())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("needs a terminal") && err.contains("skyhaul fly"),
        "{err}"
    );
    assert!(
        !dir.path().join("recordings").exists(),
        "nothing recorded without a UI"
    );
}

#[test]
fn dashboard_flags_work_without_the_tui_subcommand() {
    // `skyhaul --scenario F` is `skyhaul tui --scenario F`: it gets as far as needing a terminal
    // (a refused flag would be a usage error, exit 2 from clap, naming the flag).
    let root = env!("CARGO_MANIFEST_DIR");
    let out = skyhaul()
        .args([
            "--scenario",
            &format!("{root}/scenarios/quad.toml"),
            "--seed",
            "3",
        ])
        .stdin(std::process::Stdio::null())
        .output()
        .unwrap();
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(!out.status.success());
    assert!(err.contains("needs a terminal"), "{err}");
    // A top-level flag with a subcommand is refused, saying so.
    let out = skyhaul()
        .args(["--seed", "3", "fly", "--episodes", "1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("cannot be used with"), "{err}");
}

#[test]
fn bench_without_mpc_episodes_is_a_clear_error_not_a_panic() {
    // Regression: `--mpc-episodes 0` indexed an empty list of step times.
    let out = skyhaul()
        .args(["bench", "--mpc-only", "--mpc-episodes", "0"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("at least one episode"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

/// `fly --controller mpc` for one short episode of `scenario` (the default if None) from `dir`,
/// with no models folder beside it.
fn fly_one_mpc_episode_in(dir: &std::path::Path, scenario: Option<&str>) -> std::process::Output {
    let mut args = vec![
        "fly",
        "--controller",
        "mpc",
        "--episodes",
        "1",
        "--duration",
        "0.5",
        "--no-record",
        "--no-zenoh",
        "--json",
    ];
    let path = scenario.map(|s| format!("{}/{s}", env!("CARGO_MANIFEST_DIR")));
    if let Some(path) = &path {
        args.extend(["--scenario", path]);
    }
    skyhaul()
        .current_dir(dir)
        .args(&args)
        .env("XDG_DATA_HOME", dir)
        .output()
        .unwrap()
}

#[test]
fn the_shipped_model_flies_from_any_directory() {
    // The model is inside the binary: no assets/ folder beside the working directory.
    let dir = tempfile::tempdir().unwrap();
    let out = fly_one_mpc_episode_in(dir.path(), None);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let summary: serde_json::Value =
        serde_json::from_slice(out.stdout.split(|b| *b == b'\n').next().unwrap()).unwrap();
    assert_eq!(summary["controller"], "mpc", "{summary}");
    // The quad's model is shipped too.
    let out = fly_one_mpc_episode_in(dir.path(), Some("scenarios/quad.toml"));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // A team of the user's own with no model is a clear error that says where it looked and
    // how to make one.
    let out = fly_one_mpc_episode_in(dir.path(), Some("tests/fixtures/pair_bar.toml"));
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("none is shipped")
            && err.contains("skyhaul/models/pair_bar.safetensors")
            && err.contains("skyhaul learn --scenario FILE -o"),
        "{err}"
    );
}

#[test]
fn fly_records_by_default_to_recordings_utc_scenario_seed() {
    let dir = tempfile::tempdir().unwrap();
    let out = skyhaul()
        .current_dir(dir.path())
        .args(["fly", "--no-zenoh", "--duration", "1", "--seed", "4"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let files: Vec<String> = std::fs::read_dir(dir.path().join("recordings"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    let name = &files[0];
    assert!(
        name.ends_with("-default-4.mcap") && name.starts_with("20") && name.contains('T'),
        "{name}"
    );
}

/// `learn` starts from a teleop recording alone (`--initial-s 0`), says where each
/// iteration's data came from, and refuses to start from nothing.
#[test]
fn learn_from_a_recording_without_pid_data() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("operator.mcap");
    let script = common::root().join("assets/operator_flight.toml");
    let flown = run(&[
        "fly",
        "--controller",
        "teleop",
        "--script",
        script.to_str().unwrap(),
        "--episodes",
        "1",
        "--duration",
        "4",
        "--no-zenoh",
        "--record",
        rec.to_str().unwrap(),
    ]);
    assert!(flown.status.success(), "{}", text(&flown));
    // The recording gives the same transitions as flying the script into a dataset, the first
    // step of each episode included.
    let from_rec = dir.path().join("from-rec.safetensors");
    let flown_data = dir.path().join("flown.safetensors");
    let a = run(&[
        "collect",
        "--from-recording",
        rec.to_str().unwrap(),
        "-o",
        from_rec.to_str().unwrap(),
    ]);
    let b = run(&[
        "collect",
        "--controller",
        "teleop",
        "--script",
        script.to_str().unwrap(),
        "--episodes",
        "1",
        "--duration",
        "4",
        "-o",
        flown_data.to_str().unwrap(),
    ]);
    assert!(
        a.status.success() && b.status.success(),
        "{}{}",
        text(&a),
        text(&b)
    );
    assert_eq!(
        std::fs::read(&from_rec).unwrap(),
        std::fs::read(&flown_data).unwrap()
    );
    let model = dir.path().join("m.safetensors");
    let tiny = [
        "--iterations",
        "2",
        "--iteration-s",
        "1",
        "--episode-s",
        "1",
        "--epochs",
        "2",
        "--ensemble",
        "2",
        "--layers",
        "1",
        "--units",
        "8",
        "--sequences",
        "4",
        "--particles",
        "1",
        "--horizon",
        "3",
        "--cem-iterations",
        "1",
        "--cem-elites",
        "2",
        "--threads",
        "1",
    ];
    let mut args = vec![
        "learn",
        "--from-recording",
        rec.to_str().unwrap(),
        "--initial-s",
        "0",
    ];
    args.extend(tiny);
    args.extend(["-o", model.to_str().unwrap()]);
    let learned = run(&args);
    assert!(learned.status.success(), "{}", text(&learned));
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&learned.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2, "{}", text(&learned));
    let sources = |i: usize| -> Vec<String> {
        lines[i]["trained_on"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s["source"].as_str().unwrap().to_string())
            .collect()
    };
    assert_eq!(sources(0), vec![format!("recording {}", rec.display())]);
    assert_eq!(sources(1)[1], "mpc 1");
    let teleop_rows = lines[0]["trained_on"][0]["rows"].as_u64().unwrap();
    assert_eq!(teleop_rows, 80, "4 s of teleop at 20 Hz");
    assert!(model.exists());

    let nothing = run(&["learn", "--initial-s", "0", "-o", model.to_str().unwrap()]);
    assert!(!nothing.status.success());
    assert!(
        text(&nothing).contains("no initial data"),
        "{}",
        text(&nothing)
    );
}

#[test]
fn validate_json_lists_every_check_and_passes() {
    let out = skyhaul().args(["validate", "--json"]).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let checks = v["checks"].as_array().unwrap();
    assert!(checks.len() >= 10, "{} checks", checks.len());
    for c in checks {
        for key in [
            "name",
            "setup",
            "unit",
            "reference",
            "simulated",
            "tolerance",
            "passed",
        ] {
            assert!(c.get(key).is_some(), "{key} missing in {c}");
        }
        assert_eq!(c["passed"], true, "{c}");
    }
    assert_eq!(v["passed"], true);
}

/// Listening beyond loopback without TLS is refused before anything is opened (no traffic
/// leaves the machine: the check runs before Zenoh starts).
#[test]
fn listening_beyond_loopback_without_tls_is_refused() {
    let out = skyhaul()
        .args([
            "fly",
            "--no-record",
            "--episodes",
            "1",
            "--duration",
            "1",
            "--zenoh-listen",
            "tcp/0.0.0.0:7999",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("tcp/0.0.0.0:7999")
            && err.contains("without TLS")
            && err.contains("--insecure"),
        "{err}"
    );
}

/// `model-error` measures the shipped model on a flight it was not trained on: one JSON line per
/// step ahead, the payload's error growing with the horizon and, 1.5 s ahead, below a
/// constant-velocity guess of the payload; without data it says what to give it.
#[test]
fn model_error_measures_the_shipped_model_ahead() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("pid.safetensors");
    let collect = run(&[
        "collect",
        "--episodes",
        "2",
        "--seed",
        "4242",
        "-o",
        data.to_str().unwrap(),
    ]);
    assert!(collect.status.success(), "{}", text(&collect));
    let out = run(&["model-error", "--data", data.to_str().unwrap(), "--json"]);
    assert!(out.status.success(), "{}", text(&out));
    let steps: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(steps.len(), 30, "{}", text(&out));
    let at = |k: usize, field: &str| steps[k - 1][field].as_f64().unwrap();
    assert!(at(1, "windows") > 100.0, "{}", text(&out));
    assert!(at(1, "payload_position_rmse_m") < at(15, "payload_position_rmse_m"));
    assert!(at(15, "payload_position_rmse_m") < at(30, "payload_position_rmse_m"));
    assert!(
        at(30, "payload_position_rmse_m") < at(30, "constant_velocity_rmse_m"),
        "{}",
        text(&out)
    );
    let none = run(&["model-error"]);
    assert!(!none.status.success());
    assert!(
        text(&none).contains("give --data FILE or --from-recording FILE"),
        "{}",
        text(&none)
    );
}

/// `collect --plan` flies its segments in order, each with its own seeds, overrides and noise:
/// its dataset is the two matching `collect`s joined, row for row; a bad plan names its line.
#[test]
fn collect_plan_is_its_segments_joined() {
    use skyhaul::pets::dataset::Dataset;
    let dir = tempfile::tempdir().unwrap();
    let path = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    let plan = path("plan.toml");
    std::fs::write(
        &plan,
        "action_noise = 0.2\n\n[[segment]]\nseed = 31\nepisodes = 1\n\n[[segment]]\nlabel = \"fast\"\nseed = 40\nepisodes = 1\nset = [\"pid.reference_speed_m_s=1.5\"]\naction_noise = 0.1\n",
    )
    .unwrap();
    let collect = |extra: &[&str], out: &str| {
        let mut a = vec!["collect", "--duration", "3", "-o", out];
        a.extend_from_slice(extra);
        let o = run(&a);
        assert!(o.status.success(), "{}", text(&o));
    };
    collect(&["--plan", &plan], &path("plan.safetensors"));
    collect(
        &["--seed", "31", "--episodes", "1", "--action-noise", "0.2"],
        &path("a.safetensors"),
    );
    collect(
        &[
            "--seed",
            "40",
            "--episodes",
            "1",
            "--action-noise",
            "0.1",
            "--set",
            "pid.reference_speed_m_s=1.5",
        ],
        &path("b.safetensors"),
    );
    let load = |name: &str| Dataset::load(std::path::Path::new(&path(name))).unwrap();
    let mut joined = load("a.safetensors");
    let b = load("b.safetensors");
    assert!(b.len() > 10);
    joined.extend(&b).unwrap();
    let planned = load("plan.safetensors");
    assert_eq!(planned.len(), joined.len());
    assert!(planned.states == joined.states, "states differ");
    assert!(planned.actions == joined.actions, "actions differ");
    assert!(planned.deltas == joined.deltas, "deltas differ");

    std::fs::write(&plan, "[[segment]]\nseed = 1\nepisodes = 0\n").unwrap();
    let bad = run(&["collect", "--plan", &plan, "-o", &path("x.safetensors")]);
    assert!(!bad.status.success());
    assert!(
        text(&bad).contains("plan.toml:3: segment 1: field `episodes`: must be at least 1"),
        "{}",
        text(&bad)
    );
}
