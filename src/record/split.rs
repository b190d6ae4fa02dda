//! Split recordings: when a session's recording goes on in a new file, and what the pieces
//! are called.

use std::path::{Path, PathBuf};

/// When a session's recording goes on in a new file (`--record-split-s`, `--record-split-mb`,
/// `--record-keep`). A split comes at the first episode boundary after a limit, so every piece
/// holds whole episodes and replays alone: each has the session's metadata (with its `piece`
/// number and the planner flying at its start) and every model attached so far.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SplitPolicy {
    /// A new piece after this much simulated time in the current one, s (the time its messages
    /// are logged at, as rosbag2's `--max-bag-duration`: a session at 16x splits 16x as often).
    pub every_s: Option<f64>,
    /// A new piece once the current one holds this many bytes.
    pub every_bytes: Option<u64>,
    /// Keep only the newest N pieces: older ones are deleted as new ones start.
    pub keep: Option<usize>,
}

impl SplitPolicy {
    /// Whether the recording is split at all (else it is one file, named as given).
    pub fn splits(&self) -> bool {
        self.every_s.is_some() || self.every_bytes.is_some()
    }

    /// The policy of the command-line flags (`0` turns a limit off), checked.
    pub fn from_flags(
        every_s: Option<f64>,
        every_mb: Option<f64>,
        keep: Option<usize>,
    ) -> Result<SplitPolicy, String> {
        let positive = |v: Option<f64>, flag: &str| match v {
            Some(x) if !x.is_finite() || x < 0.0 => {
                Err(format!("{flag} must be a non-negative number, got {x}"))
            }
            Some(0.0) => Ok(None),
            other => Ok(other),
        };
        let policy = SplitPolicy {
            every_s: positive(every_s, "--record-split-s")?,
            every_bytes: positive(every_mb, "--record-split-mb")?
                .map(|mb| (mb * 1e6).round().max(1.0) as u64),
            keep,
        };
        match keep {
            Some(0) => Err("--record-keep must keep at least 1 piece".into()),
            Some(_) if !policy.splits() => {
                Err("--record-keep needs --record-split-s or --record-split-mb".into())
            }
            _ => Ok(policy),
        }
    }
}

/// The file of piece `index` of a split recording named `path`: `run.mcap` → `run-003.mcap`.
pub fn piece_path(path: &Path, index: usize) -> PathBuf {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().into_owned())
        .unwrap_or_else(|| "mcap".into());
    path.with_file_name(format!("{stem}-{index:03}.{ext}"))
}

/// How the end of a session names what it recorded: the file, or the pieces kept.
pub fn recorded_files_label(files: &[PathBuf]) -> String {
    match files {
        [] => "nothing".into(),
        [one] => one.display().to_string(),
        [first, .., last] => format!(
            "{} pieces, {} … {}",
            files.len(),
            first.display(),
            last.display()
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pieces_are_named_after_the_recording_in_order() {
        let p = Path::new("recordings/run.mcap");
        assert_eq!(piece_path(p, 0), Path::new("recordings/run-000.mcap"));
        assert_eq!(piece_path(p, 12), Path::new("recordings/run-012.mcap"));
        assert_eq!(piece_path(Path::new("x"), 1), Path::new("x-001.mcap"));
    }

    #[test]
    fn split_flags_become_a_policy_and_zero_turns_a_limit_off() {
        let p = SplitPolicy::from_flags(Some(0.0), Some(2.5), Some(3)).unwrap();
        assert_eq!(
            p,
            SplitPolicy {
                every_s: None,
                every_bytes: Some(2_500_000),
                keep: Some(3),
            }
        );
        assert!(!SplitPolicy::from_flags(Some(0.0), None, None)
            .unwrap()
            .splits());
        assert!(SplitPolicy::from_flags(Some(f64::NAN), None, None).is_err());
        assert!(SplitPolicy::from_flags(None, None, Some(2)).is_err());
    }
}
