//! One planning step's time at the PETS paper's size (random shooting, CEM, in f32 and bf16)
//! against the kernel's peak.

use super::*;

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

/// The planning steps of [`PlanningBenchResult`] with the version before the default (the
/// default's gain over it, measured in the same run).
#[derive(Debug, Clone, Serialize)]
pub struct PreviousVersionTimings {
    /// The planner version timed (the default's predecessor).
    pub version: u32,
    /// Random shooting N = 1000.
    pub random_shooting: PlanTiming,
    /// CEM 400 × 5.
    pub cem: PlanTiming,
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
    /// Measured f32 FMA peak of one thread on the kernel's path, GFLOP/s.
    pub fma_peak_gflops_one_thread: f64,
    /// Measured f32 FMA peak of `threads` threads together on the kernel's path, GFLOP/s (what
    /// `percent_of_peak` divides by).
    pub fma_peak_gflops: f64,
    /// The measured FMA peak of every vector path this CPU runs, each at its best chain count.
    pub fma_peaks: Vec<FmaPeak>,
    /// Random shooting N = 1000, H = 15, P = 20.
    pub random_shooting: PlanTiming,
    /// CEM population 400, 5 iterations, 40 elites, H = 15, P = 20.
    pub cem: PlanTiming,
    /// Random shooting: median ms per planning step (as before; = `random_shooting.median_ms`).
    pub random_shooting_ms: f64,
    /// CEM: median ms per planning step (= `cem.median_ms`).
    pub cem_ms: f64,
    /// Random shooting and CEM as above with the version before the default
    /// (`--planner-version 4`: the SiLU without fused multiply-adds), timed right after the
    /// default version's.
    pub previous_version: PreviousVersionTimings,
    /// The kernel's forward on one thread, 4,000 rows per member, GFLOP/s, per path.
    pub forward_gflops_by_path: std::collections::BTreeMap<String, f64>,
    /// The forward on the path in use, one thread, GFLOP/s.
    pub forward_gflops: f64,
    /// dfdx's forward of the same rows and weights, GFLOP/s.
    pub dfdx_forward_gflops: f64,
    /// Kernel forward speed-up over dfdx.
    pub fused_speedup: f64,
    /// Training samples per second (B = 5, batch 256, Gaussian NLL + Adam), each member's row
    /// counted once, on the kernel trainer (the default): the median of three runs.
    pub training_samples_per_s: f64,
    /// Each of the three runs.
    pub training_runs_samples_per_s: Vec<f64>,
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

/// Measures planning (`plans` timed calls per optimizer after a warm-up, on `threads`
/// threads), forward and training speed.
pub fn bench_planning(
    base: &Scenario,
    threads: usize,
    plans: usize,
) -> anyhow::Result<PlanningBenchResult> {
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
    let kernel = KernelPath::from_env().map_err(anyhow::Error::msg)?;
    let fma_peaks: Vec<FmaPeak> = KernelPath::supported_paths()
        .into_iter()
        .filter_map(|p| measure_fma_peak_on(p, threads, 0.2))
        .collect();
    let on_path = fma_peaks
        .iter()
        .find(|p| p.path == kernel.name())
        .ok_or_else(|| anyhow::anyhow!("no FMA peak measured for the {} path", kernel.name()))?;
    let fma_peak_gflops_one_thread = on_path.gflops_one_thread;
    let fma_peak_gflops = on_path.gflops_all_threads;
    let time_plans = |cfg: PlannerConfig, peak_gflops: f64| -> anyhow::Result<PlanTiming> {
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
    let previous = crate::pets::planner::DEFAULT_PLANNER_VERSION - 1;
    let in_previous = |c: &PlannerConfig| PlannerConfig {
        version: previous,
        ..c.clone()
    };
    let previous_version = PreviousVersionTimings {
        version: previous,
        random_shooting: time_plans(in_previous(&rs), fma_peak_gflops)?,
        cem: time_plans(in_previous(&cem), fma_peak_gflops)?,
    };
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

    // Two minutes of PID flight (≈ 2,160 training rows: 8 batches of 256 an epoch), three
    // epochs, three times: the median. One 30 s flight's ten steps (before 2026-12-23) took
    // 0.15 s and read 62–90k samples/s for the same binary minutes apart on a shared machine.
    let mut small = s.clone();
    small.episode.duration_s = 120.0;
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
        epochs: 3,
        threads,
        ..TrainConfig::default()
    };
    let mut training_runs = Vec::new();
    for _ in 0..3 {
        let (_, report) = train(&data, &small, &cfg, &mut |_| {})?;
        training_runs.push(report.samples_per_s);
    }
    let mut sorted = training_runs.clone();
    sorted.sort_by(f64::total_cmp);
    let training_samples_per_s = sorted[sorted.len() / 2];
    let dfdx_cfg = TrainConfig {
        epochs: 1,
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
        fma_peaks,
        random_shooting_ms: random_shooting.median_ms,
        cem_ms: cem.median_ms,
        previous_version,
        random_shooting,
        cem,
        forward_gflops_by_path,
        forward_gflops,
        dfdx_forward_gflops,
        fused_speedup: forward_gflops / dfdx_forward_gflops,
        training_samples_per_s,
        training_runs_samples_per_s: training_runs,
        training_gflops: training_samples_per_s * 3.0 * flops_per_row / 1e9,
        training_samples_per_s_dfdx: dfdx_report.samples_per_s,
        bf16,
    })
}
