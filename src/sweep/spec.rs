//! A sweep's spec (TOML) and the jobs it expands to: every cell of the grid (the cartesian
//! product of its value lists) times every episode (fly) or seed (learn).

use super::SweepError;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// What each job runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum JobCommand {
    /// `skyhaul fly`: one episode per job.
    #[default]
    Fly,
    /// `skyhaul learn`: one model per job.
    Learn,
}

/// A sweep spec as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepSpec {
    /// The sweep's name (its default results folder).
    pub name: String,
    /// What it is for.
    #[serde(default)]
    pub description: String,
    /// `fly` (default) or `learn`.
    #[serde(default)]
    pub command: JobCommand,
    /// fly: the run's base seed; job k flies episode k of `fly --seed SEED` alone.
    pub seed: Option<u64>,
    /// fly: episodes (jobs) per cell.
    pub episodes: Option<u64>,
    /// learn: one job per seed.
    pub seeds: Option<Vec<u64>>,
    /// Flags every job gets (`name = value`, the name without `--`; `true` is a bare flag).
    #[serde(default)]
    pub fixed: BTreeMap<String, toml::Value>,
    /// The swept flags: each a list of values; the cells are every combination.
    #[serde(default)]
    pub grid: BTreeMap<String, Vec<toml::Value>>,
    /// A list of cells given one by one (`[[cells]]`, each a table of flags), for settings that
    /// go together; with a grid too, every listed cell is crossed with every grid cell.
    #[serde(default)]
    pub cells: Vec<BTreeMap<String, toml::Value>>,
}

/// One job: an ordinary skyhaul command line.
#[derive(Debug, Clone, PartialEq)]
pub struct Job {
    /// Stable name: a hash of what decides its result (not of where it writes).
    pub id: String,
    /// The cell: each swept flag's value, as written on the command line.
    pub cell: BTreeMap<String, String>,
    /// The seed (fly: the run's base seed; learn: the job's).
    pub seed: u64,
    /// fly: the episode of the run it flies.
    pub episode: Option<u64>,
    /// The arguments after `skyhaul`.
    pub args: Vec<String>,
    /// What it writes: its recording (fly) or its model (learn).
    pub output: PathBuf,
}

/// Flags the sweep sets itself.
const RESERVED: [&str; 10] = [
    "json",
    "no-zenoh",
    "record",
    "no-record",
    "seed",
    "first-episode",
    "episodes",
    "output",
    "o",
    "threads",
];

/// Whether the sweep sets this flag itself for each job.
fn is_reserved(key: &str) -> bool {
    RESERVED.contains(&key) || key.starts_with("set.seeds.")
}

/// A spec read from a file, with its text (errors name its lines).
#[derive(Debug, Clone)]
pub struct LoadedSpec {
    /// The spec.
    pub spec: SweepSpec,
    /// Its file.
    pub file: String,
    text: String,
}

impl LoadedSpec {
    /// Reads and checks a spec.
    pub fn from_file(path: &Path) -> Result<LoadedSpec, SweepError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| SweepError::Io {
            what: file.clone(),
            source: e,
        })?;
        LoadedSpec::from_str(&text, &file)
    }

    /// Parses and checks spec text; `file` names it in errors.
    pub fn from_str(text: &str, file: &str) -> Result<LoadedSpec, SweepError> {
        let spec: SweepSpec = toml::from_str(text).map_err(|e| {
            let line = e
                .span()
                .map(|s| crate::scenario::line_column(text, s.start).0)
                .unwrap_or(1);
            SweepError::Spec {
                file: file.into(),
                line,
                message: e.message().trim().to_string(),
            }
        })?;
        let loaded = LoadedSpec {
            spec,
            file: file.into(),
            text: text.into(),
        };
        loaded.check()?;
        Ok(loaded)
    }

    /// An error about `field` (dotted, as `grid.controller`), at its line.
    pub fn error(&self, field: &str, message: String) -> SweepError {
        SweepError::Spec {
            file: self.file.clone(),
            // `grid.set.reward.swing_weight`: the key is `set.reward.swing_weight`.
            line: match field.split_once('.') {
                Some((table, key)) => crate::scenario::find_path_line(&self.text, &[table, key]),
                None => crate::scenario::find_path_line(&self.text, &[field]),
            }
            .max(1),
            message: format!("`{field}`: {message}"),
        }
    }

    fn check(&self) -> Result<(), SweepError> {
        let s = &self.spec;
        if s.name.is_empty() || s.name.contains(['/', '\\']) || s.name.starts_with('.') {
            return Err(self.error("name", "must be a plain file name".into()));
        }
        match s.command {
            JobCommand::Fly => {
                if s.seeds.is_some() {
                    return Err(self.error(
                        "seeds",
                        "is for learn; fly sweeps use `seed` and `episodes`".into(),
                    ));
                }
                if s.episodes.is_none_or(|n| n == 0) {
                    return Err(self.error(
                        "episodes",
                        "a fly sweep needs `episodes` ≥ 1 (jobs per cell)".into(),
                    ));
                }
            }
            JobCommand::Learn => {
                if s.seed.is_some() || s.episodes.is_some() {
                    let field = if s.seed.is_some() { "seed" } else { "episodes" };
                    return Err(
                        self.error(field, "is for fly; learn sweeps use `seeds = [...]`".into())
                    );
                }
                if s.seeds.as_ref().is_none_or(|v| v.is_empty()) {
                    return Err(
                        self.error("seeds", "a learn sweep needs `seeds` (one job each)".into())
                    );
                }
            }
        }
        for (table, keys) in [
            ("fixed", s.fixed.keys().collect::<Vec<_>>()),
            ("grid", s.grid.keys().collect()),
        ] {
            for key in keys {
                let field = format!("{table}.{key}");
                if is_reserved(key) {
                    return Err(self.error(&field, "is set by the sweep for each job".into()));
                }
                if key.starts_with('-') || key.is_empty() {
                    return Err(self.error(&field, "write the flag's name without dashes".into()));
                }
                if table == "grid" && s.fixed.contains_key(key) {
                    return Err(self.error(&field, "is also in [fixed]".into()));
                }
            }
        }
        for (key, value) in &s.fixed {
            flag_value(value).map_err(|m| self.error(&format!("fixed.{key}"), m))?;
        }
        for (i, cell) in s.cells.iter().enumerate() {
            if s.cells[..i].contains(cell) {
                return Err(self.error(&format!("cells[{i}]"), "lists the same cell twice".into()));
            }
            for (key, value) in cell {
                let field = format!("cells[{i}].{key}");
                let problem = if is_reserved(key) {
                    Some("is set by the sweep for each job".to_string())
                } else if s.fixed.contains_key(key) || s.grid.contains_key(key) {
                    Some("is also in [fixed] or [grid]".into())
                } else {
                    flag_value(value).err()
                };
                if let Some(m) = problem {
                    return Err(self.error(&field, m));
                }
            }
        }
        for (key, values) in &s.grid {
            let field = format!("grid.{key}");
            if values.is_empty() {
                return Err(self.error(&field, "an empty list sweeps nothing".into()));
            }
            let mut seen = std::collections::BTreeSet::new();
            for v in values {
                let shown = flag_value(v).map_err(|m| self.error(&field, m))?;
                if !seen.insert(shown.clone()) {
                    return Err(self.error(&field, format!("lists {shown:?} twice")));
                }
            }
        }
        Ok(())
    }

    /// The jobs, cell by cell in the grid's order (keys sorted, values as listed), then by
    /// episode or seed. Fly jobs record to `out/recordings/`, learn jobs write `out/models/`;
    /// every job runs on `threads` threads (its result does not depend on it).
    pub fn jobs(&self, out: &Path, threads: usize) -> Vec<Job> {
        let s = &self.spec;
        let listed = |c: &BTreeMap<String, toml::Value>| -> BTreeMap<String, String> {
            c.iter()
                .map(|(k, v)| (k.clone(), flag_value(v).expect("checked")))
                .collect()
        };
        let mut cells: Vec<BTreeMap<String, String>> = if s.cells.is_empty() {
            vec![BTreeMap::new()]
        } else {
            s.cells.iter().map(listed).collect()
        };
        for (key, values) in &s.grid {
            cells = cells
                .into_iter()
                .flat_map(|cell| {
                    values.iter().map(move |v| {
                        let mut c = cell.clone();
                        c.insert(key.clone(), flag_value(v).expect("checked"));
                        c
                    })
                })
                .collect();
        }
        let fixed = listed(&s.fixed);
        // Files the jobs read: by their full path (a Ray worker starts elsewhere), and their
        // contents go into a job's name, so that an edited scenario or model runs again.
        let file_flag = |k: &str| {
            matches!(
                k,
                "scenario" | "model" | "script" | "data" | "from-recording"
            )
        };
        let resolve = |flags: &mut BTreeMap<String, String>| -> BTreeMap<String, String> {
            let mut contents = BTreeMap::new();
            for (k, v) in flags.iter_mut() {
                if file_flag(k) {
                    let path = std::path::absolute(v.as_str())
                        .unwrap_or_else(|_| PathBuf::from(v.as_str()));
                    let hash = super::file_sha256(&path).unwrap_or_else(|_| "unreadable".into());
                    contents.insert(k.clone(), hash);
                    *v = path.display().to_string();
                }
            }
            contents
        };
        let mut jobs = Vec::new();
        for cell in cells {
            // As written (for the job's name), then with full paths (for its command line).
            let written = cell_and_fixed(&fixed, &cell);
            let mut flags = written.clone();
            let contents = resolve(&mut flags);
            let runs: Vec<(u64, Option<u64>)> = match s.command {
                JobCommand::Fly => {
                    let seed = s
                        .seed
                        .unwrap_or(crate::scenario::Scenario::default().seeds.base);
                    (0..s.episodes.unwrap_or(0))
                        .map(|k| (seed, Some(k)))
                        .collect()
                }
                JobCommand::Learn => s.seeds.iter().flatten().map(|seed| (*seed, None)).collect(),
            };
            for (seed, episode) in runs {
                let id = job_id(s.command, seed, episode, &written, &contents);
                let (mut args, output) = match s.command {
                    JobCommand::Fly => {
                        let output = out.join("recordings").join(format!("{id}.mcap"));
                        let args = vec![
                            "fly".to_string(),
                            "--json".into(),
                            "--no-zenoh".into(),
                            "--record".into(),
                            output.display().to_string(),
                            "--seed".into(),
                            seed.to_string(),
                            "--first-episode".into(),
                            episode.unwrap_or(0).to_string(),
                            "--episodes".into(),
                            "1".into(),
                        ];
                        (args, output)
                    }
                    JobCommand::Learn => {
                        let output = out.join("models").join(format!("{id}.safetensors"));
                        let args = vec![
                            "learn".to_string(),
                            "--seed".into(),
                            seed.to_string(),
                            "--output".into(),
                            output.display().to_string(),
                        ];
                        (args, output)
                    }
                };
                args.extend(["--threads".into(), threads.to_string()]);
                for (k, v) in &flags {
                    if let Some(field) = k.strip_prefix("set.") {
                        args.extend(["--set".into(), format!("{field}={v}")]);
                        continue;
                    }
                    match v.as_str() {
                        "true" => args.push(format!("--{k}")),
                        "false" => {}
                        _ => args.extend([format!("--{k}"), v.clone()]),
                    }
                }
                jobs.push(Job {
                    id,
                    cell: cell.clone(),
                    seed,
                    episode,
                    args,
                    output,
                });
            }
        }
        jobs
    }
}

/// A flag's value as the command line spells it.
fn flag_value(v: &toml::Value) -> Result<String, String> {
    match v {
        toml::Value::String(s) => Ok(s.clone()),
        toml::Value::Integer(i) => Ok(i.to_string()),
        // Rust's shortest round-trip form: `0.01`, not `0.01000000`.
        toml::Value::Float(f) => Ok(f.to_string()),
        toml::Value::Boolean(b) => Ok(b.to_string()),
        other => Err(format!(
            "a flag's value is a string, number or boolean, not {}",
            other.type_str()
        )),
    }
}

/// The flags as the spec writes them (paths as given: the same spec names the same jobs
/// wherever it runs).
fn cell_and_fixed(
    fixed: &BTreeMap<String, String>,
    cell: &BTreeMap<String, String>,
) -> BTreeMap<String, String> {
    let mut flags = fixed.clone();
    flags.extend(cell.clone());
    flags
}

/// The job's stable name: what decides its result (command, seed, episode, flags, the
/// contents of the files it reads), hashed.
fn job_id(
    command: JobCommand,
    seed: u64,
    episode: Option<u64>,
    flags: &BTreeMap<String, String>,
    file_contents: &BTreeMap<String, String>,
) -> String {
    use sha2::{Digest, Sha256};
    let mut key = serde_json::json!({
        "command": format!("{command:?}"),
        "seed": seed,
        "episode": episode,
        "flags": flags,
    });
    if !file_contents.is_empty() {
        key["files"] = serde_json::json!(file_contents);
    }
    let hash = Sha256::digest(key.to_string().as_bytes());
    hash.iter().take(8).map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const SPEC: &str = r#"
name = "t"
seed = 9001
episodes = 2
[fixed]
duration = 5
[grid]
controller = ["mpc", "pid"]
"residual-tilt" = [0.0, 0.01]
"#;

    #[test]
    fn a_grid_expands_to_every_cell_and_episode() {
        let spec = LoadedSpec::from_str(SPEC, "t.toml").unwrap();
        let jobs = spec.jobs(Path::new("/out"), 1);
        assert_eq!(jobs.len(), 2 * 2 * 2);
        let ids: std::collections::BTreeSet<&str> = jobs.iter().map(|j| j.id.as_str()).collect();
        assert_eq!(ids.len(), jobs.len(), "ids are unique");
        let j = &jobs[1];
        assert_eq!(j.episode, Some(1));
        assert_eq!(j.cell["controller"], "mpc");
        assert_eq!(j.cell["residual-tilt"], "0");
        let args = j.args.join(" ");
        assert!(
            args.contains("--seed 9001 --first-episode 1 --episodes 1")
                && args.contains("--controller mpc")
                && args.contains("--duration 5")
                && args.contains("--residual-tilt 0"),
            "{args}"
        );
        // Where it writes and how many threads do not change its name.
        assert_eq!(spec.jobs(Path::new("/elsewhere"), 4)[1].id, j.id);
    }

    #[test]
    fn listed_cells_cross_the_grid_and_set_scenario_fields() {
        let text = r#"
name = "t"
episodes = 1
[[cells]]
scenario = "a.toml"
"set.reward.swing_weight" = 0.2
[[cells]]
scenario = "b.toml"
[grid]
controller = ["mpc", "pid"]
"#;
        let jobs = LoadedSpec::from_str(text, "t.toml")
            .unwrap()
            .jobs(Path::new("/o"), 1);
        assert_eq!(jobs.len(), 4);
        let args = jobs[0].args.join(" ");
        // File flags go by their full path (a Ray worker starts elsewhere).
        let a = std::path::absolute("a.toml").unwrap();
        assert!(
            args.contains(&format!("--scenario {}", a.display()))
                && args.contains("--set reward.swing_weight=0.2"),
            "{args}"
        );
        assert!(!jobs[2].args.join(" ").contains("--set"));
        assert_eq!(
            jobs[3].cell["scenario"], "b.toml",
            "the cell as the spec writes it"
        );
        // A file's contents are part of a job's name: an edited scenario runs again.
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("s.toml");
        let spec_text = format!(
            "name = \"t\"\nepisodes = 1\n[fixed]\nscenario = {:?}\n",
            file.display().to_string()
        );
        std::fs::write(&file, "name = \"a\"\n").unwrap();
        let spec = LoadedSpec::from_str(&spec_text, "t.toml").unwrap();
        let before = spec.jobs(Path::new("/o"), 1)[0].id.clone();
        std::fs::write(&file, "name = \"b\"\n").unwrap();
        assert_ne!(spec.jobs(Path::new("/o"), 1)[0].id, before);
        let twice =
            "name = \"t\"\nepisodes = 1\n[[cells]]\nduration = 2\n[[cells]]\nduration = 2\n";
        let e = LoadedSpec::from_str(twice, "t.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("the same cell twice"), "{e}");
        assert_eq!(jobs[3].cell["controller"], "pid");
    }

    #[test]
    fn spec_errors_name_the_field_and_line() {
        let bad = |text: &str| {
            LoadedSpec::from_str(text, "s.toml")
                .unwrap_err()
                .to_string()
        };
        let e = bad("name = \"t\"\nepisodes = 2\n[grid]\nseed = [1, 2]\n");
        assert!(
            e.starts_with("s.toml:4: `grid.seed`: is set by the sweep"),
            "{e}"
        );
        let e = bad("name = \"t\"\nepisodes = 2\n[grid]\ncontroller = []\n");
        assert!(
            e.starts_with("s.toml:4: `grid.controller`: an empty list"),
            "{e}"
        );
        let e = bad("name = \"t\"\nepisodes = 2\nsweep = 1\n");
        assert!(
            e.starts_with("s.toml:3:") && e.contains("unknown field `sweep`"),
            "{e}"
        );
        let e = bad("name = \"t\"\n");
        assert!(e.contains("`episodes`"), "{e}");
        let e = bad("name = \"t\"\ncommand = \"learn\"\nseeds = [1]\n[fixed]\nx = [1]\n");
        assert!(e.starts_with("s.toml:5: `fixed.x`: a flag's value"), "{e}");
    }
}
