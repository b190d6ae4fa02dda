//! Running a sweep's jobs: a pool of worker processes over this machine's cores, or tasks on a
//! Ray cluster through the driver `tools/ray_sweep.py` (embedded; written into the sweep's
//! folder). Both feed one loop that turns each job's output into a result line, so the results
//! file is the same whichever ran them.

use super::{file_sha256, JobCommand, JobResult, ResultsWriter, SweepError};
use crate::sweep::Job;
use std::collections::{BTreeMap, VecDeque};
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The Ray driver, as shipped.
pub const RAY_DRIVER: &str = include_str!("../../tools/ray_sweep.py");

/// Where the jobs run.
#[derive(Debug, Clone)]
pub enum Backend {
    /// Worker processes on this machine.
    Local {
        /// How many run at once.
        workers: usize,
    },
    /// Tasks on a Ray cluster.
    Ray {
        /// The cluster (`auto`, or `HOST:PORT` of its head).
        address: String,
        /// The Python that has Ray (`tools/requirements-ray.txt`).
        python: PathBuf,
        /// CPUs each task asks for.
        cpus_per_job: usize,
    },
}

impl Backend {
    /// The name results carry.
    pub fn name(&self) -> &'static str {
        match self {
            Backend::Local { .. } => "local",
            Backend::Ray { .. } => "ray",
        }
    }
}

/// How to run a sweep.
pub struct RunOptions<'a> {
    /// Where the jobs run.
    pub backend: Backend,
    /// The skyhaul binary the jobs run.
    pub binary: PathBuf,
    /// The sweep's folder.
    pub out: PathBuf,
    /// What the jobs are.
    pub command: JobCommand,
    /// Set (by Ctrl-C) to stop: no new job starts, running ones are asked to stop and are not
    /// counted as done.
    pub stop: &'a AtomicBool,
}

/// Asks a child process to stop (SIGTERM: it finishes its recording and exits).
fn terminate(pid: u32) {
    // SAFETY: kill(2) on a child's pid; no memory is touched.
    unsafe {
        libc::kill(pid as libc::pid_t, libc::SIGTERM);
    }
}

/// What a run did.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct SweepRun {
    /// Finished in this run.
    pub finished: usize,
    /// Jobs that failed, with why (they run again next time).
    pub failed: Vec<String>,
    /// Whether the run was stopped before the end.
    pub interrupted: bool,
}

/// A job's process ended.
struct Ended {
    index: usize,
    /// Exit code (None: killed by a signal, or the Ray task failed).
    rc: Option<i32>,
    stdout: String,
    stderr: String,
    wall_s: f64,
}

/// Runs every job of `jobs` not in `done` (the folder's results file, as `read_results` read
/// it); `on_result` is told of each finished job (for a progress bar).
pub fn run_sweep(
    jobs: &[Job],
    done: &BTreeMap<String, JobResult>,
    opts: &RunOptions,
    on_result: &mut dyn FnMut(&JobResult),
) -> Result<SweepRun, SweepError> {
    let todo: Vec<usize> = (0..jobs.len())
        .filter(|i| !done.contains_key(&jobs[*i].id))
        .collect();
    let mut run = SweepRun::default();
    for dir in ["recordings", "models"] {
        std::fs::create_dir_all(opts.out.join(dir)).map_err(|source| SweepError::Io {
            what: opts.out.join(dir).display().to_string(),
            source,
        })?;
    }
    let mut writer = ResultsWriter::open(&opts.out)?;
    if todo.is_empty() {
        return Ok(run);
    }
    let (tx, rx) = mpsc::channel::<Ended>();
    let mut handle = |ended: Ended, run: &mut SweepRun| -> Result<(), SweepError> {
        let job = &jobs[ended.index];
        match to_result(job, ended, opts) {
            Ok(Some(r)) => {
                writer.write(&r)?;
                run.finished += 1;
                on_result(&r);
            }
            Ok(None) => run.interrupted = true,
            Err(why) => run.failed.push(format!("job {}: {why}", job.id)),
        }
        Ok(())
    };
    match &opts.backend {
        Backend::Local { workers } => {
            let queue = Mutex::new(todo.iter().copied().collect::<VecDeque<usize>>());
            let running: Mutex<BTreeMap<usize, u32>> = Mutex::new(BTreeMap::new());
            // Set when the results cannot be written: nothing more starts.
            let abort = AtomicBool::new(false);
            let mut failure: Option<SweepError> = None;
            std::thread::scope(|scope| {
                for _ in 0..(*workers).max(1) {
                    let tx = tx.clone();
                    let (queue, running, abort) = (&queue, &running, &abort);
                    scope.spawn(move || loop {
                        if opts.stop.load(Ordering::SeqCst) || abort.load(Ordering::SeqCst) {
                            break;
                        }
                        let Some(index) = queue.lock().expect("queue").pop_front() else {
                            break;
                        };
                        let ended = run_local(&opts.binary, index, &jobs[index].args, running);
                        if tx.send(ended).is_err() {
                            break;
                        }
                    });
                }
                drop(tx);
                let mut signalled = std::collections::BTreeSet::new();
                loop {
                    match rx.recv_timeout(Duration::from_millis(100)) {
                        Ok(ended) if failure.is_none() => {
                            if let Err(e) = handle(ended, &mut run) {
                                failure = Some(e);
                                abort.store(true, Ordering::SeqCst);
                            }
                        }
                        Ok(_) | Err(mpsc::RecvTimeoutError::Timeout) => {}
                        Err(mpsc::RecvTimeoutError::Disconnected) => break,
                    }
                    let stopping = opts.stop.load(Ordering::SeqCst) || abort.load(Ordering::SeqCst);
                    if stopping {
                        run.interrupted = true;
                        // The jobs finish their recordings and end as interrupted; a job that
                        // started as the stop came is signalled on the next tick.
                        for pid in running.lock().expect("running").values() {
                            if signalled.insert(*pid) {
                                terminate(*pid);
                            }
                        }
                    }
                }
            });
            if let Some(e) = failure {
                return Err(e);
            }
        }
        Backend::Ray {
            address,
            python,
            cpus_per_job,
        } => {
            let driver = opts.out.join("ray_sweep.py");
            std::fs::write(&driver, RAY_DRIVER).map_err(|source| SweepError::Io {
                what: driver.display().to_string(),
                source,
            })?;
            let mut child = Command::new(python)
                .arg(&driver)
                .args(["--address", address])
                .arg("--binary")
                .arg(&opts.binary)
                .args(["--cpus-per-job", &cpus_per_job.to_string()])
                .stdin(Stdio::piped())
                .stdout(Stdio::piped())
                .stderr(Stdio::inherit())
                .spawn()
                .map_err(|source| SweepError::Io {
                    what: format!("{} (the Ray driver's Python)", python.display()),
                    source,
                })?;
            {
                let mut stdin = child.stdin.take().expect("piped");
                for &i in &todo {
                    let line =
                        serde_json::json!({ "index": i, "job": jobs[i].id, "args": jobs[i].args });
                    writeln!(stdin, "{line}").map_err(|source| SweepError::Io {
                        what: "the Ray driver's input".into(),
                        source,
                    })?;
                }
            }
            let stdout = child.stdout.take().expect("piped");
            let n = jobs.len();
            let reader = std::thread::spawn(move || {
                for line in std::io::BufReader::new(stdout).lines() {
                    let Ok(line) = line else { break };
                    let Ok(v) = serde_json::from_str::<serde_json::Value>(&line) else {
                        continue;
                    };
                    let text = |k: &str| v[k].as_str().unwrap_or_default().to_string();
                    // A line that names no job of this sweep is skipped like one that is not JSON.
                    let Some(index) = v["index"].as_u64().map(|i| i as usize).filter(|i| *i < n)
                    else {
                        continue;
                    };
                    let ended = Ended {
                        index,
                        rc: v["rc"].as_i64().map(|r| r as i32),
                        stdout: text("stdout"),
                        stderr: text("stderr"),
                        wall_s: v["wall_s"].as_f64().unwrap_or(0.0),
                    };
                    if tx.send(ended).is_err() {
                        break;
                    }
                }
            });
            let mut asked_to_stop = false;
            loop {
                match rx.recv_timeout(Duration::from_millis(100)) {
                    Ok(ended) => handle(ended, &mut run)?,
                    Err(mpsc::RecvTimeoutError::Timeout) => {}
                    Err(mpsc::RecvTimeoutError::Disconnected) => break,
                }
                if opts.stop.load(Ordering::SeqCst) && !asked_to_stop {
                    asked_to_stop = true;
                    run.interrupted = true;
                    terminate(child.id());
                }
            }
            let _ = reader.join();
            let status = child.wait().map_err(|source| SweepError::Io {
                what: "the Ray driver".into(),
                source,
            })?;
            if !status.success() && !run.interrupted {
                return Err(SweepError::Other(format!(
                    "the Ray driver stopped ({status}); {} of {} jobs finished — run the sweep again to go on",
                    run.finished,
                    todo.len()
                )));
            }
        }
    }
    if run.finished + run.failed.len() < todo.len() {
        run.interrupted = true;
    }
    Ok(run)
}

/// Runs one job as a child process of this machine.
fn run_local(
    binary: &Path,
    index: usize,
    args: &[String],
    running: &Mutex<BTreeMap<usize, u32>>,
) -> Ended {
    let started = Instant::now();
    let child = Command::new(binary)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn();
    let output = child.and_then(|c| {
        running.lock().expect("running").insert(index, c.id());
        let out = c.wait_with_output();
        running.lock().expect("running").remove(&index);
        out
    });
    match output {
        Ok(o) => Ended {
            index,
            rc: o.status.code(),
            stdout: String::from_utf8_lossy(&o.stdout).into_owned(),
            stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
            wall_s: started.elapsed().as_secs_f64(),
        },
        Err(e) => Ended {
            index,
            rc: None,
            stdout: String::new(),
            stderr: format!("cannot start {}: {e}", binary.display()),
            wall_s: 0.0,
        },
    }
}

/// A job's result from its output: `Ok(None)` when it was interrupted (it runs again next
/// time), an error when it failed.
fn to_result(job: &Job, ended: Ended, opts: &RunOptions) -> Result<Option<JobResult>, String> {
    let stderr_tail = || {
        let lines: Vec<&str> = ended.stderr.lines().rev().take(3).collect();
        lines.into_iter().rev().collect::<Vec<_>>().join(" | ")
    };
    match ended.rc {
        Some(0) => {}
        // Stopped by Ctrl-C or SIGTERM (fly exits 130): not done, it runs again next time.
        _ if opts.stop.load(Ordering::SeqCst) => return Ok(None),
        Some(rc) => return Err(format!("exit code {rc}: {}", stderr_tail())),
        None => return Err(format!("killed: {}", stderr_tail())),
    }
    let last = ended
        .stdout
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .ok_or_else(|| format!("no JSON on its output: {}", stderr_tail()))?;
    let result: serde_json::Value =
        serde_json::from_str(last).map_err(|e| format!("its output is not JSON ({e}): {last}"))?;
    let sha256 = match opts.command {
        JobCommand::Fly => {
            if result["termination"] == "interrupted" {
                return Ok(None);
            }
            result["trace_sha256"]
                .as_str()
                .ok_or("its JSON has no trace_sha256")?
                .to_string()
        }
        JobCommand::Learn => file_sha256(&job.output).map_err(|e| e.to_string())?,
    };
    Ok(Some(JobResult {
        job: job.id.clone(),
        cell: job.cell.clone(),
        seed: job.seed,
        episode: job.episode,
        args: job.args.clone(),
        backend: opts.backend.name().into(),
        wall_s: ended.wall_s,
        sha256,
        result,
    }))
}
