//! `skyhaul replay`, `inspect` and `recover`: recordings.

use super::*;

/// Arguments of `skyhaul replay`.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The recording, the pieces of a split one (in order), or a folder of pieces (its `.mcap`
    /// files in name order).
    #[arg(required = true, value_name = "FILE|DIR")]
    pub files: Vec<PathBuf>,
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

/// The recordings named on a command line: files as given, a folder as its `.mcap` files in
/// name order (pieces are numbered, so that is their order).
pub(super) fn expand_recordings(args: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for a in args {
        if a.is_dir() {
            let mut found: Vec<PathBuf> = std::fs::read_dir(a)
                .map_err(|e| anyhow::anyhow!("{}: {e}", a.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
                .collect();
            if found.is_empty() {
                anyhow::bail!("{}: no .mcap files in this folder", a.display());
            }
            found.sort();
            files.extend(found);
        } else {
            files.push(a.clone());
        }
    }
    Ok(files)
}

/// What checking that pieces join up needs of each: its name, its session metadata and the
/// episodes it starts (kept instead of the whole recording, so a day of pieces is not held).
pub(super) struct PieceInfo {
    path: PathBuf,
    session: std::collections::BTreeMap<String, String>,
    episodes: Vec<u64>,
}

impl PieceInfo {
    pub(super) fn of(path: &Path, rec: &Recording) -> PieceInfo {
        use crate::record::{messages::EpisodeEventMsg, schema};
        let starts: Vec<EpisodeEventMsg> = rec.decode(schema::EPISODE.name).unwrap_or_default();
        PieceInfo {
            path: path.to_path_buf(),
            session: rec
                .metadata
                .get(schema::SESSION_METADATA)
                .cloned()
                .unwrap_or_default(),
            episodes: starts
                .into_iter()
                .filter(|e| e.event == "start")
                .map(|e| e.episode)
                .collect(),
        }
    }

    fn piece(&self) -> Option<u64> {
        self.session.get("piece").and_then(|p| p.parse().ok())
    }

    /// The episode a loss began in, where this piece resumes a recording after one.
    fn lost_from(&self) -> Option<u64> {
        self.session
            .get(crate::record::loss::LOST_FROM_EPISODE)
            .and_then(|p| p.parse().ok())
    }
}

/// Whether recordings read in this order are the pieces of one session that join up: the same
/// session, consecutive piece numbers, and each piece's first episode right after the last one's.
/// Returns what does not hold (empty: they join, or there is one), and the spans a failing disk
/// lost between pieces that join across them (notes, not problems).
pub(super) fn piece_joins(pieces: &[PieceInfo]) -> (Vec<String>, Vec<String>) {
    let (mut problems, mut gaps) = (Vec::new(), Vec::new());
    for pair in pieces.windows(2) {
        let (a, b) = (&pair[0], &pair[1]);
        let (an, bn) = (a.path.display(), b.path.display());
        let same = ["command_line", "base_seed", "scenario_toml"]
            .iter()
            .all(|k| a.session.get(*k) == b.session.get(*k));
        if !same {
            problems.push(format!("{an} and {bn} are not pieces of one session"));
            continue;
        }
        // An unsplit recording that resumed after a loss goes on in piece 1.
        let a_piece = a.piece().or(b.lost_from().map(|_| 0));
        match (a_piece, b.piece()) {
            (Some(x), Some(y)) if y == x + 1 => {}
            (x, y) => problems.push(format!(
                "{an} is piece {} and {bn} piece {}: a piece is missing or out of order",
                x.map_or("?".into(), |v| v.to_string()),
                y.map_or("?".into(), |v| v.to_string())
            )),
        }
        if let (Some(last), Some(first)) = (a.episodes.last(), b.episodes.first()) {
            let lost = b
                .lost_from()
                .filter(|from| from >= last && from <= first && first > last);
            if let Some(from) = lost {
                gaps.push(format!(
                    "{bn} resumes the recording after a loss: {} missing or cut short (the disk \
                     failed while writing {an})",
                    crate::record::loss::episodes_label(from, first.saturating_sub(1).max(from)),
                ));
            } else if *first != last + 1 {
                problems.push(format!(
                    "{an} ends with episode {last} and {bn} starts with episode {first}"
                ));
            }
        }
    }
    (problems, gaps)
}

/// Prints one file's result as JSON (its fields in order), or several as `{"file", <key>}`
/// objects: an array, or with `problems` an object `{"pieces", "problems"}`.
fn print_per_file_json<T: serde::Serialize>(
    results: &[(String, T)],
    key: &str,
    problems: Option<&[String]>,
) -> anyhow::Result<()> {
    let text = match results {
        [(_, one)] => serde_json::to_string_pretty(one)?,
        several => {
            let all: Vec<serde_json::Value> = several
                .iter()
                .map(|(file, r)| serde_json::json!({ "file": file, key: r }))
                .collect();
            match problems {
                Some(p) => serde_json::to_string_pretty(
                    &serde_json::json!({ "pieces": all, "problems": p }),
                )?,
                None => serde_json::to_string_pretty(&all)?,
            }
        }
    };
    println!("{text}");
    Ok(())
}

pub(super) fn replay_cmd(args: ReplayArgs) -> anyhow::Result<ExitCode> {
    let files = expand_recordings(&args.files)?;
    if args.tui {
        let [file] = files.as_slice() else {
            anyhow::bail!("--tui plays one recording (one piece of a split one)");
        };
        let rec = read_recording(file)?;
        require_terminal()?;
        let player = crate::tui::replay::Player::new(&rec, &file.display().to_string())?;
        install_interrupt_handler();
        crate::tui::replay::run_replay(&player, &INTERRUPTED)?;
        return Ok(ExitCode::SUCCESS);
    }
    let verifying = args.verify || args.replan;
    let mut failed = false;
    let mut outcomes = Vec::new();
    let mut pieces = Vec::new();
    for file in &files {
        let rec = read_recording(file)?;
        let name = file.display().to_string();
        let outcome = replay(&rec, &name, args.replan)?;
        failed |= rec.damage.is_some();
        pieces.push(PieceInfo::of(file, &rec));
        let differs = outcome.first_difference.clone();
        if verifying && !args.json && differs.is_none() {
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
        outcomes.push((name.clone(), outcome));
        if let Some(d) = differs {
            eprintln!("{name}: replay differs: {d}");
            failed = true;
            break;
        }
    }
    let (problems, gaps) = piece_joins(&pieces);
    for p in &problems {
        eprintln!("error: {p}");
    }
    for gap in gaps {
        eprintln!("note: {gap}");
    }
    failed |= !problems.is_empty();
    if args.json {
        print_per_file_json(&outcomes, "outcome", None)?;
    } else if !verifying {
        let summaries: Vec<EpisodeSummary> = outcomes
            .iter()
            .flat_map(|(_, o)| o.summaries.iter().cloned())
            .collect();
        println!("{}", table_header());
        for s in &summaries {
            println!("{}", table_row(s));
        }
        if !summaries.is_empty() {
            println!("{}", totals(&summaries));
        }
    } else if outcomes.len() > 1 && !failed {
        let (episodes, steps) = outcomes
            .iter()
            .fold((0, 0), |(e, s), (_, o)| (e + o.episodes, s + o.steps));
        println!(
            "{} pieces: {episodes} episodes, {steps} steps replayed bit for bit",
            outcomes.len()
        );
    }
    Ok(if failed {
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
    if let Some(piece) = s.get("piece") {
        let planner = s.get(crate::record::schema::SELECTED_PLANNER);
        println!(
            "piece {piece} of a split recording{}",
            planner.map_or(String::new(), |p| format!(", starting with planner {p}"))
        );
    }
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
    if let Some(stop) = &i.stopped {
        let get = |k: &str| stop.get(k).map(String::as_str).unwrap_or("?");
        println!(
            "stopped early: {} — holds the session up to {} s (episode {}); what followed was not written",
            get("reason"),
            get("kept_until_s"),
            get("episode")
        );
    }
    for p in &i.problems {
        println!("problem: {p}");
    }
    if let Some(d) = &i.damage {
        println!("damage: {d}");
    }
}

pub(super) fn inspect_cmd(args: &[PathBuf], json: bool) -> anyhow::Result<ExitCode> {
    let files = expand_recordings(args)?;
    let mut failed = false;
    let mut reports = Vec::new();
    let mut pieces = Vec::new();
    for file in &files {
        let rec = Recording::read(file)?;
        let report = inspect(&rec);
        if !json {
            if files.len() > 1 {
                println!();
            }
            print_inspection(file, &report);
        }
        if let Err(e) = rec.session(&file.display().to_string()) {
            eprintln!("error: {e}");
            failed = true;
        }
        if let Some(d) = &report.damage {
            eprintln!("error: {}: {d}", file.display());
            failed = true;
        }
        failed |= !report.problems.is_empty();
        reports.push((file.display().to_string(), report));
        pieces.push(PieceInfo::of(file, &rec));
    }
    let (joins, gaps) = piece_joins(&pieces);
    failed |= !joins.is_empty();
    for gap in gaps {
        eprintln!("note: {gap}");
    }
    if json {
        print_per_file_json(&reports, "inspection", Some(&joins))?;
    } else if files.len() > 1 {
        let bytes: u64 = reports.iter().map(|(_, r)| r.size_bytes).sum();
        let messages: u64 = reports.iter().map(|(_, r)| r.messages).sum();
        let episodes: usize = reports.iter().map(|(_, r)| r.episodes.len()).sum();
        let seconds: f64 = reports.iter().map(|(_, r)| r.duration_s).sum();
        println!(
            "\n{} pieces: {bytes} bytes, {messages} messages, {episodes} episodes, \
             {seconds:.2} s of simulated time{}",
            files.len(),
            if joins.is_empty() { ", joined up" } else { "" }
        );
        for p in &joins {
            println!("problem: {p}");
        }
    }
    Ok(if failed {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

pub(super) fn export_cmd(file: &Path, output: &Path) -> anyhow::Result<ExitCode> {
    let rec = Recording::read(file)?;
    if let Some(d) = &rec.damage {
        eprintln!("warning: {}: {d}; exporting what was read", file.display());
    }
    let bag = crate::ros2::bag::export(&rec, &file.display().to_string(), output)
        .map_err(anyhow::Error::msg)?;
    let counts: Vec<String> = bag
        .messages
        .iter()
        .map(|(topic, n)| format!("{topic} {n}"))
        .collect();
    println!(
        "{}: {} steps as a ROS 2 bag ({}) in {}{}",
        file.display(),
        bag.steps,
        counts.join(", "),
        bag.file.display(),
        bag.metadata_yaml
            .map(|m| format!(" (and {})", m.display()))
            .unwrap_or_default()
    );
    Ok(ExitCode::SUCCESS)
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
