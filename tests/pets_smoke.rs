//! Learning smoke test (tiny sizes, for CI): data from a short PID flight, an ensemble trained on
//! it; validation loss falls, and the model predicts held-out transitions better than predicting
//! the mean delta; training gives the same bits on any thread count.

use skyhaul::control::modal::ModalController;
use skyhaul::control::Mode;
use skyhaul::episode::EpisodeRunner;
use skyhaul::nn::kernel::KernelPath;
use skyhaul::pets::dataset::{Dataset, DatasetBuilder};
use skyhaul::pets::model::{Loss, TrainConfig, Trainer};
use skyhaul::pets::trainer::train;
use skyhaul::scenario::Scenario;

fn pid_data(s: &Scenario, episodes: u64) -> Dataset {
    let mut builder = DatasetBuilder::new(s);
    let mut controller = ModalController::new(s, Mode::Pid);
    builder
        .fly(
            s,
            &mut controller,
            100..100 + episodes,
            &|_, _| Vec::new(),
            &mut || {},
        )
        .unwrap();
    builder.finish()
}

#[test]
fn tiny_ensemble_learns_better_than_a_constant_delta() {
    let mut s = Scenario::embedded_default();
    s.episode.duration_s = 15.0;
    let data = pid_data(&s, 2);
    assert!(data.len() > 500, "{} rows", data.len());
    for (loss, trainer) in [
        (Loss::Nll, Trainer::Kernel),
        (Loss::Mse, Trainer::Kernel),
        (Loss::Nll, Trainer::Dfdx),
        (Loss::Mse, Trainer::Dfdx),
    ] {
        let cfg = TrainConfig {
            ensemble: 2,
            hidden_layers: 2,
            hidden_units: 32,
            epochs: 30,
            batch_size: 64,
            loss,
            trainer,
            ..TrainConfig::default()
        };
        let mut curve = Vec::new();
        let (model, report) =
            train(&data, &s, &cfg, &mut |p| curve.push(p.validation_mse)).unwrap();
        eprintln!("{loss:?} {trainer:?}: {report:?} curve {curve:?}");
        assert!(
            report.validation_mse < 0.7 * report.initial_validation_mse,
            "{loss:?}: {report:?}"
        );
        assert!(
            report.validation_mse < 0.65 * report.constant_baseline_mse,
            "{loss:?}: {report:?}"
        );
        assert!(report.validation_nll.is_finite());
        assert_eq!(model.members.len(), 2);
        model.check_fits(&s).unwrap();
    }
}

#[test]
fn dataset_files_round_trip_and_filter_out_of_bounds_rows() {
    let mut s = Scenario::embedded_default();
    s.episode.duration_s = 3.0;
    let data = pid_data(&s, 1);
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("d.safetensors");
    data.save(&file).unwrap();
    assert_eq!(Dataset::load(&file).unwrap(), data);
    // A row outside the bounds is dropped together with its neighbours.
    let mut builder = DatasetBuilder::new(&s);
    let mut runner = EpisodeRunner::new(&s, 0, 1).unwrap();
    let mut controller = ModalController::new(&s, Mode::Pid);
    for k in 0..10 {
        let mut before = runner.sim().true_state();
        let report = runner.step(&mut controller, &[]).unwrap();
        if k == 5 {
            before.drones[0].position_m.x = 1e3;
        }
        builder.push(&before, &report.actions, &report.state);
    }
    let filtered = builder.finish();
    assert_eq!(filtered.len(), 7);
}

/// Members train on their own threads; the ensemble is the same bits for 1, 2 and 3 threads
/// (3 members: one thread holds two of them when there are two), on both trainers, and on
/// the kernel trainer for every kernel path this CPU runs and 1 to 4 threads (3 members on 2
/// threads: two whole members side by side, the third cut into pieces for both; on 3: whole
/// members only; on 4: every member cut into pieces).
#[test]
fn training_gives_the_same_bits_on_any_thread_count_and_kernel_path() {
    let mut s = Scenario::embedded_default();
    s.episode.duration_s = 4.0;
    let data = pid_data(&s, 1);
    let model = |trainer: Trainer, threads: usize, kernel: Option<KernelPath>| {
        let cfg = TrainConfig {
            ensemble: 3,
            hidden_layers: 2,
            hidden_units: 20,
            epochs: 2,
            batch_size: 32,
            trainer,
            threads,
            kernel,
            ..TrainConfig::default()
        };
        let (m, _) = train(&data, &s, &cfg, &mut |_| {}).unwrap();
        serde_json::to_string(&m).unwrap()
    };
    let dfdx = model(Trainer::Dfdx, 1, None);
    assert_eq!(model(Trainer::Dfdx, 2, None), dfdx);
    assert_eq!(model(Trainer::Dfdx, 3, None), dfdx);
    let kernel = model(Trainer::Kernel, 1, Some(KernelPath::Scalar));
    assert_ne!(kernel, dfdx, "the two trainers round differently");
    for path in KernelPath::supported_paths() {
        for threads in [1, 2, 3, 4] {
            assert_eq!(
                model(Trainer::Kernel, threads, Some(path)),
                kernel,
                "{} path, {threads} threads",
                path.name()
            );
        }
    }
}
