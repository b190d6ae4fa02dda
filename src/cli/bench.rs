//! `skyhaul bench`: the measurements, as a table or JSON.

use super::*;

/// Arguments of `skyhaul bench`.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
    /// Simulated seconds flown per measurement.
    #[arg(long, default_value_t = 120.0)]
    pub sim_seconds: f64,
    /// Episodes of live MPC with the shipped model.
    #[arg(long, default_value_t = 2)]
    pub mpc_episodes: u64,
    /// Only the live-MPC measurement.
    #[arg(long)]
    pub mpc_only: bool,
    /// Only the planning, forward and training measurements.
    #[arg(long, conflicts_with = "mpc_only")]
    pub planning_only: bool,
    /// Only the recording measurement (its overhead on a PID flight, in one run; JSON).
    #[arg(long, conflicts_with_all = ["mpc_only", "planning_only"])]
    pub recording_only: bool,
    /// Planner settings of the live-MPC measurement (and `--threads` for every planning one);
    /// `--model` picks the model it flies.
    #[command(flatten)]
    pub planner: PlannerArgs,
    /// Only the dashboard's real time while `l` trains a model (teleop from the scripted
    /// operator, then MPC with the shipped model; JSON).
    #[arg(long, conflicts_with_all = ["mpc_only", "planning_only", "recording_only"])]
    pub dashboard_training: bool,
    /// The model `--dashboard-training` trains.
    #[command(flatten)]
    pub train: TrainOpts,
    /// Only the simulation speed of 1, 3 and 8 drones (JSON; `--sim-seconds` each).
    #[arg(long, conflicts_with_all = ["mpc_only", "planning_only", "recording_only", "dashboard_training"])]
    pub sim_only: bool,
    /// Timed planning steps per optimizer (after one warm-up); the median is reported.
    #[arg(long, default_value_t = 5)]
    pub plans: usize,
    /// Only the bus on loopback: latency, what publishing costs, 20 subscribers at 16x, and a
    /// subscriber that stopped reading (JSON).
    #[arg(long, conflicts_with_all = ["mpc_only", "planning_only", "recording_only", "dashboard_training", "sim_only"])]
    pub bus_only: bool,
    /// Only the soak: `--soak-hours` simulated hours in the dashboard's loop at its top speed,
    /// recording in hourly pieces, with a live and a stalled subscriber (JSON; exits 1 unless
    /// memory, real-time factor, events and every piece's replay hold).
    #[arg(long, conflicts_with_all = ["mpc_only", "planning_only", "recording_only", "dashboard_training", "sim_only"])]
    pub soak: bool,
    /// Simulated hours of `--soak`.
    #[arg(long, default_value_t = 6.0)]
    pub soak_hours: f64,
    /// Where `--soak` records (kept); default a temporary folder, removed after.
    #[arg(long, value_name = "DIR")]
    pub soak_dir: Option<PathBuf>,
    /// Override a field of the default scenario the benches fly, `FIELD=VALUE` (repeatable):
    /// `--mpc-only --set reward.pendulum_weight=5` times the planner with the costs it flies.
    #[arg(long = "set", value_name = "FIELD=VALUE")]
    pub set: Vec<String>,
    /// The scenario the benches fly and plan (default: the embedded default); `--mpc-only`
    /// flies its shipped model unless `--model` names one.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
}

pub(super) fn bench_cmd(args: BenchArgs) -> anyhow::Result<ExitCode> {
    let base = load_scenario(args.scenario.as_ref())?.with_overrides(&args.set)?;
    // The shipped model at the default planner settings: does live MPC keep up?
    let threads = args
        .planner
        .threads
        .unwrap_or_else(crate::nn::cpu::default_threads);
    // Live flight: the planner works to the deadline of a paced session.
    let measure_live_mpc = |model| {
        let mut cfg = args.planner.config(&base, 1);
        cfg.threads = threads;
        cfg.deadline_s = Some(cfg.live_deadline_s(base.world.control_dt_s, 1.0));
        crate::bench::bench_live_mpc(&base, model, cfg, args.mpc_episodes)
    };
    if args.bus_only {
        let bus = crate::bench::bench_bus(&base, 10.0, args.sim_seconds)?;
        return print_with_cpu("bus", serde_json::to_value(bus)?, 0.5);
    }
    if args.soak {
        let dir = args.soak_dir.clone().unwrap_or_else(|| {
            std::env::temp_dir().join(format!("skyhaul-soak-{}", std::process::id()))
        });
        let learning = crate::tui::learning::LiveLearning {
            train: args.train.config(1, 1)?,
            planner: args.planner.config(&base, 1),
            models_prefix: PathBuf::new(),
            window_s: TuiArgs::default().learn_window_s,
        };
        let split = crate::record::SplitPolicy {
            every_s: Some(DASHBOARD_SPLIT_S),
            ..Default::default()
        };
        let soak =
            crate::tui::soak_bench::bench_soak(&base, args.soak_hours, &dir, split, learning);
        if args.soak_dir.is_none() {
            let _ = std::fs::remove_dir_all(&dir);
        }
        let soak = soak?;
        let passed = soak.passed;
        print_with_cpu("soak", serde_json::to_value(soak)?, 0.5)?;
        return Ok(if passed {
            ExitCode::SUCCESS
        } else {
            ExitCode::from(1)
        });
    }
    if args.mpc_only {
        let (model, _) = load_model(args.planner.model.as_ref(), &base)?;
        // Its fields at the top level, as before, beside the machine's.
        let mut doc = serde_json::to_value(measure_live_mpc(model)?)?;
        add_cpu(&mut doc, 0.5);
        println!("{}", serde_json::to_string_pretty(&doc)?);
        return Ok(ExitCode::SUCCESS);
    }
    if args.planning_only {
        let planning = crate::bench::bench_planning(&base, threads, args.plans)?;
        println!("{}", serde_json::to_string_pretty(&planning)?);
        return Ok(ExitCode::SUCCESS);
    }
    if args.recording_only {
        let recording = crate::bench::bench_recording(&base, args.sim_seconds)?;
        let doc =
            serde_json::json!({ "cpu": crate::nn::cpu::CpuInfo::detect(), "recording": recording });
        println!("{}", serde_json::to_string_pretty(&doc)?);
        return Ok(ExitCode::SUCCESS);
    }
    if args.dashboard_training {
        let (model, label) = load_model(args.planner.model.as_ref(), &base)?;
        let planner = args.planner.config(&base, 1);
        let learning = crate::tui::learning::LiveLearning {
            train: args
                .train
                .config(1, (crate::nn::cpu::default_threads() / 2).max(1))?,
            planner: planner.clone(),
            models_prefix: PathBuf::new(),
            window_s: TuiArgs::default().learn_window_s,
        };
        let mut figures = Vec::new();
        for mode in [Mode::Teleop, Mode::Mpc] {
            let mpc = Ok(crate::tui::live::MpcSetup {
                model: model.clone(),
                planner: planner.clone(),
                label: label.clone(),
            });
            figures.push(crate::tui::training_bench::bench_dashboard_training(
                &base,
                mode,
                mpc,
                learning.clone(),
                args.sim_seconds,
            )?);
        }
        return print_with_cpu("dashboard_training", serde_json::to_value(figures)?, 0.5);
    }
    let mut results = Vec::new();
    for drones in [1, 3, 8] {
        let r = bench_simulation(&base, drones, args.sim_seconds)?;
        if !args.json && !args.sim_only {
            println!(
                "{} drones: {:.0} physics steps/s, {:.0}× real time ({:.1} s simulated in {:.2} s)",
                r.drones, r.physics_steps_per_s, r.realtime_factor, r.sim_time_s, r.wall_time_s
            );
        }
        results.push(r);
    }
    if args.sim_only {
        return print_with_cpu("simulation", serde_json::to_value(results)?, 0.2);
    }
    let recording = crate::bench::bench_recording(&base, args.sim_seconds)?;
    if !args.json {
        println!(
            "recording (3 drones): {:.0}× real time recording vs {:.0}× without ({:.1}% overhead), {:.0} bytes per simulated minute; replay --verify {:.0}× real time",
            recording.realtime_factor_recording,
            recording.realtime_factor_plain,
            recording.overhead_percent,
            recording.bytes_per_sim_minute,
            recording.replay_verify_realtime_factor
        );
    }
    let bus = crate::bench::bench_bus(&base, 10.0, args.sim_seconds)?;
    if !args.json {
        println!(
            "zenoh (3 drones, loopback): latency p50 {:.3} ms p99 {:.3} ms, {} of {} states received, {:.0} msg/s at the control rate; {:.0}× real time publishing vs {:.0}× without; at 16× {:.2}× with 20 subscribers vs {:.2}× without; flat out {:.0}× with 20, {:.0}× with one stalled",
            bus.latency_p50_ms,
            bus.latency_p99_ms,
            bus.states_received,
            bus.states_sent,
            bus.messages_per_s,
            bus.realtime_factor_publishing,
            bus.realtime_factor_plain,
            bus.realtime_factor_16x_20_subscribers,
            bus.realtime_factor_16x,
            bus.realtime_factor_20_subscribers,
            bus.realtime_factor_stalled_subscriber
        );
    }
    let planning = crate::bench::bench_planning(&base, threads, args.plans)?;
    if !args.json {
        println!(
            "planning ({}, {} threads, {} kernel, FMA peak {:.0} GFLOP/s; 45-state, 12-action, 5 × 4×200 SiLU): random shooting N=1000 H=15 P=20 {:.0} ms ({:.0}% of peak); CEM 400×5 it, 40 elites, H=15 P=20 {:.0} ms ({:.0}% of peak); planner version {}: random shooting {:.0} ms ({:.0}%), CEM {:.0} ms ({:.0}%); forward {:.1} GFLOP/s on one thread vs {:.1} dfdx ({:.2}× faster); training {:.0} samples/s ({:.0} GFLOP/s; dfdx {:.0} samples/s)",
            planning.cpu.model,
            planning.threads,
            planning.kernel,
            planning.fma_peak_gflops,
            planning.random_shooting_ms,
            planning.random_shooting.percent_of_peak,
            planning.cem_ms,
            planning.cem.percent_of_peak,
            planning.previous_version.version,
            planning.previous_version.random_shooting.median_ms,
            planning.previous_version.random_shooting.percent_of_peak,
            planning.previous_version.cem.median_ms,
            planning.previous_version.cem.percent_of_peak,
            planning.forward_gflops,
            planning.dfdx_forward_gflops,
            planning.fused_speedup,
            planning.training_samples_per_s,
            planning.training_gflops,
            planning.training_samples_per_s_dfdx
        );
    }
    let live_mpc = match load_model(None, &base) {
        // `--mpc-episodes 0`: not measured.
        Ok(_) if args.mpc_episodes == 0 => None,
        Ok((model, _)) => {
            let r = measure_live_mpc(model)?;
            if !args.json {
                println!(
                    "live MPC (shipped model {}, default planner): {:.1} ms per control step (p50 {:.1}, p99 {:.1}, {} of {} over) of a {:.0} ms period, {:.2}× real time, {}/{} episodes succeeded, {} held at end",
                    r.network,
                    r.step_ms_mean,
                    r.step_ms_p50,
                    r.step_ms_p99,
                    r.steps_over_period,
                    r.steps,
                    r.control_period_ms,
                    r.realtime_factor,
                    r.successes,
                    r.episodes,
                    r.held_at_end
                );
            }
            Some(r)
        }
        Err(e) => {
            eprintln!("live MPC not measured: {e}");
            None
        }
    };
    if args.json {
        let profile = if cfg!(debug_assertions) {
            "debug"
        } else {
            "release"
        };
        let doc = serde_json::json!({
            "bench": "simulation", "profile": profile, "threads": threads,
            "results": results, "recording": recording, "zenoh": bus, "planning": planning,
            "live_mpc": live_mpc,
        });
        println!("{}", serde_json::to_string_pretty(&doc)?);
    }
    Ok(ExitCode::SUCCESS)
}

/// Adds the CPU and its one-thread FMA peak (measured for `peak_s` seconds) to a bench's JSON
/// object: the CPU changes between sessions, so every figure names it.
fn add_cpu(doc: &mut serde_json::Value, peak_s: f64) {
    doc["cpu"] = serde_json::json!(crate::nn::cpu::CpuInfo::detect());
    doc["fma_peak_gflops_1_thread"] = crate::bench::measure_fma_peak(1, peak_s).into();
}

/// Prints one measurement as JSON under `key`, beside the CPU and its one-thread FMA peak
/// (measured for `peak_s` seconds), and ends the command.
fn print_with_cpu(key: &str, value: serde_json::Value, peak_s: f64) -> anyhow::Result<ExitCode> {
    let mut doc = serde_json::json!({});
    add_cpu(&mut doc, peak_s);
    doc[key] = value;
    println!("{}", serde_json::to_string_pretty(&doc)?);
    Ok(ExitCode::SUCCESS)
}
