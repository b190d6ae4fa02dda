//! `skyhaul check`: scenario files, the first problem of each; `skyhaul validate`: the physics.

use super::*;

pub(super) fn check_cmd(files: &[PathBuf]) -> anyhow::Result<ExitCode> {
    let mut bad = 0;
    for f in files {
        match Scenario::from_file(f) {
            Ok(s) => println!("{}: ok ({}, {} drones)", f.display(), s.name, s.team.drones),
            Err(e) => {
                println!("{e}");
                bad += 1;
            }
        }
    }
    Ok(if bad == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

/// `skyhaul validate`: every physics check, as a table or JSON; exit 1 if one fails.
pub(super) fn validate_cmd(args: &ScenarioArgs, json: bool) -> anyhow::Result<ExitCode> {
    let scenario = args.load()?;
    let checks = crate::validate::run_all(&scenario, &crate::validate::as_stated);
    let passed = checks.iter().all(|c| c.passed);
    if json {
        let out = serde_json::json!({
            "scenario": scenario.name,
            "checks": checks,
            "passed": passed,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        print!("{}", crate::validate::table(&checks));
    }
    Ok(if passed {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
