//! `skyhaul replay`, `inspect` and `recover`: recordings.

use super::*;

/// Arguments of `skyhaul replay`.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The recording.
    pub file: PathBuf,
    /// Compare every replayed state with the recording bit for bit; exit 1 at the first difference.
    #[arg(long)]
    pub verify: bool,
    /// Re-run the controllers too and compare their actions bit for bit (implies --verify).
    #[arg(long)]
    pub replan: bool,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
    /// Play it back in the terminal dashboard (pause, step, speed, seek).
    #[arg(long, conflicts_with_all = ["verify", "replan", "json"])]
    pub tui: bool,
}

pub(super) fn read_recording(file: &Path) -> anyhow::Result<Recording> {
    let rec = Recording::read(file)?;
    if let Some(damage) = &rec.damage {
        eprintln!(
            "warning: {}: {damage}; using the {} messages before it",
            file.display(),
            rec.messages.len()
        );
    }
    Ok(rec)
}

pub(super) fn replay_cmd(args: ReplayArgs) -> anyhow::Result<ExitCode> {
    let rec = read_recording(&args.file)?;
    let name = args.file.display().to_string();
    if args.tui {
        require_terminal()?;
        let player = crate::tui::replay::Player::new(&rec, &name)?;
        install_interrupt_handler();
        crate::tui::replay::run_replay(&player, &INTERRUPTED)?;
        return Ok(ExitCode::SUCCESS);
    }
    let outcome = replay(&rec, &name, args.replan)?;
    let verifying = args.verify || args.replan;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&outcome)?);
    } else if !verifying {
        println!("{}", table_header());
        for s in &outcome.summaries {
            println!("{}", table_row(s));
        }
        if !outcome.summaries.is_empty() {
            println!("{}", totals(&outcome.summaries));
        }
    }
    if let Some(d) = &outcome.first_difference {
        eprintln!("{name}: replay differs: {d}");
        return Ok(ExitCode::from(1));
    }
    if verifying && !args.json {
        println!(
            "{name}: {} episodes, {} steps replayed bit for bit ({})",
            outcome.episodes,
            outcome.steps,
            if args.replan {
                "physics and controllers"
            } else {
                "physics"
            }
        );
    }
    Ok(if rec.damage.is_some() {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

pub(super) fn print_inspection(file: &Path, i: &Inspection) {
    println!(
        "{}: {} bytes, {} messages, {:.2} s of simulated time",
        file.display(),
        i.size_bytes,
        i.messages,
        i.duration_s
    );
    let s = &i.session;
    let get = |k: &str| s.get(k).map(String::as_str).unwrap_or("?");
    println!(
        "session: scenario {}, seed {}, {} episodes planned, controller {}, skyhaul {}, format {}",
        get("scenario_name"),
        get("base_seed"),
        get("episodes"),
        get("controller"),
        get("skyhaul_version"),
        get("format_version")
    );
    println!("command: {}", get("command_line"));
    println!("channels:");
    for c in &i.channels {
        println!(
            "  {:<26} {:<32} {:>8} messages",
            c.topic, c.schema, c.messages
        );
    }
    for (name, media, bytes) in &i.attachments {
        println!("attachment: {name} ({media}, {bytes} bytes)");
    }
    println!("episodes:");
    for e in &i.episodes {
        match &e.summary {
            Some(s) => println!(
                "  {:>3} seed {:<6} {:<12} success {:<5} held at end {:<5} final error {:.3} m, max swing {:.1}°, formation {:.3} m, return {:.2}, {} steps",
                e.episode,
                e.seed,
                s.termination,
                s.success,
                s.held_at_end,
                s.final_payload_error_m,
                s.max_swing_deg,
                s.mean_formation_error_m,
                s.return_,
                s.steps
            ),
            None => println!("  {:>3} seed {:<6} incomplete (no end recorded)", e.episode, e.seed),
        }
    }
    for p in &i.problems {
        println!("problem: {p}");
    }
    if let Some(d) = &i.damage {
        println!("damage: {d}");
    }
}

pub(super) fn inspect_cmd(file: &Path, json: bool) -> anyhow::Result<ExitCode> {
    let rec = Recording::read(file)?;
    let report = inspect(&rec);
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_inspection(file, &report);
    }
    if let Err(e) = rec.session(&file.display().to_string()) {
        eprintln!("error: {e}");
        return Ok(ExitCode::from(1));
    }
    if let Some(d) = &report.damage {
        eprintln!("error: {}: {d}", file.display());
        return Ok(ExitCode::from(1));
    }
    Ok(if report.problems.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

pub(super) fn recover_cmd(file: &Path, output: &Path) -> anyhow::Result<ExitCode> {
    let rec = Recording::read(file)?;
    let written = recover(&rec, output).map_err(anyhow::Error::msg)?;
    match &rec.damage {
        Some(d) => println!(
            "{}: {d}; recovered {written} messages to {}",
            file.display(),
            output.display()
        ),
        None => println!(
            "{}: no damage found; copied {written} messages to {}",
            file.display(),
            output.display()
        ),
    }
    Ok(ExitCode::SUCCESS)
}
