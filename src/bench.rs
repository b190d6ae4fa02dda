//! `skyhaul bench`: simulation speed for teams of 1, 3 and 8 drones, flown by the PID team on the
//! default scenario (wind and noise on). Wall time is measured here, outside the simulation.

use crate::control::team::TeamController;
use crate::episode::{episode_seed, run_episode};
use crate::nn::cpu::CpuInfo;
use crate::scenario::Scenario;
use serde::Serialize;
use std::time::Instant;

/// Why a measurement could not be made.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// A flight could not start or step.
    #[error(transparent)]
    Sim(#[from] crate::sim::SimError),
    /// A session failed.
    #[error(transparent)]
    Session(#[from] crate::session::SessionError),
    /// A recording could not be written.
    #[error(transparent)]
    Record(#[from] crate::record::RecordError),
    /// A recording could not be read back.
    #[error(transparent)]
    Read(#[from] crate::record::reader::ReadError),
    /// A recording did not replay.
    #[error(transparent)]
    Replay(#[from] crate::record::RecordingError),
    /// The planner or the training failed.
    #[error(transparent)]
    Pets(#[from] crate::pets::PetsError),
    /// The bus could not be opened.
    #[error(transparent)]
    Bus(#[from] crate::bus::BusError),
    /// A temporary file could not be written.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// Anything else, said in words.
    #[error("{0}")]
    Other(String),
}

/// One team size's figures.
#[derive(Debug, Clone, Serialize)]
pub struct SimBenchResult {
    /// Drones in the team.
    pub drones: usize,
    /// Physics step, s.
    pub physics_dt_s: f32,
    /// Simulated time flown, s.
    pub sim_time_s: f64,
    /// Wall time it took, s.
    pub wall_time_s: f64,
    /// Physics steps per wall second (with controllers, metrics and rewards in the loop).
    pub physics_steps_per_s: f64,
    /// Control steps per wall second.
    pub control_steps_per_s: f64,
    /// Simulated seconds per wall second.
    pub realtime_factor: f64,
}

/// The default scenario resized to `drones` drones in a regular polygon.
pub fn scenario_with_drones(base: &Scenario, drones: usize) -> Scenario {
    let mut s = base.clone();
    s.team.drones = drones;
    s.team.leader = 0;
    s.team.formation_offsets_m.clear();
    s.payload.attachment_points_m.clear();
    s.team.formation_radius_m = if drones > 4 { 1.0 } else { 0.8 };
    s
}

/// Flies at least `sim_seconds` of simulated time with `drones` drones and times it.
pub fn bench_simulation(
    base: &Scenario,
    drones: usize,
    sim_seconds: f64,
) -> Result<SimBenchResult, BenchError> {
    let s = scenario_with_drones(base, drones);
    s.validate()
        .map_err(|(f, m)| BenchError::Other(format!("bench scenario: {f}: {m}")))?;
    let mut controller = TeamController::new(&s);
    let mut sim_time = 0.0;
    let mut control_steps = 0u64;
    let start = Instant::now();
    let mut episode = 0;
    while sim_time < sim_seconds {
        let summary = run_episode(
            &s,
            &mut controller,
            episode,
            episode_seed(1, episode),
            &mut |_| {},
        )?;
        sim_time += summary.sim_time_s;
        control_steps += summary.steps;
        episode += 1;
    }
    let wall = start.elapsed().as_secs_f64();
    let physics_steps = control_steps * s.physics_steps_per_control() as u64;
    Ok(SimBenchResult {
        drones,
        physics_dt_s: s.world.physics_dt_s,
        sim_time_s: sim_time,
        wall_time_s: wall,
        physics_steps_per_s: physics_steps as f64 / wall,
        control_steps_per_s: control_steps as f64 / wall,
        realtime_factor: sim_time / wall,
    })
}

/// Recording cost on the 3-drone default scenario.
#[derive(Debug, Clone, Serialize)]
pub struct RecordingBenchResult {
    /// Simulated time flown per run, s.
    pub sim_time_s: f64,
    /// Real-time factor flying without recording.
    pub realtime_factor_plain: f64,
    /// Real-time factor flying and recording.
    pub realtime_factor_recording: f64,
    /// Slow-down from recording, % of the plain flight's wall time (medians of alternating
    /// runs, the recording's writer thread and the file's finishing included).
    pub overhead_percent: f64,
    /// Recording size per simulated minute, bytes.
    pub bytes_per_sim_minute: f64,
    /// Speed of `replay --verify` (read, re-simulate, compare), simulated seconds per wall second.
    pub replay_verify_realtime_factor: f64,
}

/// Plain and recording flights per recording measurement (alternating; medians are reported).
const RECORDING_ROUNDS: usize = 5;

/// Flies the default scenario without and with recording (alternating, [`RECORDING_ROUNDS`]
/// times each; medians), then verifies the recording.
pub fn bench_recording(
    base: &Scenario,
    sim_seconds: f64,
) -> Result<RecordingBenchResult, BenchError> {
    use crate::control::modal::ModalController;
    use crate::control::Mode;
    use crate::record::{Recorder, Recording, SessionInfo};
    use crate::session::replay;
    use crate::session::{Session, SessionParts};
    let s = base.clone();
    let episodes = (sim_seconds / s.episode.duration_s as f64).ceil().max(1.0) as u64;
    let info = SessionInfo {
        scenario_toml: s.to_toml_string(),
        scenario_name: s.name.clone(),
        base_seed: 1,
        episodes,
        controller: "pid".into(),
        command_line: "skyhaul bench".into(),
    };
    let dir = std::env::temp_dir().join(format!("skyhaul-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let path = dir.join("bench.mcap");
    // Both runs fly through the same session loop as `fly`; only the recorder differs.
    let run = |record: bool| -> Result<(f64, f64), BenchError> {
        let recorder = if record {
            Some(Recorder::create(&path, &s, &info)?)
        } else {
            None
        };
        let mut sim_time = 0.0;
        let start = Instant::now();
        let mut session = Session::start(SessionParts {
            scenario: s.clone(),
            base_seed: 1,
            controller: ModalController::new(&s, Mode::Pid),
            recorder,
            bus: None,
            hold_mode: false,
        })?;
        for episode in 0..episodes {
            if episode > 0 {
                session.next_episode()?;
            }
            while !session.episode_done() {
                session.step(&[])?;
            }
            sim_time += session.end_episode()?.sim_time_s;
        }
        session.finish("the bench ended")?;
        Ok((sim_time, start.elapsed().as_secs_f64()))
    };
    // Alternating runs, medians: the machine is shared and noisy.
    let mut plain = Vec::new();
    let mut recording = Vec::new();
    let mut sim_time = 0.0;
    for _ in 0..RECORDING_ROUNDS {
        let (t, wall) = run(false)?;
        sim_time = t;
        plain.push(wall);
        recording.push(run(true)?.1);
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (plain_wall, recording_wall) = (median(&mut plain), median(&mut recording));
    let bytes = std::fs::metadata(&path)?.len() as f64;
    let start = Instant::now();
    let rec = Recording::read(&path)?;
    let outcome = replay(&rec, "bench", false)?;
    let verify_wall = start.elapsed().as_secs_f64();
    crate::ensure_or!(
        outcome.first_difference.is_none(),
        BenchError::Other,
        "bench recording does not replay: {:?}",
        outcome.first_difference
    );
    std::fs::remove_dir_all(&dir).ok();
    Ok(RecordingBenchResult {
        sim_time_s: sim_time,
        realtime_factor_plain: sim_time / plain_wall,
        realtime_factor_recording: sim_time / recording_wall,
        overhead_percent: 100.0 * (recording_wall - plain_wall) / plain_wall,
        bytes_per_sim_minute: bytes / (sim_time / 60.0),
        replay_verify_realtime_factor: sim_time / verify_wall,
    })
}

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
) -> Result<BusBenchResult, BenchError> {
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
        .map_err(|e| BenchError::Other(e.to_string()))?;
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
    let fly = |publish: bool| -> Result<f64, BenchError> {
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

/// The f32 FMA peak, measured: `threads` threads each run 16 independent register-only FMA
/// chains on the widest vectors the CPU has, for about `seconds`. GFLOP/s over all threads.
pub fn measure_fma_peak(threads: usize, seconds: f64) -> f64 {
    let per_thread = |_| {
        let mut iters = 1u64 << 16;
        loop {
            let t = Instant::now();
            let flops = fma_chains(iters);
            let wall = t.elapsed().as_secs_f64();
            if wall >= seconds || iters >= 1 << 40 {
                return flops / wall / 1e9;
            }
            iters *= 2;
        }
    };
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads.max(1))
            .map(|i| scope.spawn(move || per_thread(i)))
            .collect();
        handles.into_iter().map(|h| h.join().unwrap_or(0.0)).sum()
    })
}

/// Runs `iters` rounds of 16 FMA chains; returns the floating-point operations done.
fn fma_chains(iters: u64) -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::*;
        #[target_feature(enable = "avx512f")]
        fn chains512(iters: u64) -> f32 {
            let (a, b) = (_mm512_set1_ps(0.999_999), _mm512_set1_ps(1e-7));
            let mut acc = [_mm512_set1_ps(1.0); 16];
            for _ in 0..iters {
                for v in acc.iter_mut() {
                    *v = _mm512_fmadd_ps(*v, a, b);
                }
            }
            let mut sum = _mm512_setzero_ps();
            for v in acc {
                sum = _mm512_add_ps(sum, v);
            }
            _mm512_reduce_add_ps(sum)
        }
        #[target_feature(enable = "avx2,fma")]
        fn chains256(iters: u64) -> f32 {
            let (a, b) = (_mm256_set1_ps(0.999_999), _mm256_set1_ps(1e-7));
            let mut acc = [_mm256_set1_ps(1.0); 16];
            for _ in 0..iters {
                for v in acc.iter_mut() {
                    *v = _mm256_fmadd_ps(*v, a, b);
                }
            }
            let mut out = [0.0f32; 8];
            let mut sum = _mm256_setzero_ps();
            for v in acc {
                sum = _mm256_add_ps(sum, v);
            }
            // SAFETY: `out` holds 8 floats.
            unsafe { _mm256_storeu_ps(out.as_mut_ptr(), sum) };
            out.iter().sum()
        }
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F.
            std::hint::black_box(unsafe { chains512(std::hint::black_box(iters)) });
            return iters as f64 * 16.0 * 16.0 * 2.0;
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has AVX2 and FMA.
            std::hint::black_box(unsafe { chains256(std::hint::black_box(iters)) });
            return iters as f64 * 16.0 * 8.0 * 2.0;
        }
    }
    let mut acc = [1.0f32; 16];
    for _ in 0..std::hint::black_box(iters) {
        for v in acc.iter_mut() {
            *v = v.mul_add(0.999_999, 1e-7);
        }
    }
    std::hint::black_box(acc);
    iters as f64 * 16.0 * 2.0
}

/// Timings of one planner configuration.
#[derive(Debug, Clone, Serialize)]
pub struct PlanTiming {
    /// Median wall time of one planning step, ms (after one warm-up call).
    pub median_ms: f64,
    /// Every timed call, ms.
    pub calls_ms: Vec<f64>,
    /// Network operations of one planning step, GFLOP.
    pub gflop_per_plan: f64,
    /// Those over the median time, GFLOP/s.
    pub gflops: f64,
    /// That as a percentage of the measured FMA peak of the threads used.
    pub percent_of_peak: f64,
}

/// Planning figures (3-drone state 45, joint action 12, B = 5 members of 4 × 200 SiLU).
#[derive(Debug, Clone, Serialize)]
pub struct PlanningBenchResult {
    /// The CPU.
    pub cpu: CpuInfo,
    /// Threads the planner used.
    pub threads: usize,
    /// Kernel path of the forward.
    pub kernel: String,
    /// Measured f32 FMA peak of one thread, GFLOP/s.
    pub fma_peak_gflops_one_thread: f64,
    /// Measured f32 FMA peak of `threads` threads together, GFLOP/s.
    pub fma_peak_gflops: f64,
    /// Random shooting N = 1000, H = 15, P = 20.
    pub random_shooting: PlanTiming,
    /// CEM population 400, 5 iterations, 40 elites, H = 15, P = 20.
    pub cem: PlanTiming,
    /// Random shooting: median ms per planning step (as before; = `random_shooting.median_ms`).
    pub random_shooting_ms: f64,
    /// CEM: median ms per planning step (= `cem.median_ms`).
    pub cem_ms: f64,
    /// The kernel's forward on one thread, 4,000 rows per member, GFLOP/s, per path.
    pub forward_gflops_by_path: std::collections::BTreeMap<String, f64>,
    /// The forward on the path in use, one thread, GFLOP/s.
    pub forward_gflops: f64,
    /// dfdx's forward of the same rows and weights, GFLOP/s.
    pub dfdx_forward_gflops: f64,
    /// Kernel forward speed-up over dfdx.
    pub fused_speedup: f64,
    /// Training samples per second (B = 5, batch 256, Gaussian NLL + Adam), each member's row
    /// counted once, on the kernel trainer (the default).
    pub training_samples_per_s: f64,
    /// The kernel trainer's arithmetic rate, GFLOP/s (the backward counted as twice the forward).
    pub training_gflops: f64,
    /// The same training on dfdx (`--trainer dfdx`, the reference), samples per second.
    pub training_samples_per_s_dfdx: f64,
    /// The same planning steps with `--precision bf16` (AMX), where the CPU has it.
    pub bf16: Option<Bf16PlanningResult>,
}

/// Planning figures in bf16 on AMX.
#[derive(Debug, Clone, Serialize)]
pub struct Bf16PlanningResult {
    /// Measured bf16 tile-product peak of one thread, GFLOP/s.
    pub amx_peak_gflops_one_thread: f64,
    /// Of `threads` threads together, GFLOP/s.
    pub amx_peak_gflops: f64,
    /// Random shooting N = 1000 (percent of the bf16 peak of the threads used).
    pub random_shooting: PlanTiming,
    /// CEM 400 × 5.
    pub cem: PlanTiming,
    /// The bf16 forward on one thread, in calls of 64 rows, GFLOP/s.
    pub forward_gflops: f64,
}

/// The measured bf16 AMX peak of `threads` threads running at once, GFLOP/s.
pub fn measure_amx_peak(threads: usize, seconds: f64) -> f64 {
    let per_thread = |_| {
        let mut iters = 1u64 << 12;
        loop {
            let t = Instant::now();
            let flops = crate::nn::amx::peak_loop(iters);
            let wall = t.elapsed().as_secs_f64();
            if wall >= seconds || iters >= 1 << 40 {
                return flops / wall / 1e9;
            }
            iters *= 2;
        }
    };
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads.max(1))
            .map(|i| scope.spawn(move || per_thread(i)))
            .collect();
        handles.into_iter().map(|h| h.join().unwrap_or(0.0)).sum()
    })
}

/// Measures planning (`plans` timed calls per optimizer after a warm-up, on `threads`
/// threads), forward and training speed.
pub fn bench_planning(
    base: &Scenario,
    threads: usize,
    plans: usize,
) -> Result<PlanningBenchResult, BenchError> {
    use crate::nn::kernel::{Buffers, KernelPath, PackedMember};
    use crate::nn::lanes::{forward_lanes, LanesMember};
    use crate::pets::model::{Ensemble, TrainConfig};
    use crate::pets::planner::{MpcController, Optimizer, PlannerConfig, Propagation};
    use crate::pets::trainer::{dfdx_forward, train};
    let s = base.clone();
    let model = Ensemble::random(45, 12, 3, true, &[200, 200, 200, 200], 5, 7);
    let packed: Vec<PackedMember> = model.members.iter().map(PackedMember::pack).collect();
    let flops_per_row = packed[0].flops_per_row();
    let start_state = crate::sim::Simulation::new(&s, 1)?.true_state();
    let goal = rapier3d::glamx::Vec3::new(3.0, -2.0, 3.0);
    let kernel = KernelPath::from_env().map_err(BenchError::Other)?;
    let fma_peak_gflops_one_thread = measure_fma_peak(1, 0.3);
    let fma_peak_gflops = measure_fma_peak(threads, 0.3);
    let time_plans = |cfg: PlannerConfig, peak_gflops: f64| -> Result<PlanTiming, BenchError> {
        let row_steps_per_sequence = (cfg.particles * cfg.horizon) as f64;
        let mut mpc = MpcController::new(&s, model.clone(), cfg)?;
        mpc.set_threads(threads);
        mpc.plan(&start_state, goal);
        // Every optimizer says how many sequences a plan evaluated (iCEM's population shrinks).
        let sequences = crate::control::Controller::diagnostics(&mpc)["sequences"]
            .as_u64()
            .unwrap_or(0) as f64;
        let calls_ms: Vec<f64> = (0..plans.max(1))
            .map(|_| {
                let t = Instant::now();
                mpc.plan(&start_state, goal);
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        let mut sorted = calls_ms.clone();
        sorted.sort_by(f64::total_cmp);
        let median_ms = sorted[sorted.len() / 2];
        let gflop_per_plan = sequences * row_steps_per_sequence * flops_per_row / 1e9;
        let gflops = gflop_per_plan / (median_ms / 1e3);
        Ok(PlanTiming {
            median_ms,
            calls_ms,
            gflop_per_plan,
            gflops,
            percent_of_peak: 100.0 * gflops / peak_gflops,
        })
    };
    let rs = PlannerConfig {
        optimizer: Optimizer::Random,
        horizon: 15,
        sequences: 1000,
        particles: 20,
        propagation: Propagation::TsInf,
        ..PlannerConfig::default()
    };
    let cem = PlannerConfig {
        optimizer: Optimizer::Cem,
        horizon: 15,
        sequences: 400,
        particles: 20,
        elites: 40,
        iterations: 5,
        propagation: Propagation::TsInf,
        ..PlannerConfig::default()
    };
    let random_shooting = time_plans(rs.clone(), fma_peak_gflops)?;
    let cem_timing = time_plans(cem.clone(), fma_peak_gflops)?;
    let bf16 = if crate::nn::amx::available() {
        use crate::pets::planner::Precision;
        let amx_peak_gflops = measure_amx_peak(threads, 0.3);
        let in_bf16 = |c: &PlannerConfig| PlannerConfig {
            precision: Precision::Bf16,
            ..c.clone()
        };
        let random_shooting = time_plans(in_bf16(&rs), amx_peak_gflops)?;
        let cem = time_plans(in_bf16(&cem), amx_peak_gflops)?;
        let member = crate::nn::amx::Bf16Member::pack(&model.members[0]);
        let rows = 4_000;
        let x: Vec<f32> = (0..rows * 57).map(|i| ((i as f32) * 0.001).sin()).collect();
        let mut buffers = crate::nn::amx::Bf16Buffers::default();
        crate::nn::amx::forward(&member, &x, 57, 64, &mut buffers);
        let t = Instant::now();
        for _ in 0..model.members.len() {
            for r0 in (0..rows).step_by(64) {
                let n = 64.min(rows - r0);
                crate::nn::amx::forward(&member, &x[r0 * 57..], 57, n, &mut buffers);
            }
        }
        let forward_gflops =
            flops_per_row * (rows * model.members.len()) as f64 / t.elapsed().as_secs_f64() / 1e9;
        Some(Bf16PlanningResult {
            amx_peak_gflops_one_thread: measure_amx_peak(1, 0.3),
            amx_peak_gflops,
            random_shooting,
            cem,
            forward_gflops,
        })
    } else {
        None
    };
    let cem = cem_timing;

    // The forward alone, one thread: 4,000 rows through each member, in calls of 64 rows in
    // lanes as the planner's tiles make them (`lanes::forward_lanes`; a tile's activations stay
    // in cache, 4,000 rows at once would measure the memory instead).
    let rows: usize = 4_000;
    let tile = crate::pets::imagined::LANES;
    let x: Vec<f32> = (0..rows * 57).map(|i| ((i as f32) * 0.001).sin()).collect();
    // The same rows, tile by tile, input after input.
    let x_t: Vec<f32> = (0..rows.div_ceil(tile))
        .flat_map(|t| {
            let x = &x;
            (0..57).flat_map(move |k| {
                (0..tile).map(move |r| x.get((t * tile + r) * 57 + k).copied().unwrap_or(0.0))
            })
        })
        .collect();
    let lanes: Vec<LanesMember> = packed.iter().map(LanesMember::pack).collect();
    let flops = flops_per_row * (rows * packed.len()) as f64;
    let mut buffers = Buffers::default();
    let mut time_forward = |path: KernelPath, rows: usize| {
        forward_lanes(path, &lanes[0], &x_t, tile, tile.min(rows), &mut buffers);
        let t = Instant::now();
        for member in &lanes {
            for (i, r0) in (0..rows).step_by(tile).enumerate() {
                let n = tile.min(rows - r0);
                let x = &x_t[i * 57 * tile..(i + 1) * 57 * tile];
                forward_lanes(path, member, x, tile, n, &mut buffers);
            }
        }
        flops_per_row * (rows * packed.len()) as f64 / t.elapsed().as_secs_f64() / 1e9
    };
    let mut forward_gflops_by_path = std::collections::BTreeMap::new();
    for path in KernelPath::supported_paths() {
        // The scalar path is slow (a library call per multiply-add): fewer rows.
        let n = if path == KernelPath::Scalar { 40 } else { rows };
        forward_gflops_by_path.insert(path.name().to_string(), time_forward(path, n));
    }
    let forward_gflops = forward_gflops_by_path[kernel.name()];
    let t = Instant::now();
    for m in 0..packed.len() {
        dfdx_forward(&model, m, &x, rows);
    }
    let dfdx_forward_gflops = flops / t.elapsed().as_secs_f64() / 1e9;

    let mut small = s.clone();
    small.episode.duration_s = 30.0;
    let mut builder = crate::pets::dataset::DatasetBuilder::new(&small);
    let mut controller =
        crate::control::modal::ModalController::new(&small, crate::control::Mode::Pid);
    builder.fly(
        &small,
        &mut controller,
        1..2,
        &|_, _| Vec::new(),
        &mut || {},
    )?;
    let data = builder.finish();
    let cfg = TrainConfig {
        hidden_layers: 4,
        hidden_units: 200,
        // Five passes, so that the figure is not one epoch's start-up.
        epochs: 5,
        threads,
        ..TrainConfig::default()
    };
    let (_, report) = train(&data, &small, &cfg, &mut |_| {})?;
    let dfdx_cfg = TrainConfig {
        trainer: crate::pets::model::Trainer::Dfdx,
        ..cfg.clone()
    };
    let (_, dfdx_report) = train(&data, &small, &dfdx_cfg, &mut |_| {})?;
    Ok(PlanningBenchResult {
        cpu: CpuInfo::detect(),
        threads,
        kernel: kernel.name().into(),
        fma_peak_gflops_one_thread,
        fma_peak_gflops,
        random_shooting_ms: random_shooting.median_ms,
        cem_ms: cem.median_ms,
        random_shooting,
        cem,
        forward_gflops_by_path,
        forward_gflops,
        dfdx_forward_gflops,
        fused_speedup: forward_gflops / dfdx_forward_gflops,
        training_samples_per_s: report.samples_per_s,
        training_gflops: report.samples_per_s * 3.0 * flops_per_row / 1e9,
        training_samples_per_s_dfdx: dfdx_report.samples_per_s,
        bf16,
    })
}

/// The shipped model flying MPC at given planner settings, as live flight would.
#[derive(Debug, Clone, Serialize)]
pub struct LiveMpcBenchResult {
    /// Planner settings.
    pub planner: crate::pets::planner::PlannerConfig,
    /// Hidden layers × units of the model.
    pub network: String,
    /// Control period, ms (the budget of one plan).
    pub control_period_ms: f64,
    /// Mean time of one control step (plan + physics), ms.
    pub step_ms_mean: f64,
    /// Median step time, ms.
    pub step_ms_p50: f64,
    /// 99th percentile of the step time, ms.
    pub step_ms_p99: f64,
    /// Longest step, ms.
    pub step_ms_max: f64,
    /// Steps that took longer than the control period.
    pub steps_over_period: usize,
    /// CEM iterations a plan ran on average (fewer than the settings' when the deadline
    /// stopped it).
    pub mean_iterations: f64,
    /// Imagined row-steps per plan on average (sequences × particles × horizon × iterations).
    pub mean_row_steps_per_plan: f64,
    /// Steps timed.
    pub steps: usize,
    /// Simulated time over wall time: ≥ 1 keeps up with real time.
    pub realtime_factor: f64,
    /// Episodes flown and how many succeeded.
    pub episodes: u64,
    /// Successful episodes.
    pub successes: u64,
    /// Episodes that ended with the payload within the success radius.
    pub held_at_end: u64,
}

/// Flies `episodes` episodes (seeds from 7000) of `s` with `model` under `cfg`, timing each
/// control step.
pub fn bench_live_mpc(
    s: &Scenario,
    model: crate::pets::model::Ensemble,
    cfg: crate::pets::planner::PlannerConfig,
    episodes: u64,
) -> Result<LiveMpcBenchResult, BenchError> {
    use crate::control::Controller;
    use crate::episode::{episode_seed, EpisodeRunner};
    let network = format!(
        "{} × {}",
        model.members[0].layers.len().saturating_sub(1),
        model.members[0].layers[0].outputs
    );
    let mut mpc = crate::pets::planner::MpcController::new(s, model, cfg.clone())?;
    let mut steps_ms = Vec::new();
    crate::ensure_or!(
        episodes > 0,
        BenchError::Other,
        "live MPC is measured over at least one episode (--mpc-episodes)"
    );
    let (mut iterations, mut sequences) = (0u64, 0u64);
    let mut successes = 0;
    let mut held_at_end = 0;
    let started = Instant::now();
    let mut sim_s = 0.0;
    for episode in 0..episodes {
        let mut runner = EpisodeRunner::new(s, episode, episode_seed(7000, episode))?;
        mpc.reset();
        loop {
            let t = Instant::now();
            let report = runner.step(&mut mpc, &[])?;
            steps_ms.push(t.elapsed().as_secs_f64() * 1e3);
            let d = mpc.diagnostics();
            iterations += d["iterations"].as_u64().unwrap_or(0);
            sequences += d["sequences"].as_u64().unwrap_or(0);
            if report.termination.is_some() {
                let summary = runner.summary();
                successes += u64::from(summary.success);
                held_at_end += u64::from(summary.held_at_end);
                sim_s += summary.sim_time_s;
                break;
            }
        }
    }
    let wall = started.elapsed().as_secs_f64();
    steps_ms.sort_by(f64::total_cmp);
    let quantile =
        |q: f64| steps_ms[((steps_ms.len() as f64 * q) as usize).min(steps_ms.len() - 1)];
    let period_ms = s.world.control_dt_s as f64 * 1e3;
    let row_steps_per_sequence = (cfg.particles * cfg.horizon) as f64;
    Ok(LiveMpcBenchResult {
        planner: cfg,
        network,
        control_period_ms: period_ms,
        step_ms_mean: steps_ms.iter().sum::<f64>() / steps_ms.len() as f64,
        step_ms_p50: quantile(0.5),
        step_ms_p99: quantile(0.99),
        step_ms_max: steps_ms[steps_ms.len() - 1],
        steps_over_period: steps_ms.iter().filter(|t| **t > period_ms).count(),
        mean_iterations: iterations as f64 / steps_ms.len() as f64,
        mean_row_steps_per_plan: sequences as f64 / steps_ms.len() as f64 * row_steps_per_sequence,
        steps: steps_ms.len(),
        realtime_factor: sim_s / wall,
        episodes,
        successes,
        held_at_end,
    })
}
