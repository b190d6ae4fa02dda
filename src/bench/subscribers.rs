//! Subscribers in their own processes, for the benches: `skyhaul attach --json` children of
//! this binary, one frozen (SIGSTOP) once it has received a message: it holds its connection
//! open and never reads again.

use std::process::{Child, Command, Stdio};

/// A loopback TCP endpoint on a port free a moment ago, for a bench's own session.
pub fn free_loopback_endpoint() -> std::io::Result<String> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    Ok(format!("tcp/127.0.0.1:{port}"))
}

/// Starts `skyhaul attach --json` on session `id` at `endpoint` (it waits up to 30 s for the
/// session), its stdout piped to the caller.
pub fn attach_process(endpoint: &str, id: &str) -> std::io::Result<Child> {
    Command::new(std::env::current_exe()?)
        .args(["attach", "--json", "--connect", endpoint, "--session", id])
        .args(["--wait", "30"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
}

/// An `attach` process frozen once it printed its first message; killed when dropped.
pub struct StalledSubscriber(Child);

impl StalledSubscriber {
    /// Starts it and returns once it is frozen (blocks until it has received a message, so the
    /// session must be publishing meanwhile).
    pub fn start(endpoint: &str, id: &str) -> std::io::Result<StalledSubscriber> {
        use std::io::BufRead;
        let mut stalled = StalledSubscriber(attach_process(endpoint, id)?);
        let mut line = String::new();
        let stdout = stalled.0.stdout.as_mut().expect("piped");
        std::io::BufReader::new(stdout).read_line(&mut line)?;
        Command::new("kill")
            .args(["-STOP", &stalled.0.id().to_string()])
            .status()?;
        Ok(stalled)
    }

    /// Whether it is still there and frozen (state `T` in /proc).
    pub fn frozen(&self) -> bool {
        std::fs::read_to_string(format!("/proc/{}/stat", self.0.id()))
            .ok()
            .and_then(|s| {
                s.rsplit(')')
                    .next()
                    .map(|r| r.trim_start().starts_with('T'))
            })
            .unwrap_or(false)
    }
}

impl Drop for StalledSubscriber {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}
