//! When the disk fails a recording (full, or an I/O error): the piece being written is cut back
//! to its last complete chunk and closed there with a note of why, the flight goes on, and the
//! recording resumes in a new piece at the next episode that can be written. What was lost is
//! kept as [`RecordingLoss`]es, which the dashboard shows and `fly` names when it exits.

use serde::Serialize;
use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// Metadata record a piece closed early ends with: why, and up to when it holds the session.
pub const STOPPED_METADATA: &str = "skyhaul.stopped";
/// Session metadata of a piece that resumes after a loss: the episode the loss began in.
pub const LOST_FROM_EPISODE: &str = "lost_from_episode";

/// A span of the session the recording lost.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RecordingLoss {
    /// The piece that was closed early.
    pub file: PathBuf,
    /// What the disk said.
    pub reason: String,
    /// Session time (simulated, the log time) of the last message the closed piece holds, s.
    pub from_s: f64,
    /// The episode the loss began in (the closed piece holds its start, or none of it).
    pub from_episode: u64,
    /// Where the recording went on, once it could.
    pub resumed_in: Option<PathBuf>,
    /// Session time the recording went on from, s.
    pub to_s: Option<f64>,
    /// The episode the recording went on with.
    pub to_episode: Option<u64>,
}

impl RecordingLoss {
    /// One line for the operator: the file, why, and the span lost.
    pub fn describe(&self) -> String {
        let span = match (self.to_s, self.to_episode) {
            (Some(t), Some(e)) => format!(
                "lost {:.2}–{t:.2} s ({}); resumed in {}",
                self.from_s,
                episodes_label(
                    self.from_episode,
                    e.saturating_sub(1).max(self.from_episode)
                ),
                self.resumed_in
                    .as_deref()
                    .map(|p| p.display().to_string())
                    .unwrap_or_default()
            ),
            _ => format!(
                "lost from {:.2} s (episode {}) to the end of the session",
                self.from_s, self.from_episode
            ),
        };
        format!(
            "recording {} closed at {:.2} s: {}; {span}",
            self.file.display(),
            self.from_s,
            self.reason
        )
    }
}

/// "episode 3" or "episodes 3–5".
pub fn episodes_label(first: u64, last: u64) -> String {
    if first == last {
        format!("episode {first}")
    } else {
        format!("episodes {first}–{last}")
    }
}

/// The losses of one recording, shared between the writing thread and the session.
pub type LossLog = Arc<Mutex<Vec<RecordingLoss>>>;

/// Where a piece is known to be complete on disk: its length after the last successful flush,
/// and the log time of the last message written before it.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Durable {
    pub len: u64,
    pub log_ns: u64,
}

fn put_str(out: &mut Vec<u8>, s: &str) {
    out.extend((s.len() as u32).to_le_bytes());
    out.extend(s.as_bytes());
}

fn record(out: &mut Vec<u8>, opcode: u8, body: &[u8]) {
    out.push(opcode);
    out.extend((body.len() as u64).to_le_bytes());
    out.extend(body);
}

/// The bytes that close a data section written so far (MCAP records by hand: the writer that
/// failed cannot write them): a `skyhaul.stopped` metadata record, a data end, a footer with no
/// summary section, and the end magic. Readers then read the piece as complete.
pub(super) fn closing_bytes(stopped: &[(&str, String)]) -> Vec<u8> {
    let mut body = Vec::new();
    put_str(&mut body, STOPPED_METADATA);
    let mut map = Vec::new();
    let mut sorted = stopped.to_vec();
    sorted.sort();
    for (k, v) in &sorted {
        put_str(&mut map, k);
        put_str(&mut map, v);
    }
    body.extend((map.len() as u32).to_le_bytes());
    body.extend(map);
    let mut out = Vec::new();
    record(&mut out, 0x0C, &body); // Metadata
    record(&mut out, 0x0F, &0u32.to_le_bytes()); // DataEnd, no CRC
    record(&mut out, 0x02, &[0u8; 20]); // Footer: no summary section, no CRC
    out.extend(mcap::MAGIC);
    out
}

/// Cuts `path` back to `durable.len` (dropping a chunk half written) and closes it there with
/// [`closing_bytes`]; where even those bytes do not fit, it is left cut at the chunk, which
/// readers read up to there (as after a crash). Returns whether the closing was written.
pub(super) fn close_at(path: &Path, durable: Durable, stopped: &[(&str, String)]) -> bool {
    let Ok(mut file) = std::fs::OpenOptions::new().write(true).open(path) else {
        return false;
    };
    if file.set_len(durable.len).is_err() {
        return false;
    }
    let closing = closing_bytes(stopped);
    let written = file
        .seek(SeekFrom::Start(durable.len))
        .and_then(|_| file.write_all(&closing))
        .and_then(|_| file.flush());
    if written.is_err() {
        let _ = file.set_len(durable.len);
        return false;
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_piece_closed_by_hand_reads_as_complete_with_its_stop_note() {
        let dir = std::env::temp_dir().join(format!("skyhaul-close-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("cut.mcap");
        let mut w = mcap::Writer::new(std::io::BufWriter::new(
            std::fs::File::create(&path).unwrap(),
        ))
        .unwrap();
        let schema = w.add_schema("s", "jsonschema", b"{}").unwrap();
        let channel = w
            .add_channel(schema, "/t", "json", &Default::default())
            .unwrap();
        let message = |w: &mut mcap::Writer<_>, t: u64| {
            let header = mcap::records::MessageHeader {
                channel_id: channel,
                sequence: t as u32,
                log_time: t,
                publish_time: t,
            };
            w.write_to_known_channel(&header, b"{}").unwrap();
        };
        message(&mut w, 1);
        w.flush().unwrap();
        let durable = Durable {
            len: std::fs::metadata(&path).unwrap().len(),
            log_ns: 1,
        };
        // A second chunk half on disk: its bytes go.
        message(&mut w, 2);
        w.flush().unwrap();
        std::mem::forget(w);
        let full = std::fs::metadata(&path).unwrap().len();
        assert!(full > durable.len);
        let note = [("reason", "No space left on device".to_string())];
        assert!(close_at(&path, durable, &note));
        let rec = crate::record::Recording::read(&path).unwrap();
        assert_eq!(rec.damage, None);
        assert_eq!(rec.messages.len(), 1);
        assert_eq!(
            rec.metadata[STOPPED_METADATA]["reason"],
            "No space left on device"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_loss_names_the_file_and_the_span() {
        let mut loss = RecordingLoss {
            file: "run-002.mcap".into(),
            reason: "No space left on device (os error 28)".into(),
            from_s: 61.25,
            from_episode: 3,
            resumed_in: None,
            to_s: None,
            to_episode: None,
        };
        let open = loss.describe();
        assert!(
            open.contains("run-002.mcap")
                && open.contains("61.25")
                && open.contains("end of the session"),
            "{open}"
        );
        loss.resumed_in = Some("run-003.mcap".into());
        loss.to_s = Some(100.0);
        loss.to_episode = Some(5);
        let closed = loss.describe();
        assert!(
            closed.contains("lost 61.25–100.00 s (episodes 3–4); resumed in run-003.mcap"),
            "{closed}"
        );
    }
}
