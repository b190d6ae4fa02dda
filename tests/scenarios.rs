//! Scenario files: every shipped and valid fixture parses; every invalid fixture gets an error
//! that names what its header comments say (`# expect: text`, `# line: N`).

use skyhaul::scenario::{Scenario, ScenarioError, DEFAULT_SCENARIO_TOML};
use std::path::{Path, PathBuf};

fn files_in(dir: &str) -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join(dir);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    files
}

#[test]
fn shipped_scenarios_parse() {
    let names: Vec<String> = files_in("scenarios")
        .iter()
        .map(|f| {
            Scenario::from_file(f)
                .unwrap_or_else(|e| panic!("{e}"))
                .name
        })
        .collect();
    for wanted in ["default", "single", "single_payload", "quad"] {
        assert!(
            names.iter().any(|n| n == wanted),
            "scenario {wanted} missing: {names:?}"
        );
    }
}

#[test]
fn shipped_scenarios_have_the_promised_teams() {
    let load = |n: &str| {
        Scenario::from_file(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("scenarios/{n}.toml")),
        )
        .unwrap()
    };
    let d = load("default");
    assert_eq!(d.team.drones, 3);
    assert!(d.wind.enabled && d.payload.enabled);
    let s = load("single");
    assert_eq!((s.team.drones, s.payload.enabled), (1, false));
    let sp = load("single_payload");
    assert_eq!((sp.team.drones, sp.payload.enabled), (1, true));
    let q = load("quad");
    assert_eq!(q.team.drones, 4);
    assert!(q.payload.mass_kg > d.payload.mass_kg);
}

#[test]
fn embedded_default_is_the_shipped_default() {
    let shipped = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/default.toml"),
    )
    .unwrap();
    assert_eq!(shipped, DEFAULT_SCENARIO_TOML);
    assert_eq!(Scenario::embedded_default().name, "default");
}

#[test]
fn defaults_equal_the_default_file() {
    // Defaults are written only in default.toml: a file that sets only the name gets its values,
    // a partial section keeps the rest of default.toml's section, and a `[goal]` section
    // replaces the default goal as a whole.
    let partial = Scenario::from_toml_str(
        "name = \"p\"\n[drone]\nmass_kg = 1.5\n[goal]\nwaypoints_m = [[1.0, 2.0, 3.0]]\n",
        "mem",
    )
    .unwrap();
    let full = Scenario::embedded_default();
    assert_eq!(partial.drone.mass_kg, 1.5);
    assert_eq!(partial.drone.arm_length_m, full.drone.arm_length_m);
    assert_eq!(partial.goal.waypoints_m, vec![[1.0, 2.0, 3.0]]);
    assert_eq!(partial.goal.box_min_m, None);
    assert_eq!(partial.description, "");
    let mut minimal =
        Scenario::from_toml_str("name = \"default\"\ndescription = \"x\"\n", "mem").unwrap();
    let mut full = Scenario::embedded_default();
    minimal.description.clear();
    full.description.clear();
    assert_eq!(minimal, full);
}

#[test]
fn valid_fixtures_parse() {
    let files = files_in("tests/valid_scenarios");
    assert!(!files.is_empty());
    for f in files {
        Scenario::from_file(&f).unwrap_or_else(|e| panic!("{e}"));
    }
}

#[test]
fn invalid_fixtures_are_refused_with_the_field_and_line() {
    let files = files_in("tests/invalid_scenarios");
    assert!(files.len() >= 10);
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap();
        let err = match Scenario::from_file(&f) {
            Ok(_) => panic!("{} was accepted", f.display()),
            Err(e) => e,
        };
        let message = err.to_string();
        assert!(
            message.starts_with(&f.display().to_string()),
            "error does not name the file: {message}"
        );
        for line in text.lines() {
            if let Some(want) = line.strip_prefix("# expect: ") {
                assert!(
                    message.contains(want),
                    "{}: error {message:?} lacks {want:?}",
                    f.display()
                );
            }
            if let Some(n) = line.strip_prefix("# line: ") {
                let n: usize = n.parse().unwrap();
                let got = match &err {
                    ScenarioError::Parse { line, .. } | ScenarioError::Invalid { line, .. } => {
                        *line
                    }
                    ScenarioError::Io { .. } | ScenarioError::Override { .. } => 0,
                };
                assert_eq!(
                    got,
                    n,
                    "{}: error {message:?} at the wrong line",
                    f.display()
                );
            }
        }
    }
}

#[test]
fn missing_file_is_a_clear_error() {
    let err = Scenario::from_file(Path::new("/nonexistent/x.toml")).unwrap_err();
    assert!(err.to_string().contains("/nonexistent/x.toml"));
}

#[test]
fn scenario_round_trips_through_toml() {
    let s = Scenario::embedded_default();
    let text = s.to_toml_string();
    assert_eq!(Scenario::from_toml_str(&text, "round-trip").unwrap(), s);
}
