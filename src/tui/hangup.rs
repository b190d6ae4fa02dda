//! When the terminal goes away (an SSH connection drops, a tmux pane is killed), crossterm's
//! `event::poll` spins forever inside its read loop and never returns, timeout or not
//! (crossterm 0.29, crossterm-rs/crossterm#793), so the UI loop cannot notice. A watchdog thread
//! notices instead: the UI loop beats a heartbeat every pass; when the beats stop and the
//! terminal is gone (SIGHUP/SIGTERM arrived, or the terminal answers `tcgetattr` with an error),
//! the watchdog runs the caller's last words (the dashboard finishes its recording) and ends
//! the process.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Beats that stopped for this long, with the terminal gone, end the process.
pub const SILENCE: Duration = Duration::from_millis(1500);

/// The UI loop's heartbeat.
#[derive(Clone)]
pub struct Heartbeat {
    start: Instant,
    last_ms: Arc<AtomicU64>,
    stopped: Arc<AtomicBool>,
}

impl Heartbeat {
    /// Call on every pass of the UI loop.
    pub fn beat(&self) {
        let ms = self.start.elapsed().as_millis() as u64;
        self.last_ms.store(ms, Ordering::Relaxed);
    }

    fn silent_for(&self) -> Duration {
        let now = self.start.elapsed().as_millis() as u64;
        Duration::from_millis(now.saturating_sub(self.last_ms.load(Ordering::Relaxed)))
    }
}

/// Stops the watchdog when dropped (the UI ended normally).
pub struct Watchdog {
    heartbeat: Heartbeat,
}

impl Watchdog {
    /// The heartbeat the UI loop beats.
    pub fn heartbeat(&self) -> &Heartbeat {
        &self.heartbeat
    }
}

impl Drop for Watchdog {
    fn drop(&mut self) {
        self.heartbeat.stopped.store(true, Ordering::SeqCst);
    }
}

/// Whether the process's terminal is gone (reads of it fail).
pub fn terminal_gone() -> bool {
    #[cfg(unix)]
    {
        // SAFETY: tcgetattr writes only into the termios we own.
        let mut t: libc::termios = unsafe { std::mem::zeroed() };
        unsafe { libc::tcgetattr(libc::STDIN_FILENO, &mut t) != 0 }
    }
    #[cfg(not(unix))]
    {
        false
    }
}

/// Starts the watchdog; `last_words` runs before the process ends (exit status 129).
pub fn watch(
    interrupted: &'static AtomicBool,
    last_words: impl FnOnce() + Send + 'static,
) -> std::io::Result<Watchdog> {
    let heartbeat = Heartbeat {
        start: Instant::now(),
        last_ms: Arc::new(AtomicU64::new(0)),
        stopped: Arc::new(AtomicBool::new(false)),
    };
    let hb = heartbeat.clone();
    std::thread::Builder::new()
        .name("skyhaul-hangup".into())
        .spawn(move || loop {
            std::thread::sleep(Duration::from_millis(200));
            if hb.stopped.load(Ordering::SeqCst) {
                return;
            }
            let gone = interrupted.load(Ordering::SeqCst) || terminal_gone();
            if gone && hb.silent_for() >= SILENCE {
                last_words();
                std::process::exit(129);
            }
        })?;
    Ok(Watchdog { heartbeat })
}
