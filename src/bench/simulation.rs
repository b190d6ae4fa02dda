//! Simulation speed: teams of 1, 3 and 8 drones flown by the PID team on the default scenario
//! (wind and noise on). Wall time is measured here, outside the simulation.

use super::*;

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
) -> anyhow::Result<SimBenchResult> {
    let s = scenario_with_drones(base, drones);
    s.validate()
        .map_err(|(f, m)| anyhow::anyhow!("bench scenario: {f}: {m}"))?;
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
