//! `skyhaul check`: scenario files, the first problem of each.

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
