//! Sweeps: many ordinary skyhaul jobs (a grid over scenarios, controllers, planner and reward
//! flags, seeds, or `learn` runs) run by a pool of worker processes on this machine or as tasks
//! on a Ray cluster, their JSON collected into one results file (JSON lines), summarized per
//! grid cell and plotted. A job already in the results file is not run again, so a stopped
//! sweep resumes; every result carries the SHA-256 of what the job produced (the episode's
//! trace, or the model file), so two runs of one spec can be checked against each other.

pub mod run;
pub mod spec;
pub mod summary;

pub use run::{run_sweep, Backend, RunOptions, SweepRun};
pub use spec::{Job, JobCommand, LoadedSpec, SweepSpec};
pub use summary::{summarize, CellSummary};

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

/// What can go wrong in a sweep.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// The spec is malformed.
    #[error("{file}:{line}: {message}")]
    Spec {
        /// The spec file.
        file: String,
        /// The line of the field at fault.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A file or process could not be used.
    #[error("{what}: {source}")]
    Io {
        /// Which.
        what: String,
        /// Why.
        source: std::io::Error,
    },
    /// Anything else, said in words (a job's output that is not its JSON, a Ray driver that
    /// stopped, a plot that could not be drawn).
    #[error("{0}")]
    Other(String),
}

/// One finished job: a line of `results.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobResult {
    /// The job's stable name.
    pub job: String,
    /// Its cell (the swept flags' values).
    pub cell: BTreeMap<String, String>,
    /// Its seed.
    pub seed: u64,
    /// fly: the episode of the run it flew.
    pub episode: Option<u64>,
    /// The command line after `skyhaul`.
    pub args: Vec<String>,
    /// Where it ran: `local` or `ray`.
    pub backend: String,
    /// Wall time of the job, s.
    pub wall_s: f64,
    /// SHA-256 of what it produced: the episode's trace (`fly --json`'s `trace_sha256`) or the
    /// model file.
    pub sha256: String,
    /// The job's own JSON: fly's episode summary, or learn's last iteration report.
    pub result: serde_json::Value,
}

/// The results file of a sweep folder.
pub fn results_path(out: &Path) -> std::path::PathBuf {
    out.join("results.jsonl")
}

/// The results a folder holds, by job (a line cut short by a kill is skipped, counted in the
/// second value).
pub fn read_results(out: &Path) -> Result<(BTreeMap<String, JobResult>, usize), SweepError> {
    let path = results_path(out);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
        Err(source) => {
            return Err(SweepError::Io {
                what: path.display().to_string(),
                source,
            })
        }
    };
    let mut results = BTreeMap::new();
    let mut unreadable = 0;
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        match serde_json::from_str::<JobResult>(line) {
            Ok(r) => {
                results.insert(r.job.clone(), r);
            }
            Err(_) => unreadable += 1,
        }
    }
    Ok((results, unreadable))
}

/// Appends results to a folder's file, one whole line per result, flushed at once.
pub struct ResultsWriter {
    file: std::fs::File,
    path: String,
}

impl ResultsWriter {
    /// Opens (or creates) the folder's results file for appending; a last line cut short by a
    /// kill is ended first, so the next result starts a line of its own.
    pub fn open(out: &Path) -> Result<ResultsWriter, SweepError> {
        let path = results_path(out);
        let what = path.display().to_string();
        let io = |source| SweepError::Io {
            what: what.clone(),
            source,
        };
        std::fs::create_dir_all(out).map_err(io)?;
        let ends_mid_line = std::fs::read(&path)
            .map(|b| b.last().is_some_and(|c| *c != b'\n'))
            .unwrap_or(false);
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(io)?;
        if ends_mid_line {
            file.write_all(b"\n").map_err(io)?;
        }
        Ok(ResultsWriter { file, path: what })
    }

    /// Appends one result.
    pub fn write(&mut self, r: &JobResult) -> Result<(), SweepError> {
        let mut line = serde_json::to_string(r).map_err(|e| SweepError::Other(e.to_string()))?;
        line.push('\n');
        self.file
            .write_all(line.as_bytes())
            .and_then(|_| self.file.flush())
            .map_err(|source| SweepError::Io {
                what: self.path.clone(),
                source,
            })
    }
}

/// SHA-256 of bytes, as 64 hex digits.
pub fn bytes_sha256(bytes: &[u8]) -> String {
    use sha2::{Digest, Sha256};
    crate::record::digest::hex(&Sha256::digest(bytes))
}

/// SHA-256 of a file, as 64 hex digits.
pub fn file_sha256(path: &Path) -> Result<String, SweepError> {
    std::fs::read(path)
        .map(|bytes| bytes_sha256(&bytes))
        .map_err(|source| SweepError::Io {
            what: path.display().to_string(),
            source,
        })
}

/// What `sweep verify` found.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Verification {
    /// Results checked.
    pub checked: usize,
    /// What does not agree, one line each.
    pub problems: Vec<String>,
}

/// Checks a sweep folder against itself: every fly result's recording gives its trace hash
/// back and replays bit for bit; every learn result's model file has its hash.
pub fn verify_folder(out: &Path) -> Result<Verification, SweepError> {
    let (results, unreadable) = read_results(out)?;
    let mut v = Verification::default();
    if unreadable > 0 {
        v.problems.push(format!(
            "{unreadable} line(s) of the results file cannot be read"
        ));
    }
    for r in results.values() {
        v.checked += 1;
        let problem = match r.episode {
            Some(episode) => verify_recording(out, r, episode),
            None => {
                let model = out.join("models").join(format!("{}.safetensors", r.job));
                match file_sha256(&model) {
                    Ok(h) if h == r.sha256 => None,
                    Ok(h) => Some(format!("model hash {h}, the result says {}", r.sha256)),
                    Err(e) => Some(e.to_string()),
                }
            }
        };
        if let Some(p) = problem {
            v.problems.push(format!("job {}: {p}", r.job));
        }
    }
    Ok(v)
}

fn verify_recording(out: &Path, r: &JobResult, episode: u64) -> Option<String> {
    let path = out.join("recordings").join(format!("{}.mcap", r.job));
    let rec = match crate::record::Recording::read(&path) {
        Ok(rec) => rec,
        Err(e) => return Some(e.to_string()),
    };
    match crate::record::digest::TraceDigest::of_recording(&rec, episode) {
        Ok(Some(h)) if h == r.sha256 => {}
        Ok(Some(h)) => {
            return Some(format!(
                "recording's trace {h}, the result says {}",
                r.sha256
            ))
        }
        Ok(None) => return Some(format!("the recording has no step of episode {episode}")),
        Err(e) => return Some(e),
    }
    match crate::session::replay(&rec, &path.display().to_string(), false) {
        Ok(o) => o
            .first_difference
            .map(|d| format!("the recording does not replay: {d}")),
        Err(e) => Some(e.to_string()),
    }
}

/// Checks two sweep folders of one spec against each other: the same jobs, with the same
/// hashes.
pub fn compare_folders(a: &Path, b: &Path) -> Result<Verification, SweepError> {
    let (ra, _) = read_results(a)?;
    let (rb, _) = read_results(b)?;
    let mut v = Verification::default();
    for (job, x) in &ra {
        v.checked += 1;
        match rb.get(job) {
            Some(y) if y.sha256 == x.sha256 => {}
            Some(y) => v.problems.push(format!(
                "job {job} ({}): {} in {}, {} in {}",
                cell_label(&x.cell, x.seed, x.episode),
                x.sha256,
                a.display(),
                y.sha256,
                b.display()
            )),
            None => v
                .problems
                .push(format!("job {job}: only in {}", a.display())),
        }
    }
    for job in rb.keys().filter(|j| !ra.contains_key(*j)) {
        v.problems
            .push(format!("job {job}: only in {}", b.display()));
    }
    Ok(v)
}

/// A cell's label: `controller=mpc residual-tilt=0.01` (or `all` for a sweep without a grid).
pub fn cell_name(cell: &BTreeMap<String, String>) -> String {
    if cell.is_empty() {
        return "all".into();
    }
    cell.iter()
        .map(|(k, v)| format!("{k}={v}"))
        .collect::<Vec<_>>()
        .join(" ")
}

fn cell_label(cell: &BTreeMap<String, String>, seed: u64, episode: Option<u64>) -> String {
    match episode {
        Some(e) => format!("{}, seed {seed}, episode {e}", cell_name(cell)),
        None => format!("{}, seed {seed}", cell_name(cell)),
    }
}
