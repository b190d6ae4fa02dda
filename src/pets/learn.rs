//! The PETS loop (Chua et al. 2018, algorithm 1; thesis algorithm 2): initial data (given
//! datasets — a teleop recording, say — and/or the PID team with exploration noise on the
//! leader's stick), then K iterations of train → fly the MPC
//! with the new model → add what it flew; the final model learns from all of it. Bit-reproducible
//! for a seed; the caller is told of every phase and step (progress bars, wall time per phase).

use super::dataset::{Dataset, DatasetBuilder};
use super::model::{Ensemble, TrainConfig};
use super::planner::{MpcController, PlannerConfig};
use super::trainer::train;
use crate::control::modal::ModalController;
use crate::control::{Explore, Mode};
use crate::scenario::Scenario;
use serde::Serialize;

/// What a `learn` run does.
#[derive(Debug, Clone)]
pub struct LearnPlan {
    /// Seed of data collection, training and planning.
    pub seed: u64,
    /// Initial data given (each with where it came from: a file, a recording), before the PID
    /// data.
    pub initial_data: Vec<(String, Dataset)>,
    /// Episodes of initial PID data (0: none, then `initial_data` must hold some).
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

/// Rows of the training data from one source.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DataSource {
    /// `data FILE`, `recording FILE`, `pid` (the initial PID flights) or `mpc K` (iteration K).
    pub source: String,
    /// Rows it gave (after the filter).
    pub rows: usize,
    /// Simulated time they cover, s.
    pub sim_time_s: f64,
}

/// What one aggregation iteration gave (`learn` prints it as a JSON line).
#[derive(Debug, Clone, Serialize)]
pub struct IterationReport {
    /// Iteration, from 1.
    pub iteration: usize,
    /// Rows in the dataset after this iteration's flights were added.
    pub dataset_rows: usize,
    /// Where this iteration's model's training data came from.
    pub trained_on: Vec<DataSource>,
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

impl DataSource {
    /// The rows of `d`, from `source`.
    fn of(source: String, d: &Dataset) -> DataSource {
        DataSource {
            source,
            rows: d.len(),
            sim_time_s: d.header.sim_time_s,
        }
    }
}

/// Appends `d` to the training data, noting its source.
fn add(
    data: &mut Option<Dataset>,
    sources: &mut Vec<DataSource>,
    source: String,
    d: &Dataset,
) -> super::Result<()> {
    sources.push(DataSource::of(source, d));
    match data.as_mut() {
        Some(all) => all.extend(d),
        None => {
            *data = Some(d.clone());
            Ok(())
        }
    }
}

/// Runs the loop on scenario `s`; returns the final model.
pub fn learn(
    s: &Scenario,
    plan: &LearnPlan,
    progress: &mut dyn FnMut(LearnProgress),
) -> super::Result<Ensemble> {
    let steps = s.control_steps_per_episode();
    let no_inputs = |_: u64, _: u64| Vec::new();
    let mut sources: Vec<DataSource> = Vec::new();
    let mut data: Option<Dataset> = None;
    for (source, d) in &plan.initial_data {
        add(&mut data, &mut sources, source.clone(), d)?;
    }
    if plan.initial_episodes > 0 {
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
        add(&mut data, &mut sources, "pid".into(), &builder.finish())?;
    }
    let mut data = match data {
        Some(d) if !d.is_empty() => d,
        _ => {
            return Err(super::PetsError::Invalid(
                "no initial data: give datasets or recordings, or PID flight time".into(),
            ))
        }
    };
    let empty = DatasetBuilder::new(s).finish();
    super::ensure!(
        data.header.state_dim == empty.header.state_dim
            && data.header.action_dim == empty.header.action_dim,
        "the initial data has {}+{} values per row; scenario `{}` needs {}+{}",
        data.header.state_dim,
        data.header.action_dim,
        s.name,
        empty.header.state_dim,
        empty.header.action_dim
    );
    let epochs = |rows: usize| plan.train.for_rows(rows, plan.train.min_steps).epochs as u64;
    for k in 1..=plan.iterations {
        progress(LearnProgress::Begin {
            phase: &format!("train {k}"),
            total: epochs(data.len()),
        });
        let (model, report) = train(&data, s, &plan.train, &mut |_| {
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
        let trained_on = sources.clone();
        let fresh = fresh.finish();
        sources.push(DataSource::of(format!("mpc {k}"), &fresh));
        data.extend(&fresh)?;
        let share = |n: usize| n as f64 / summaries.len().max(1) as f64;
        let iteration = IterationReport {
            iteration: k,
            dataset_rows: data.len(),
            trained_on,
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
        total: epochs(data.len()),
    });
    let (model, _) = train(&data, s, &plan.train, &mut |_| {
        progress(LearnProgress::Tick)
    })?;
    progress(LearnProgress::End {
        phase: "final training",
    });
    Ok(model)
}
