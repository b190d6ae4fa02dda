//! The bus on loopback: latency and message rate of state samples, and what publishing costs
//! the simulation.

use super::*;

/// Bus figures for the 3-drone default scenario on loopback.
#[derive(Debug, Clone, Serialize)]
pub struct BusBenchResult {
    /// Publish-to-receive latency of state messages at the control rate, median, ms.
    pub latency_p50_ms: f64,
    /// ... 99th percentile, ms.
    pub latency_p99_ms: f64,
    /// State messages sent / received during the paced run.
    pub states_sent: u64,
    /// States received.
    pub states_received: u64,
    /// All messages received per second at the control rate (state, action, reward, metrics).
    pub messages_per_s: f64,
    /// Real-time factor flying flat out without publishing.
    pub realtime_factor_plain: f64,
    /// Real-time factor flying flat out, publishing every step to a subscriber.
    pub realtime_factor_publishing: f64,
}

/// Measures latency and rate at the control rate (paced to real time for `paced_s` seconds),
/// then the real-time factor with and without publishing over `sim_seconds`.
pub fn bench_bus(
    base: &Scenario,
    paced_s: f64,
    sim_seconds: f64,
) -> anyhow::Result<BusBenchResult> {
    use crate::bus::{open_session, Bus, BusOptions};
    use crate::control::modal::ModalController;
    use crate::control::{Controller, Mode};
    use crate::episode::EpisodeRunner;
    use std::sync::{Arc, Mutex};
    use zenoh::Wait;

    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let publisher_opts = BusOptions {
        listen: vec![endpoint.clone()],
        ..BusOptions::default()
    };
    let bus = Bus::open(&publisher_opts, "bench", base)?;
    let subscriber_opts = BusOptions {
        listen: vec![],
        connect: vec![endpoint],
        ..BusOptions::default()
    };
    let client = open_session(&subscriber_opts)?;
    let sent: Arc<Mutex<Vec<Option<Instant>>>> = Arc::new(Mutex::new(Vec::new()));
    let latencies: Arc<Mutex<Vec<f64>>> = Arc::new(Mutex::new(Vec::new()));
    let received = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let (sent_c, lat_c, rec_c) = (sent.clone(), latencies.clone(), received.clone());
    let _subscriber = client
        .declare_subscriber("skyhaul/bench/*")
        .callback(move |sample| {
            let now = Instant::now();
            rec_c.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            if !sample.key_expr().as_str().ends_with("/state") {
                return;
            }
            let bytes = sample.payload().to_bytes();
            let step = serde_json::from_slice::<serde_json::Value>(&bytes)
                .ok()
                .and_then(|v| v["step"].as_u64());
            if let Some(step) = step {
                let at = sent_c
                    .lock()
                    .ok()
                    .and_then(|s| s.get(step as usize).copied().flatten());
                if let Some(t) = at {
                    if let Ok(mut l) = lat_c.lock() {
                        l.push((now - t).as_secs_f64() * 1e3);
                    }
                }
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    std::thread::sleep(std::time::Duration::from_millis(500)); // let the subscription reach the publisher

    // Paced at the control rate.
    let mut s = base.clone();
    s.episode.duration_s = paced_s as f32;
    let mut controller = ModalController::new(&s, Mode::Pid);
    let mut runner = EpisodeRunner::new(&s, 0, 1)?;
    controller.reset();
    let dt = std::time::Duration::from_secs_f64(s.world.control_dt_s as f64);
    let start = Instant::now();
    let mut deadline = start;
    received.store(0, std::sync::atomic::Ordering::SeqCst);
    let mut states_sent = 0;
    while !runner.is_done() {
        let now = Instant::now();
        if deadline > now {
            std::thread::sleep(deadline - now);
        }
        deadline += dt;
        let report = runner.step(&mut controller, &[])?;
        if let Ok(mut v) = sent.lock() {
            v.resize(report.step as usize + 1, None);
            v[report.step as usize] = Some(Instant::now());
        }
        bus.publish_step(0, &report);
        states_sent += 1;
    }
    std::thread::sleep(std::time::Duration::from_millis(300));
    let paced_wall = start.elapsed().as_secs_f64() - 0.3;
    let messages_per_s = received.load(std::sync::atomic::Ordering::SeqCst) as f64 / paced_wall;
    let mut l = latencies.lock().map(|l| l.clone()).unwrap_or_default();
    l.sort_by(|a, b| a.total_cmp(b));
    let pct = |p: f64| {
        if l.is_empty() {
            f64::NAN
        } else {
            l[((l.len() - 1) as f64 * p).round() as usize]
        }
    };

    // Flat out, with and without publishing.
    let fly = |publish: bool| -> anyhow::Result<f64> {
        let mut s = base.clone();
        s.episode.duration_s = sim_seconds as f32;
        let mut controller = ModalController::new(&s, Mode::Pid);
        let mut runner = EpisodeRunner::new(&s, 0, 2)?;
        controller.reset();
        let start = Instant::now();
        while !runner.is_done() {
            let report = runner.step(&mut controller, &[])?;
            if publish {
                bus.publish_step(0, &report);
            }
        }
        Ok(runner.summary().sim_time_s / start.elapsed().as_secs_f64())
    };
    let realtime_factor_plain = fly(false)?;
    let realtime_factor_publishing = fly(true)?;
    let states_received = l.len() as u64;
    bus.close();
    let _ = client.close().wait();
    Ok(BusBenchResult {
        latency_p50_ms: pct(0.5),
        latency_p99_ms: pct(0.99),
        states_sent,
        states_received,
        messages_per_s,
        realtime_factor_plain,
        realtime_factor_publishing,
    })
}
