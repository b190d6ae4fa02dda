//! `skyhaul sweep SPEC` (run a sweep, locally or on Ray) and `skyhaul sweep verify DIR [DIR]`.

use super::*;
use crate::sweep::{
    compare_folders, read_results, run_sweep, summarize, verify_folder, Backend, JobResult,
    LoadedSpec, RunOptions,
};

/// Arguments of `skyhaul sweep`.
#[derive(Debug, Clone, clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct SweepArgs {
    /// `verify`: check results instead of running.
    #[command(subcommand)]
    pub verify: Option<SweepCommand>,
    /// The sweep spec (TOML; see `sweeps/`).
    pub spec: Option<PathBuf>,
    /// The sweep's folder (results.jsonl, summary, plot, recordings); default
    /// `sweep-results/<name>`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Worker processes of the local backend (default: one per core).
    #[arg(long)]
    pub workers: Option<usize>,
    /// Run the jobs as tasks on a Ray cluster instead: `auto` or the head's HOST:PORT.
    #[arg(long)]
    pub ray: Option<String>,
    /// The Python that has Ray (`pip install -r tools/requirements-ray.txt`).
    #[arg(long, default_value = "python3")]
    pub python: PathBuf,
    /// Threads of each job (default: the cores shared among the workers).
    #[arg(long)]
    pub threads: Option<usize>,
}

/// `skyhaul sweep verify`.
#[derive(Debug, Clone, Subcommand)]
pub enum SweepCommand {
    /// One folder: every recording gives its result's hash back and replays bit for bit.
    /// Two folders (a local and a Ray run of one spec): the same jobs with the same hashes.
    Verify {
        /// The sweep folder(s).
        #[arg(required = true, num_args = 1..=2)]
        dirs: Vec<PathBuf>,
    },
}

pub(super) fn sweep_cmd(args: SweepArgs) -> anyhow::Result<ExitCode> {
    if let Some(SweepCommand::Verify { dirs }) = &args.verify {
        return verify_cmd(dirs);
    }
    let spec_path = args
        .spec
        .as_ref()
        .ok_or_else(|| anyhow::anyhow!("sweep: give a spec file (or `sweep verify DIR`)"))?;
    let spec = LoadedSpec::from_file(spec_path)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| Path::new("sweep-results").join(&spec.spec.name));
    let out = std::path::absolute(&out)?;
    let cores = crate::nn::cpu::default_threads();
    let workers = args.workers.unwrap_or(cores).max(1);
    let threads = args.threads.unwrap_or((cores / workers).max(1));
    let jobs = spec.jobs(&out, threads);
    check_jobs(&spec, &jobs)?;
    let backend = match &args.ray {
        Some(address) => Backend::Ray {
            address: address.clone(),
            python: args.python.clone(),
            cpus_per_job: threads,
        },
        None => Backend::Local { workers },
    };
    let opts = RunOptions {
        backend,
        binary: std::env::current_exe()?,
        out: out.clone(),
        command: spec.spec.command,
        stop: &INTERRUPTED,
    };
    install_interrupt_handler();
    let (done, unreadable) = read_results(&out)?;
    let already = jobs.iter().filter(|j| done.contains_key(&j.id)).count();
    if unreadable > 0 {
        eprintln!(
            "{}: {unreadable} unreadable line(s) skipped (a kill mid-write?); those jobs run again",
            crate::sweep::results_path(&out).display()
        );
    }
    eprintln!(
        "sweep {}: {} jobs ({} cells), {already} already done, on {} → {}",
        spec.spec.name,
        jobs.len(),
        jobs.iter()
            .map(|j| &j.cell)
            .collect::<std::collections::BTreeSet<_>>()
            .len(),
        match &opts.backend {
            Backend::Local { workers } =>
                format!("{workers} local worker(s) × {threads} thread(s)"),
            Backend::Ray { address, .. } => format!("Ray at {address}"),
        },
        out.display()
    );
    let bar = indicatif::ProgressBar::new((jobs.len() - already) as u64);
    if std::env::var_os("CI").is_some() || !std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} jobs · {elapsed} · eta {eta} {msg}",
        )
        .expect("a valid template"),
    );
    let started = std::time::Instant::now();
    let run = run_sweep(&jobs, &done, &opts, &mut |r: &JobResult| {
        bar.inc(1);
        bar.set_message(crate::sweep::cell_name(&r.cell));
    })?;
    bar.finish_and_clear();
    for f in &run.failed {
        eprintln!("failed: {f}");
    }
    let wall_s = started.elapsed().as_secs_f64();
    // The summary covers the spec's jobs found in the results file, in the spec's order.
    let (done, _) = read_results(&out)?;
    let results: Vec<&JobResult> = jobs.iter().filter_map(|j| done.get(&j.id)).collect();
    let cells = summarize(&results);
    let table = crate::sweep::summary::table(&cells);
    std::fs::write(out.join("summary.md"), &table)?;
    std::fs::write(
        out.join("summary.json"),
        serde_json::to_string_pretty(&serde_json::json!({
            "spec": spec.file,
            "jobs": jobs.len(),
            "finished": results.len(),
            "cells": cells,
        }))?,
    )?;
    let plot = out.join("summary.svg");
    if let Err(e) = crate::sweep::summary::plot(&cells, &spec.spec.name, &plot) {
        eprintln!("no plot: {e}");
    }
    println!("{table}");
    eprintln!(
        "{} of {} jobs finished in this run ({:.1} s wall), {} in all; results {}, plot {}",
        run.finished,
        jobs.len() - already,
        wall_s,
        results.len(),
        crate::sweep::results_path(&out).display(),
        plot.display()
    );
    if run.interrupted {
        eprintln!("stopped: run the same command again to go on (finished jobs are kept)");
        return Ok(ExitCode::from(130));
    }
    Ok(if run.failed.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

/// Every job's command line is one skyhaul accepts and its scenario (file and `--set`
/// overrides) loads; a bad flag is reported at its line.
fn check_jobs(spec: &LoadedSpec, jobs: &[crate::sweep::Job]) -> anyhow::Result<()> {
    let mut scenarios_seen = std::collections::BTreeSet::new();
    let mut scenario_of = |cli: Cli| -> Result<(), (String, String)> {
        let (scenario, duration) = match cli.command {
            Some(Command::Fly(a)) => (a.scenario, a.duration),
            Some(Command::Learn(a)) => (a.scenario, a.episode_s),
            _ => return Ok(()),
        };
        if !scenarios_seen.insert(format!("{scenario:?} {duration:?}")) {
            return Ok(());
        }
        load_scenario_with_duration(&scenario, duration, "--duration")
            .map(|_| ())
            .map_err(|e| {
                let key = match e.downcast_ref::<crate::scenario::ScenarioError>() {
                    Some(crate::scenario::ScenarioError::Override { assignment, .. }) => {
                        let field = assignment.split('=').next().unwrap_or_default();
                        format!("set.{field}")
                    }
                    _ => "scenario".into(),
                };
                (key, format!("{e:#}"))
            })
    };
    let parse = |args: &[String]| {
        Cli::try_parse_from(std::iter::once("skyhaul".to_string()).chain(args.iter().cloned()))
            .map_err(|e| {
                e.to_string()
                    .lines()
                    .next()
                    .unwrap_or_default()
                    .trim_start_matches("error: ")
                    .to_string()
            })
    };
    let spec_keys = || {
        let s = &spec.spec;
        let listed = s.cells.iter().enumerate().flat_map(|(i, c)| {
            c.keys()
                .map(move |k| (format!("cells[{i}].{k}"), k.clone()))
        });
        s.fixed
            .keys()
            .map(|k| (format!("fixed.{k}"), k.clone()))
            .chain(s.grid.keys().map(|k| (format!("grid.{k}"), k.clone())))
            .chain(listed)
            .collect::<Vec<_>>()
    };
    for job in jobs {
        // The spec's field at fault when one can be named, else the job's command line.
        let (field, why) = match parse(&job.args) {
            Ok(cli) => match scenario_of(cli) {
                Ok(()) => continue,
                Err((key, why)) => (spec_keys().into_iter().find(|(_, k)| *k == key), why),
            },
            Err(why) => (
                spec_keys().into_iter().find(|(_, key)| {
                    why.contains(&format!("'--{key}'")) || why.contains(&format!("'--{key} "))
                }),
                why,
            ),
        };
        if let Some((field, _)) = field {
            return Err(spec.error(&field, why).into());
        }
        anyhow::bail!(
            "{}: job {} (`skyhaul {}`): {why}",
            spec.file,
            job.id,
            job.args.join(" ")
        );
    }
    Ok(())
}

fn verify_cmd(dirs: &[PathBuf]) -> anyhow::Result<ExitCode> {
    let v = match dirs {
        [one] => verify_folder(one)?,
        [a, b] => compare_folders(a, b)?,
        _ => anyhow::bail!("sweep verify: one or two folders"),
    };
    for p in &v.problems {
        eprintln!("{p}");
    }
    let what = if dirs.len() == 1 {
        "recordings and models give their hashes back, the recordings replay bit for bit"
    } else {
        "jobs have the same hashes in both"
    };
    if v.problems.is_empty() && v.checked > 0 {
        println!("{} results checked: all {what}", v.checked);
        Ok(ExitCode::SUCCESS)
    } else if v.checked == 0 {
        eprintln!("no results found in {}", dirs[0].display());
        Ok(ExitCode::from(1))
    } else {
        println!(
            "{} results checked, {} problem(s)",
            v.checked,
            v.problems.len()
        );
        Ok(ExitCode::from(1))
    }
}
