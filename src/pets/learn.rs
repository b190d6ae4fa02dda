//! The PETS loop (Chua et al. 2018, algorithm 1; thesis algorithm 2): initial data from the PID
//! team with exploration noise on the leader's stick, then K iterations of train → fly the MPC
//! with the new model → add what it flew; the final model learns from all of it. Bit-reproducible
//! for a seed; the caller is told of every phase and step (progress bars, wall time per phase).

use super::dataset::DatasetBuilder;
use super::model::{train, Ensemble, TrainConfig};
use super::planner::{MpcController, PlannerConfig};
use crate::control::modal::ModalController;
use crate::control::{Explore, Mode};
use crate::scenario::Scenario;
use serde::Serialize;

/// What a `learn` run does.
#[derive(Debug, Clone)]
pub struct LearnPlan {
    /// Seed of data collection, training and planning.
    pub seed: u64,
    /// Episodes of initial PID data.
    pub initial_episodes: u64,
    /// Exploration noise on the leader's stick in the initial data.
    pub action_noise: f32,
    /// Aggregation iterations K.
    pub iterations: usize,
    /// MPC episodes per iteration.
    pub mpc_episodes: u64,
    /// Training settings (every iteration and the final model).
    pub train: TrainConfig,
    /// The planner; iteration `k` plans with seed `seed + k`.
    pub planner: PlannerConfig,
}

/// What one aggregation iteration gave (`learn` prints it as a JSON line).
#[derive(Debug, Clone, Serialize)]
pub struct IterationReport {
    /// Iteration, from 1.
    pub iteration: usize,
    /// Rows in the dataset after this iteration's flights were added.
    pub dataset_rows: usize,
    /// Validation mean squared error of this iteration's model (normalized targets).
    pub validation_mse: f32,
    /// Validation Gaussian negative log-likelihood.
    pub validation_nll: f32,
    /// The mean squared error of predicting no change, for comparison.
    pub constant_baseline_mse: f32,
    /// Returns of the MPC episodes.
    pub episode_returns: Vec<f32>,
    /// Final payload errors of the MPC episodes, m.
    pub final_errors_m: Vec<f32>,
    /// Share of the MPC episodes that succeeded.
    pub success_rate: f64,
    /// Share of the MPC episodes that held the goal at their end.
    pub held_at_end_rate: f64,
}

/// Progress of a `learn` run.
#[derive(Debug)]
pub enum LearnProgress<'a> {
    /// A phase begins (`PID data`, `train 1`, `MPC 1`, …, `final train`) with `total` ticks.
    Begin {
        /// The phase.
        phase: &'a str,
        /// Ticks it will take (control steps or epochs).
        total: u64,
    },
    /// One control step flown or one epoch trained.
    Tick,
    /// The phase ended.
    End {
        /// The phase, as named for wall time (`PID data`, `iteration 1: training`, …).
        phase: &'a str,
    },
    /// An iteration's report.
    Iteration(&'a IterationReport),
}

/// Runs the loop on scenario `s`; returns the final model.
pub fn learn(
    s: &Scenario,
    plan: &LearnPlan,
    progress: &mut dyn FnMut(LearnProgress),
) -> super::Result<Ensemble> {
    let steps = s.control_steps_per_episode();
    let no_inputs = |_: u64, _: u64| Vec::new();
    let mut builder = DatasetBuilder::new(s);
    progress(LearnProgress::Begin {
        phase: "PID data",
        total: plan.initial_episodes * steps,
    });
    let mut pid = Explore::new(
        ModalController::new(s, Mode::Pid),
        s.team.leader,
        plan.action_noise,
        plan.seed,
    );
    builder.fly(
        s,
        &mut pid,
        plan.seed..plan.seed + plan.initial_episodes,
        &no_inputs,
        &mut || progress(LearnProgress::Tick),
    )?;
    progress(LearnProgress::End { phase: "PID data" });
    let mut data = builder.finish();
    let epochs = plan.train.epochs as u64;
    for k in 1..=plan.iterations {
        progress(LearnProgress::Begin {
            phase: &format!("train {k}"),
            total: epochs,
        });
        let (model, report) = train(&data, s, &plan.train, &mut |_, _| {
            progress(LearnProgress::Tick)
        })?;
        progress(LearnProgress::End {
            phase: &format!("iteration {k}: training"),
        });
        let planner = PlannerConfig {
            seed: plan.seed + k as u64,
            ..plan.planner.clone()
        };
        let mut mpc = MpcController::new(s, model, planner)?;
        let mut fresh = DatasetBuilder::new(s);
        progress(LearnProgress::Begin {
            phase: &format!("MPC {k}"),
            total: plan.mpc_episodes * steps,
        });
        // Seeds of MPC flights never meet the initial data's or another iteration's.
        let first = 1_000_000 * k as u64 + plan.seed;
        let summaries = fresh.fly(
            s,
            &mut mpc,
            first..first + plan.mpc_episodes,
            &no_inputs,
            &mut || progress(LearnProgress::Tick),
        )?;
        progress(LearnProgress::End {
            phase: &format!("iteration {k}: MPC flight"),
        });
        data.extend(&fresh.finish())?;
        let share = |n: usize| n as f64 / summaries.len().max(1) as f64;
        let iteration = IterationReport {
            iteration: k,
            dataset_rows: data.len(),
            validation_mse: report.validation_mse,
            validation_nll: report.validation_nll,
            constant_baseline_mse: report.constant_baseline_mse,
            episode_returns: summaries.iter().map(|s| s.return_).collect(),
            final_errors_m: summaries.iter().map(|s| s.final_payload_error_m).collect(),
            success_rate: share(summaries.iter().filter(|s| s.success).count()),
            held_at_end_rate: share(summaries.iter().filter(|s| s.held_at_end).count()),
        };
        progress(LearnProgress::Iteration(&iteration));
    }
    // The final model learns from everything gathered.
    progress(LearnProgress::Begin {
        phase: "final train",
        total: epochs,
    });
    let (model, _) = train(&data, s, &plan.train, &mut |_, _| {
        progress(LearnProgress::Tick)
    })?;
    progress(LearnProgress::End {
        phase: "final training",
    });
    Ok(model)
}
