//! `skyhaul sweep`: a grid of ordinary jobs on local worker processes, one results file, the
//! same figures as the hand-run commands, resumable after a kill, checked by `sweep verify`.
//! (The same spec on a Ray cluster: `tools/ray_check.sh`, not in CI.)

mod common;
use common::{run, skyhaul, text};
use std::path::Path;

const SPEC: &str = r#"
name = "t"
seed = 5
episodes = 3
[fixed]
duration = 3
[grid]
controller = ["pid", "teleop"]
"#;

fn results(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("results.jsonl"))
        .unwrap_or_default()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn sweep(spec: &Path, out: &Path, workers: &str) -> std::process::Output {
    run(&[
        "sweep",
        spec.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--workers",
        workers,
    ])
}

#[test]
fn a_sweep_gives_the_hand_run_figures_and_verifies() {
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("t.toml");
    std::fs::write(&spec, SPEC).unwrap();
    let out = dir.path().join("out");
    let o = sweep(&spec, &out, "2");
    assert!(o.status.success(), "{}", text(&o));
    let rs = results(&out);
    assert_eq!(rs.len(), 6, "{}", text(&o));
    for f in ["summary.md", "summary.json", "summary.svg"] {
        assert!(out.join(f).exists(), "{f}");
    }
    let svg = std::fs::read_to_string(out.join("summary.svg")).unwrap();
    assert!(svg.contains("<svg") && svg.contains("controller=teleop"));

    // Every job is episode k of the hand-run `fly --episodes 3 --seed 5`: the same summary,
    // the same trace hash.
    for controller in ["pid", "teleop"] {
        let hand = run(&[
            "fly",
            "--no-zenoh",
            "--no-record",
            "--json",
            "--controller",
            controller,
            "--episodes",
            "3",
            "--seed",
            "5",
            "--duration",
            "3",
        ]);
        assert!(hand.status.success(), "{}", text(&hand));
        let hand: Vec<serde_json::Value> = String::from_utf8_lossy(&hand.stdout)
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        for h in &hand {
            let r = rs
                .iter()
                .find(|r| r["cell"]["controller"] == controller && r["episode"] == h["episode"])
                .unwrap_or_else(|| panic!("no job for {controller} episode {}", h["episode"]));
            assert_eq!(&r["result"], h, "{controller}");
            assert_eq!(r["sha256"], h["trace_sha256"]);
        }
    }
    // The summary table has the hand-run means.
    let table = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(table.contains("| controller=pid | 3 |"), "{table}");

    let v = run(&["sweep", "verify", out.to_str().unwrap()]);
    assert!(v.status.success(), "{}", text(&v));
    assert!(text(&v).contains("6 results checked"), "{}", text(&v));

    // A second run of the spec into another folder has the same hashes; a changed hash is
    // found.
    let again = dir.path().join("again");
    assert!(sweep(&spec, &again, "1").status.success());
    let v = run(&[
        "sweep",
        "verify",
        out.to_str().unwrap(),
        again.to_str().unwrap(),
    ]);
    assert!(v.status.success(), "{}", text(&v));
    let path = again.join("results.jsonl");
    let tampered = std::fs::read_to_string(&path).unwrap();
    let first = rs[0]["sha256"].as_str().unwrap().to_string();
    std::fs::write(&path, tampered.replacen(&first, &"0".repeat(64), 1)).unwrap();
    let v = run(&[
        "sweep",
        "verify",
        out.to_str().unwrap(),
        again.to_str().unwrap(),
    ]);
    assert_eq!(v.status.code(), Some(1), "{}", text(&v));
    let v = run(&["sweep", "verify", again.to_str().unwrap()]);
    assert_eq!(v.status.code(), Some(1), "{}", text(&v));
    assert!(text(&v).contains("recording's trace"), "{}", text(&v));
}

/// Starts the sweep, waits until `results` lines are in the file, then sends `signal`.
fn stop_after(
    spec: &Path,
    out: &Path,
    results_wanted: usize,
    signal: libc::c_int,
) -> std::process::Output {
    let child = skyhaul()
        .args([
            "sweep",
            spec.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--workers",
            "1",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let started = std::time::Instant::now();
    while results(out).len() < results_wanted {
        assert!(
            started.elapsed().as_secs() < 60,
            "no results after a minute"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    assert!(run_kill(signal, child.id()));
    let o = child.wait_with_output().unwrap();
    // A job the kill interrupted goes on alone for a moment (its result is lost).
    std::thread::sleep(std::time::Duration::from_millis(600));
    o
}

fn run_kill(signal: libc::c_int, pid: u32) -> bool {
    // SAFETY: kill(2) on our child's pid.
    unsafe { libc::kill(pid as libc::pid_t, signal) == 0 }
}

#[test]
fn a_stopped_or_killed_sweep_resumes_without_redoing_finished_jobs() {
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("t.toml");
    // Paced flights (4 simulated s at 20×: 0.2 s each), so the stops land mid-sweep.
    std::fs::write(
        &spec,
        "name = \"k\"\nseed = 1\nepisodes = 12\n[fixed]\nduration = 4\nrealtime = 20\n",
    )
    .unwrap();
    let out = dir.path().join("out");
    // Ctrl-C: the running job is asked to stop, is not counted, and the sweep says how to go on.
    let o = stop_after(&spec, &out, 2, libc::SIGINT);
    assert_eq!(o.status.code(), Some(130), "{}", text(&o));
    assert!(
        text(&o).contains("run the same command again"),
        "{}",
        text(&o)
    );
    let first = results(&out);
    assert!((2..12).contains(&first.len()), "{} jobs done", first.len());
    assert!(first
        .iter()
        .all(|r| r["result"]["termination"] != "interrupted"));
    // A kill -9 of the resumed sweep.
    let _ = stop_after(&spec, &out, first.len() + 2, libc::SIGKILL);
    let before = results(&out);
    assert!(
        before.len() < 12,
        "{} jobs done before the kill",
        before.len()
    );
    assert_eq!(&before[..first.len()], &first[..]);
    let o = sweep(&spec, &out, "2");
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains(&format!("{} already done", before.len())),
        "{}",
        text(&o)
    );
    let after = results(&out);
    assert_eq!(after.len(), 12, "every job once");
    // The jobs finished before are the same lines, not run again.
    assert_eq!(&after[..before.len()], &before[..]);
    let jobs: std::collections::BTreeSet<&str> =
        after.iter().map(|r| r["job"].as_str().unwrap()).collect();
    assert_eq!(jobs.len(), 12);
    // A run with everything done runs nothing.
    let o = sweep(&spec, &out, "2");
    assert!(text(&o).contains("0 of 0 jobs finished"), "{}", text(&o));
    assert_eq!(results(&out).len(), 12);
}

#[test]
fn a_bad_spec_names_the_field_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("bad.toml");
    std::fs::write(
        &spec,
        "name = \"b\"\nepisodes = 1\n[grid]\ncontroller = [\"pid\"]\nbogus-flag = [1, 2]\n",
    )
    .unwrap();
    let o = sweep(&spec, &dir.path().join("out"), "1");
    assert_eq!(o.status.code(), Some(2));
    let t = text(&o);
    assert!(t.contains("bad.toml:5: `grid.bogus-flag`"), "{t}");
    std::fs::write(
        &spec,
        "name = \"b\"\nepisodes = 1\n[grid]\ncontroller = [\"fast\"]\n",
    )
    .unwrap();
    let t = text(&sweep(&spec, &dir.path().join("out"), "1"));
    assert!(
        t.contains("bad.toml:4: `grid.controller`") && t.contains("fast"),
        "{t}"
    );
    std::fs::write(
        &spec,
        "name = \"b\"\nepisodes = 1\n[grid]\n\"set.reward.swing_wait\" = [0.1, 0.2]\n",
    )
    .unwrap();
    let t = text(&sweep(&spec, &dir.path().join("out"), "1"));
    assert!(
        t.contains("bad.toml:4: `grid.set.reward.swing_wait`") && t.contains("unknown field"),
        "{t}"
    );
    assert!(!dir.path().join("out").join("results.jsonl").exists());
}

#[test]
fn a_sweep_varies_scenario_fields_with_set() {
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("w.toml");
    std::fs::write(
        &spec,
        "name = \"w\"\nseed = 3\nepisodes = 1\n[fixed]\nduration = 2\n[grid]\n\"set.reward.swing_weight\" = [0.0, 5.0]\n",
    )
    .unwrap();
    let out = dir.path().join("out");
    let o = sweep(&spec, &out, "2");
    assert!(o.status.success(), "{}", text(&o));
    let rs = results(&out);
    assert_eq!(rs.len(), 2);
    // The same flight (the PID team does not read the reward), a different return.
    assert_eq!(rs[0]["sha256"], rs[1]["sha256"]);
    assert_ne!(rs[0]["result"]["return"], rs[1]["result"]["return"]);
    let hand = run(&[
        "fly",
        "--no-zenoh",
        "--no-record",
        "--json",
        "--seed",
        "3",
        "--duration",
        "2",
        "--set",
        "reward.swing_weight=5",
    ]);
    let hand: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&hand.stdout).trim()).unwrap();
    let five = rs
        .iter()
        .find(|r| r["cell"]["set.reward.swing_weight"] == "5")
        .unwrap();
    assert_eq!(five["result"], hand);
}

#[test]
fn learn_jobs_give_the_same_model_twice() {
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("l.toml");
    std::fs::write(
        &spec,
        r#"
name = "l"
command = "learn"
seeds = [1, 2]
[fixed]
initial-s = 4
iterations = 1
iteration-s = 2
episode-s = 2
epochs = 2
units = 8
layers = 1
ensemble = 2
sequences = 8
horizon = 4
particles = 1
"#,
    )
    .unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    for (out, workers) in [(&a, "2"), (&b, "1")] {
        let o = sweep(&spec, out, workers);
        assert!(o.status.success(), "{}", text(&o));
    }
    let rs = results(&a);
    assert_eq!(rs.len(), 2);
    assert!(rs.iter().all(|r| r["result"]["iteration"] == 1), "{rs:?}");
    assert_ne!(rs[0]["sha256"], rs[1]["sha256"], "two seeds, two models");
    for args in [
        vec![a.to_str().unwrap()],
        vec![a.to_str().unwrap(), b.to_str().unwrap()],
    ] {
        let v = run(&[&["sweep", "verify"][..], &args[..]].concat());
        assert!(v.status.success(), "{}", text(&v));
    }
    std::fs::write(
        a.join("models")
            .join(format!("{}.safetensors", rs[0]["job"].as_str().unwrap())),
        b"x",
    )
    .unwrap();
    let v = run(&["sweep", "verify", a.to_str().unwrap()]);
    assert_eq!(v.status.code(), Some(1), "{}", text(&v));
}

/// Every spec shipped in `sweeps/` loads (its flags are its command's, checked field by
/// field) and every file its cells read is in the repository.
#[test]
fn the_shipped_sweeps_load_and_read_files_that_exist() {
    let mut specs = 0;
    for entry in std::fs::read_dir("sweeps").unwrap() {
        let path = entry.unwrap().path();
        if path.extension() != Some("toml".as_ref()) {
            continue;
        }
        let loaded = skyhaul::sweep::LoadedSpec::from_file(&path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let s = &loaded.spec;
        assert!(
            !loaded.jobs(Path::new("unused"), 1).is_empty(),
            "{}",
            path.display()
        );
        for table in s.cells.iter().chain([&s.fixed]) {
            for key in ["scenario", "model", "script", "data"] {
                if let Some(file) = table.get(key).and_then(|v| v.as_str()) {
                    assert!(Path::new(file).exists(), "{}: {key} {file}", path.display());
                }
            }
        }
        specs += 1;
    }
    assert!(specs >= 5, "{specs} specs");
}
