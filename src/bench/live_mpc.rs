//! The shipped model flying MPC as live flight would: each plan's time against the control
//! period.

use super::*;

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
) -> anyhow::Result<LiveMpcBenchResult> {
    use crate::control::Controller;
    use crate::episode::{episode_seed, EpisodeRunner};
    let network = format!(
        "{} × {}",
        model.members[0].layers.len().saturating_sub(1),
        model.members[0].layers[0].outputs
    );
    let mut mpc = crate::pets::planner::MpcController::new(s, model, cfg.clone())?;
    let mut steps_ms = Vec::new();
    anyhow::ensure!(
        episodes > 0,
        "live MPC is measured over at least one episode (--mpc-episodes)"
    );
    let (mut iterations, mut row_steps) = (0u64, 0u64);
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
            // Near the goal the rollouts may run fewer steps than the horizon.
            let steps = d["rollout_steps"].as_u64().unwrap_or(cfg.horizon as u64);
            row_steps += d["sequences"].as_u64().unwrap_or(0) * cfg.particles as u64 * steps;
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
        mean_row_steps_per_plan: row_steps as f64 / steps_ms.len() as f64,
        steps: steps_ms.len(),
        realtime_factor: sim_s / wall,
        episodes,
        successes,
        held_at_end,
    })
}
