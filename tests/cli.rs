//! The command line, run as a user would.

use std::process::Command;

fn skyhaul() -> Command {
    Command::new(env!("CARGO_BIN_EXE_skyhaul"))
}

#[test]
fn fly_json_prints_one_object_per_episode() {
    let out = skyhaul()
        .args([
            "fly",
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
        .args(["fly", "--scenario", path])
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
        .args(["fly", "--scenario", path])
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
fn no_arguments_flies_the_default_scenario() {
    let out = skyhaul().output().unwrap();
    assert!(out.status.success());
    assert!(String::from_utf8(out.stdout)
        .unwrap()
        .contains("scenario default"));
}
