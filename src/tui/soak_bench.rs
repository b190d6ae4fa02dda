//! `skyhaul bench --soak`: hours of simulated time in the dashboard's simulation thread (no
//! terminal) at its top speed, recording in hourly pieces and publishing on loopback to two
//! subscribers — one live, counting every event, one that stopped reading (a `skyhaul attach`
//! process frozen with SIGSTOP). Measures what a long session must keep steady: resident
//! memory, the real-time factor, every event reaching the live subscriber, and every piece
//! replaying bit for bit.

use super::keys::KeyAction;
use super::learning::LiveLearning;
use super::live::{LiveOptions, SimCommand, SimulationThread, SPEEDS};
use crate::bench::subscribers::{attach_process, StalledSubscriber};
use crate::scenario::Scenario;
use serde::Serialize;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// One simulated hour of the soak.
#[derive(Debug, Clone, Serialize)]
pub struct SoakHour {
    /// The hour (1: the first).
    pub hour: usize,
    /// Resident memory of the process at the hour's end, MB.
    pub rss_mb: f64,
    /// Simulated over wall time during the hour.
    pub realtime_factor: f64,
    /// CPU time the process spent on the hour (all its threads), s: what the session costs,
    /// which a busy neighbour on a shared machine changes far less than the wall time.
    pub cpu_s: f64,
}

/// What a soak measured (`skyhaul bench --soak`).
#[derive(Debug, Clone, Serialize)]
pub struct SoakResult {
    /// Simulated hours flown.
    pub hours: f64,
    /// Wall time, s.
    pub wall_s: f64,
    /// Per simulated hour.
    pub per_hour: Vec<SoakHour>,
    /// Resident memory at the end over the memory after the first hour (≤ 1.10 holds).
    pub rss_end_over_first_hour: f64,
    /// Real-time factor of the last hour over the first's (wall clock: on a shared machine a
    /// neighbour moves it; reported, not judged).
    pub rtf_last_over_first_hour: f64,
    /// CPU time of the last hour over the first's (reported, not judged: on a shared machine
    /// the same work costs ±15 % from one simulated hour, seconds of wall time, to the next).
    pub cpu_last_over_first_hour: f64,
    /// What steadiness is judged on: after the soak, the old session and a fresh one (the same
    /// options, subscribers and speed) fly alternately, 0.4 s slices in the order old, fresh,
    /// fresh, old, …, on the same machine minutes; this is the median CPU time per simulated
    /// second of the old one's slices over the fresh one's, the idle cost subtracted (within
    /// 0.90–1.10 holds: six hours of flight do not slow it down).
    pub cpu_old_over_fresh: f64,
    /// The slices of each session (old, fresh) that comparison measured.
    pub paired_slices: [usize; 2],
    /// CPU time per wall second with both sessions paused, subtracted from each slice.
    pub paired_idle_cpu_per_s: f64,
    /// Episode start and end events the recording holds, from the first episode the live
    /// subscriber saw start.
    pub events_recorded: u64,
    /// Of them, received by the live subscriber.
    pub events_received: u64,
    /// State samples the live subscriber received.
    pub states_received: u64,
    /// The bus's own count: samples put, dropped because its sender fell behind, events put.
    pub bus: crate::bus::BusTraffic,
    /// Each piece, with what its replay found.
    pub pieces: Vec<SoakPiece>,
    /// Whether the stalled subscriber was still frozen at the end (it never read again).
    pub stalled_subscriber_frozen: bool,
    /// Everything the soak must show held.
    pub passed: bool,
}

/// A piece of the soak's recording, replayed.
#[derive(Debug, Clone, Serialize)]
pub struct SoakPiece {
    /// The file.
    pub file: String,
    /// Its size, bytes.
    pub bytes: u64,
    /// Episodes and steps replayed.
    pub episodes: u64,
    /// Control steps compared.
    pub steps: u64,
    /// Whether every step replayed bit for bit (and the file was undamaged).
    pub verified: bool,
}

/// CPU time of this process so far (user + system, all threads), s.
fn cpu_s() -> f64 {
    // /proc/self/stat: fields 14 and 15 (utime, stime) in clock ticks, after the `(comm)`.
    std::fs::read_to_string("/proc/self/stat")
        .ok()
        .and_then(|s| {
            let rest = s.rsplit(')').next()?.split_whitespace().collect::<Vec<_>>();
            let ticks = rest.get(11)?.parse::<f64>().ok()? + rest.get(12)?.parse::<f64>().ok()?;
            Some(ticks / 100.0)
        })
        .unwrap_or(f64::NAN)
}

fn rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// A `skyhaul attach --json` subscriber in its own process, read to the end by a thread that
/// counts the episode events (start, end) and states it prints.
struct LiveSubscriber {
    child: std::process::Child,
    reader: std::thread::JoinHandle<(u64, Option<u64>, u64)>,
}

impl LiveSubscriber {
    fn start(endpoint: &str, id: &str) -> std::io::Result<LiveSubscriber> {
        use std::io::BufRead;
        let mut child = attach_process(endpoint, id)?;
        let stdout = child.stdout.take().expect("piped");
        let reader = std::thread::spawn(move || {
            let (mut events, mut first, mut states) = (0, None, 0);
            for line in std::io::BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                let Ok(v) = serde_json::from_str::<serde_json::Value>(&line) else {
                    continue;
                };
                match v["topic"].as_str() {
                    Some("state") => states += 1,
                    Some("event") => {
                        let m = &v["message"];
                        match (m["event"].as_str(), m["episode"].as_u64()) {
                            (Some("start"), Some(e)) => {
                                first.get_or_insert(e);
                                events += 1;
                            }
                            (Some("end"), Some(e)) if first.is_some_and(|f| e >= f) => events += 1,
                            _ => {}
                        }
                    }
                    _ => {}
                }
            }
            (events, first, states)
        });
        Ok(LiveSubscriber { child, reader })
    }

    /// Waits (up to 10 s) for it to see the session end; returns the events it counted, the
    /// first episode it saw start, and the states.
    fn finish(mut self) -> (u64, Option<u64>, u64) {
        let started = Instant::now();
        while !self.reader.is_finished() && started.elapsed() < Duration::from_secs(10) {
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        self.reader.join().unwrap_or((0, None, 0))
    }
}

/// A dashboard session of the soak, on its own bus, with a live and a stalled subscriber.
struct SoakSession {
    bus: Arc<crate::bus::Bus>,
    live: LiveSubscriber,
    stalled: StalledSubscriber,
    sim: SimulationThread,
    paused: bool,
}

impl SoakSession {
    fn start(
        s: &Scenario,
        id: &str,
        record: std::path::PathBuf,
        split: crate::record::SplitPolicy,
        learning: LiveLearning,
    ) -> anyhow::Result<SoakSession> {
        use crate::bus::{Bus, BusOptions};
        let endpoint = crate::bench::subscribers::free_loopback_endpoint()?;
        let bus = Arc::new(Bus::open(
            &BusOptions {
                listen: vec![endpoint.clone()],
                ..BusOptions::default()
            },
            id,
            s,
        )?);
        // The live subscriber, in its own process as subscribers are: counts every episode
        // event (by episode) and state sample it prints.
        let live = LiveSubscriber::start(&endpoint, id)?;
        let opts = LiveOptions {
            scenario: s.clone(),
            seed: 1,
            record: Some(record),
            split,
            mode: crate::control::Mode::Pid,
            command_line: "skyhaul bench --soak".into(),
            speed: SPEEDS.len() - 1,
            bus: Some(bus.clone()),
            foxglove: None,
            mpc: Err("the soak flies PID".into()),
            learning,
            script: None,
        };
        let sim = super::live::spawn_simulation(opts)?;
        // The stalled subscriber joins as soon as the session is on the bus.
        let stalled = StalledSubscriber::start(&endpoint, id)?;
        Ok(SoakSession {
            bus,
            live,
            stalled,
            sim,
            paused: false,
        })
    }

    /// Simulated time flown, s.
    fn now(&self) -> f64 {
        self.sim
            .dashboard
            .lock()
            .expect("dashboard lock")
            .session_time_s
    }

    /// Pauses or resumes it (the dashboard's `p`).
    fn run(&mut self, running: bool) {
        if self.paused == running {
            let _ = self.sim.commands.send(SimCommand::Key(KeyAction::Pause));
            self.paused = !running;
        }
    }
}

/// What the paired comparison measured.
struct PairedCosts {
    /// Median CPU time per simulated second of the old session's slices, and the fresh one's.
    old: f64,
    fresh: f64,
    /// Slices measured of each (a slice in which a session flew nothing is left out).
    slices: [usize; 2],
    /// CPU time per wall second with both paused (what the idle sessions, their subscribers'
    /// traffic and the recorders' flushes cost): subtracted from every slice.
    idle_cpu_per_s: f64,
}

/// Flies the old session and a fresh one alternately, `pairs` times each in the order old,
/// fresh, fresh, old, … (so a drift of the machine's speed cancels), each slice after the
/// other session has been paused long enough to finish its queued work.
fn paired_costs(old: &mut SoakSession, fresh: &mut SoakSession, pairs: usize) -> PairedCosts {
    let settle = Duration::from_millis(200);
    let slice = Duration::from_millis(400);
    let measure = |cpu0: f64, wall0: Instant| (cpu_s() - cpu0, wall0.elapsed().as_secs_f64());
    // Both paused: the cost of doing nothing.
    old.run(false);
    fresh.run(false);
    std::thread::sleep(settle);
    let (cpu0, wall0) = (cpu_s(), Instant::now());
    std::thread::sleep(2 * slice);
    let (idle_cpu, idle_wall) = measure(cpu0, wall0);
    let idle_cpu_per_s = idle_cpu / idle_wall;
    let mut costs = [Vec::new(), Vec::new()];
    for pair in 0..pairs {
        let order = if pair % 2 == 0 { [0, 1] } else { [1, 0] };
        for k in order {
            let (run, rest) = if k == 0 {
                (&mut *old, &mut *fresh)
            } else {
                (&mut *fresh, &mut *old)
            };
            rest.run(false);
            run.run(true);
            // The switch takes effect at the paused one's next loop (10 ms); its recorder
            // batch and bus queue drain meanwhile.
            std::thread::sleep(settle);
            let (t0, cpu0, wall0) = (run.now(), cpu_s(), Instant::now());
            std::thread::sleep(slice);
            let t1 = run.now();
            let (cpu, wall) = measure(cpu0, wall0);
            if t1 > t0 {
                costs[k].push((cpu - idle_cpu_per_s * wall).max(0.0) / (t1 - t0));
            }
        }
    }
    old.run(false);
    fresh.run(false);
    let slices = [costs[0].len(), costs[1].len()];
    let [mut a, mut b] = costs;
    PairedCosts {
        old: median(&mut a),
        fresh: median(&mut b),
        slices,
        idle_cpu_per_s,
    }
}

/// The median of some values (NaN for none).
fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    match values.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => values[n / 2],
        n => 0.5 * (values[n / 2 - 1] + values[n / 2]),
    }
}

/// Slices each session flies in the paired comparison.
const PAIRED_SLICES: usize = 10;

/// Flies `hours` simulated hours in the dashboard's loop at its top speed (PID mode),
/// recording into `dir` split as the dashboard splits (`split`), learning as it learns
/// (`learning`: its window bounds what `l` keeps), with a live and a stalled subscriber.
pub fn bench_soak(
    s: &Scenario,
    hours: f64,
    dir: &std::path::Path,
    split: crate::record::SplitPolicy,
    learning: LiveLearning,
) -> anyhow::Result<SoakResult> {
    std::fs::create_dir_all(dir)?;
    let mut old = SoakSession::start(
        s,
        "soak",
        dir.join("soak.mcap"),
        split,
        LiveLearning {
            models_prefix: dir.join("soak"),
            ..learning.clone()
        },
    )?;
    let started = Instant::now();
    let mut per_hour = Vec::new();
    let mut hour_start = (Instant::now(), old.now(), cpu_s());
    while old.now() < hours * 3600.0 && !old.sim.handle.is_finished() {
        std::thread::sleep(Duration::from_millis(200));
        let t = old.now();
        if t >= (per_hour.len() + 1) as f64 * 3600.0 {
            let wall = hour_start.0.elapsed().as_secs_f64();
            let cpu = cpu_s();
            per_hour.push(SoakHour {
                hour: per_hour.len() + 1,
                rss_mb: rss_mb(),
                realtime_factor: (t - hour_start.1) / wall.max(1e-9),
                cpu_s: cpu - hour_start.2,
            });
            hour_start = (Instant::now(), t, cpu);
        }
    }
    let flown_s = old.now();
    // Steadiness, paired: a fresh session beside the old one, warmed up for a second, then the
    // two alternately.
    old.run(false);
    let fresh_dir = dir.join("fresh");
    std::fs::create_dir_all(&fresh_dir)?;
    let fresh = SoakSession::start(
        s,
        "soak-fresh",
        fresh_dir.join("fresh.mcap"),
        split,
        LiveLearning {
            models_prefix: fresh_dir.join("fresh"),
            ..learning
        },
    );
    let mut fresh = match fresh {
        Ok(f) => f,
        Err(e) => {
            old.run(true);
            let _ = old.sim.commands.send(SimCommand::Quit);
            return Err(e);
        }
    };
    std::thread::sleep(Duration::from_secs(1));
    let paired = paired_costs(&mut old, &mut fresh, PAIRED_SLICES);
    let cpu_old_over_fresh = paired.old / paired.fresh;
    let _ = fresh.sim.commands.send(SimCommand::Quit);
    let _ = fresh.sim.handle.join();
    drop(fresh.stalled);
    // Closing its bus ends its liveliness token, so its live subscriber stops at once.
    if let Ok(bus) = Arc::try_unwrap(fresh.bus) {
        bus.close();
    }
    let _ = fresh.live.finish();
    let _ = std::fs::remove_dir_all(&fresh_dir);
    old.run(true);
    let SoakSession {
        bus,
        live,
        stalled,
        sim: SimulationThread {
            commands, handle, ..
        },
        ..
    } = old;
    let _ = commands.send(SimCommand::Quit);
    let recorded = handle
        .join()
        .map_err(|_| anyhow::anyhow!("the simulation thread panicked"))??
        .ok_or_else(|| anyhow::anyhow!("the soak recorded nothing"))?;
    let wall_s = started.elapsed().as_secs_f64();
    let stalled_subscriber_frozen = stalled.frozen();
    let traffic = bus.traffic();
    drop(stalled);
    let mut pieces = Vec::new();
    let mut recorded_episodes: Vec<(u64, u64)> = Vec::new();
    for file in &recorded.files {
        let rec = crate::record::Recording::read(file)?;
        let name = file.display().to_string();
        recorded_episodes.extend(
            crate::record::inspect(&rec)
                .episodes
                .iter()
                .map(|e| (e.episode, if e.complete { 2 } else { 1 })),
        );
        let outcome = crate::session::replay::replay(&rec, &name, false)?;
        pieces.push(SoakPiece {
            file: name,
            bytes: rec.size_bytes,
            episodes: outcome.episodes,
            steps: outcome.steps,
            verified: outcome.first_difference.is_none() && rec.damage.is_none(),
        });
    }
    let (events_received, first_seen, states_received) = live.finish();
    // The live subscriber joins while episode 0 may already fly: count from the first it saw.
    let events_recorded: u64 = recorded_episodes
        .iter()
        .filter(|(e, _)| first_seen.is_some_and(|f| *e >= f))
        .map(|(_, n)| n)
        .sum();
    let first = per_hour.first();
    let last = per_hour.last();
    let rss_end_over_first_hour = match (first, last) {
        (Some(a), Some(b)) => b.rss_mb / a.rss_mb,
        _ => f64::NAN,
    };
    let rtf_last_over_first_hour = match (first, last) {
        (Some(a), Some(b)) => b.realtime_factor / a.realtime_factor,
        _ => f64::NAN,
    };
    let cpu_last_over_first_hour = match (first, last) {
        (Some(a), Some(b)) => b.cpu_s / a.cpu_s,
        _ => f64::NAN,
    };
    let passed = rss_end_over_first_hour <= 1.10
        && (0.90..=1.10).contains(&cpu_old_over_fresh)
        && events_received == events_recorded
        && !pieces.is_empty()
        && pieces.iter().all(|p| p.verified)
        && recorded.losses.is_empty();
    Ok(SoakResult {
        hours: flown_s / 3600.0,
        wall_s,
        per_hour,
        rss_end_over_first_hour,
        rtf_last_over_first_hour,
        cpu_last_over_first_hour,
        cpu_old_over_fresh,
        paired_slices: paired.slices,
        paired_idle_cpu_per_s: paired.idle_cpu_per_s,
        events_recorded,
        events_received,
        states_received,
        bus: traffic,
        pieces,
        stalled_subscriber_frozen,
        passed,
    })
}
