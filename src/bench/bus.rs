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
    /// Real-time factor paced at 16x with 20 more subscribers (each its own Zenoh session in
    /// this process, counting what it gets) against the same without them.
    pub realtime_factor_16x: f64,
    /// ... with the 20 subscribers.
    pub realtime_factor_16x_20_subscribers: f64,
    /// Fewest state samples any of the 20 received at 16x, of those sent.
    pub states_16x_fewest_received: u64,
    /// State samples sent at 16x.
    pub states_16x_sent: u64,
    /// Real-time factor flat out with the 20 subscribers.
    pub realtime_factor_20_subscribers: f64,
    /// Real-time factor flat out (at least 1,200 simulated s) with a subscriber that stopped
    /// reading (a `skyhaul attach` process frozen with SIGSTOP) beside the live one.
    pub realtime_factor_stalled_subscriber: f64,
    /// ... the same flight once that subscriber is gone.
    pub realtime_factor_same_without_stalled: f64,
    /// What the bus sent and let go over the whole bench.
    pub traffic: crate::bus::BusTraffic,
}

/// Measures latency and rate at the control rate (paced to real time for `paced_s` seconds),
/// then the real-time factor with and without publishing over `sim_seconds`.
pub fn bench_bus(
    base: &Scenario,
    paced_s: f64,
    sim_seconds: f64,
) -> anyhow::Result<BusBenchResult> {
    use crate::bus::{open_session, Bus, BusOptions};
    use std::sync::{Arc, Mutex};
    use zenoh::Wait;

    let endpoint = subscribers::free_loopback_endpoint()?;
    // Every step published, flat out too (no `--publish-max-rate`): the worst case.
    let publisher_opts = BusOptions {
        listen: vec![endpoint.clone()],
        max_rate_hz: None,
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
    received.store(0, std::sync::atomic::Ordering::SeqCst);
    let start = Instant::now();
    let (_, states_sent) = fly_paced(base, Some(1.0), paced_s, 1, |report| {
        if let Ok(mut v) = sent.lock() {
            v.resize(report.step as usize + 1, None);
            v[report.step as usize] = Some(Instant::now());
        }
        bus.publish_step(0, report);
    })?;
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
    let fly_for = |publish: bool, seconds: f64| -> anyhow::Result<f64> {
        let (factor, _) = fly_paced(base, None, seconds, 2, |report| {
            if publish {
                bus.publish_step(0, report);
            }
        })?;
        Ok(factor)
    };
    let fly = |publish: bool| fly_for(publish, sim_seconds);
    let realtime_factor_plain = fly(false)?;
    let realtime_factor_publishing = fly(true)?;
    let states_received = l.len() as u64;

    // Paced at 16x, without and then with 20 more subscribers.
    let paced = |factor: f64, seconds: f64| {
        fly_paced(base, Some(factor), seconds, 3, |report| {
            bus.publish_step(0, report)
        })
    };
    let paced_seconds = (sim_seconds * 0.5).max(16.0);
    let (realtime_factor_16x, _) = paced(16.0, paced_seconds)?;
    let mut many = Vec::new();
    for _ in 0..20 {
        let session = open_session(&subscriber_opts)?;
        let count = Arc::new(std::sync::atomic::AtomicU64::new(0));
        let c = count.clone();
        let subscriber = session
            .declare_subscriber("skyhaul/bench/state")
            .callback(move |_| {
                c.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        many.push((session, subscriber, count));
    }
    std::thread::sleep(std::time::Duration::from_millis(1000));
    let (realtime_factor_16x_20_subscribers, states_16x_sent) = paced(16.0, paced_seconds)?;
    std::thread::sleep(std::time::Duration::from_millis(300));
    let states_16x_fewest_received = many
        .iter()
        .map(|(_, _, c)| c.load(std::sync::atomic::Ordering::Relaxed))
        .min()
        .unwrap_or(0);
    let realtime_factor_20_subscribers = fly(true)?;
    for (session, subscriber, _) in many {
        drop(subscriber);
        let _ = session.close().wait();
    }
    // A subscriber that stops reading: its own process, frozen once it has printed a state
    // (states flow, paced, while it attaches).
    let stalled = std::thread::scope(|scope| -> anyhow::Result<_> {
        let starting = scope
            .spawn(|| subscribers::StalledSubscriber::start(&subscriber_opts.connect[0], "bench"));
        while !starting.is_finished() {
            paced(16.0, 1.0)?;
        }
        Ok(starting
            .join()
            .expect("the subscriber's start does not panic")?)
    })?;
    // Long enough (about 30 MB of samples) to fill the frozen process's socket buffers.
    let stalled_seconds = sim_seconds.max(1200.0);
    let realtime_factor_stalled_subscriber = fly_for(true, stalled_seconds)?;
    drop(stalled);
    let realtime_factor_same_without_stalled = fly_for(true, stalled_seconds)?;
    let traffic = bus.traffic();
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
        realtime_factor_16x,
        realtime_factor_16x_20_subscribers,
        states_16x_fewest_received,
        states_16x_sent,
        realtime_factor_20_subscribers,
        realtime_factor_stalled_subscriber,
        realtime_factor_same_without_stalled,
        traffic,
    })
}

/// Flies one PID episode of `seconds` from `seed`, paced at `factor` × real time (`None`: flat
/// out), handing each step to `after`; returns the real-time factor and the steps flown.
fn fly_paced(
    base: &Scenario,
    factor: Option<f64>,
    seconds: f64,
    seed: u64,
    mut after: impl FnMut(&crate::episode::StepReport),
) -> anyhow::Result<(f64, u64)> {
    use crate::control::modal::ModalController;
    use crate::control::{Controller, Mode};
    let mut s = base.clone();
    s.episode.duration_s = seconds as f32;
    let mut controller = ModalController::new(&s, Mode::Pid);
    let mut runner = crate::episode::EpisodeRunner::new(&s, 0, seed)?;
    controller.reset();
    let dt = factor.map(|f| std::time::Duration::from_secs_f64(s.world.control_dt_s as f64 / f));
    let start = Instant::now();
    let mut deadline = start;
    let mut steps = 0;
    while !runner.is_done() {
        if let Some(dt) = dt {
            let now = Instant::now();
            if deadline > now {
                std::thread::sleep(deadline - now);
            }
            deadline += dt;
        }
        let report = runner.step(&mut controller, &[])?;
        after(&report);
        steps += 1;
    }
    Ok((
        runner.summary().sim_time_s / start.elapsed().as_secs_f64(),
        steps,
    ))
}
