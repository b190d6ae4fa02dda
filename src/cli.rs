//! The command line: `skyhaul` and its subcommands.

use crate::bench::bench_simulation;
use crate::control::team::TeamController;
use crate::control::Controller;
use crate::episode::{episode_seed, run_episode, EpisodeSummary};
use crate::scenario::Scenario;
use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

/// skyhaul: a team of quadrotors carries a cable-suspended payload.
#[derive(Debug, Parser)]
#[command(name = "skyhaul", version, about)]
pub struct Cli {
    /// What to do; without one, a headless PID flight of the embedded default scenario.
    #[command(subcommand)]
    pub command: Option<Command>,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Fly episodes headless and print one summary per episode.
    Fly(FlyArgs),
    /// Measure simulation speed (steps per second, real-time factor) for 1, 3 and 8 drones.
    Bench(BenchArgs),
    /// Check scenario files and report the first problem of each.
    Check {
        /// Scenario files.
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
}

/// Which controller flies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ControllerKind {
    /// Leader PID to the waypoint, followers in formation.
    Pid,
}

/// Arguments of `skyhaul fly`.
#[derive(Debug, clap::Args)]
pub struct FlyArgs {
    /// Scenario file (TOML); default: the embedded default scenario.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Controller.
    #[arg(long, value_enum, default_value = "pid")]
    pub controller: ControllerKind,
    /// Number of episodes.
    #[arg(long, default_value_t = 1)]
    pub episodes: u64,
    /// Base seed (episode k uses seed + k); default: the scenario's `seeds.base`.
    #[arg(long)]
    pub seed: Option<u64>,
    /// One JSON object per episode on stdout instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `skyhaul bench`.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
    /// Simulated seconds flown per team size.
    #[arg(long, default_value_t = 120.0)]
    pub sim_seconds: f64,
}

/// Runs the command line; errors are printed and give a non-zero exit.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        None => {
            eprintln!("skyhaul {}: headless PID flight of the embedded default scenario (see `skyhaul --help`)", crate::VERSION);
            fly(FlyArgs {
                scenario: None,
                controller: ControllerKind::Pid,
                episodes: 3,
                seed: None,
                json: false,
            })
        }
        Some(Command::Fly(args)) => fly(args),
        Some(Command::Bench(args)) => bench(args),
        Some(Command::Check { files }) => check(&files),
    }
}

/// Loads the scenario named on the command line, or the embedded default.
pub fn load_scenario(path: Option<&PathBuf>) -> anyhow::Result<Scenario> {
    match path {
        Some(p) => Ok(Scenario::from_file(p)?),
        None => Ok(Scenario::embedded_default()),
    }
}

fn fly(args: FlyArgs) -> anyhow::Result<ExitCode> {
    let scenario = load_scenario(args.scenario.as_ref())?;
    let base_seed = args.seed.unwrap_or(scenario.seeds.base);
    let mut controller: Box<dyn Controller> = match args.controller {
        ControllerKind::Pid => Box::new(TeamController::new(&scenario)),
    };
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    if !args.json {
        writeln!(
            out,
            "scenario {} ({} drones), controller {}",
            scenario.name,
            scenario.team.drones,
            controller.name()
        )?;
        writeln!(out, "{}", table_header())?;
    }
    let mut summaries = Vec::new();
    for episode in 0..args.episodes {
        let seed = episode_seed(base_seed, episode);
        let summary = run_episode(&scenario, controller.as_mut(), episode, seed, &mut |_| {})
            .with_context(|| format!("episode {episode}"))?;
        if args.json {
            writeln!(out, "{}", serde_json::to_string(&summary)?)?;
        } else {
            writeln!(out, "{}", table_row(&summary))?;
        }
        out.flush()?;
        summaries.push(summary);
    }
    if !args.json && !summaries.is_empty() {
        let n = summaries.len() as f32;
        let ok = summaries.iter().filter(|s| s.success).count();
        let mean_err = summaries
            .iter()
            .map(|s| s.final_payload_error_m)
            .sum::<f32>()
            / n;
        let max_swing = summaries
            .iter()
            .map(|s| s.max_swing_deg)
            .fold(0.0, f32::max);
        writeln!(
            out,
            "success {ok}/{} · mean final error {mean_err:.3} m · max swing {max_swing:.1}°",
            summaries.len()
        )?;
    }
    Ok(ExitCode::SUCCESS)
}

fn table_header() -> String {
    format!(
        "{:>4} {:>6} {:>7} {:>10} {:>9} {:>11} {:>9} {:>6} {:>7}  {}",
        "ep",
        "seed",
        "success",
        "final_err",
        "max_swing",
        "formation",
        "return",
        "steps",
        "time_s",
        "termination"
    )
}

fn table_row(s: &EpisodeSummary) -> String {
    format!(
        "{:>4} {:>6} {:>7} {:>8.3} m {:>7.1} ° {:>9.3} m {:>9.2} {:>6} {:>7.2}  {}",
        s.episode,
        s.seed,
        if s.success { "yes" } else { "no" },
        s.final_payload_error_m,
        s.max_swing_deg,
        s.mean_formation_error_m,
        s.return_,
        s.steps,
        s.sim_time_s,
        s.termination
    )
}

fn bench(args: BenchArgs) -> anyhow::Result<ExitCode> {
    let base = Scenario::embedded_default();
    let mut results = Vec::new();
    for drones in [1, 3, 8] {
        let r = bench_simulation(&base, drones, args.sim_seconds)?;
        if !args.json {
            println!(
                "{} drones: {:.0} physics steps/s, {:.0}× real time ({:.1} s simulated in {:.2} s)",
                r.drones, r.physics_steps_per_s, r.realtime_factor, r.sim_time_s, r.wall_time_s
            );
        }
        results.push(r);
    }
    if args.json {
        let profile = if cfg!(debug_assertions) {
            "debug"
        } else {
            "release"
        };
        let doc = serde_json::json!({ "bench": "simulation", "profile": profile, "threads": 1, "results": results });
        println!("{}", serde_json::to_string_pretty(&doc)?);
    }
    Ok(ExitCode::SUCCESS)
}

fn check(files: &[PathBuf]) -> anyhow::Result<ExitCode> {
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
