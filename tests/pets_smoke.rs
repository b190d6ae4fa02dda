//! Learning smoke test (tiny sizes, for CI): data from a short PID flight, an ensemble trained on
//! it; validation loss falls, and the model predicts held-out transitions better than predicting
//! the mean delta. The fast forward matches dfdx's.

use skyhaul::control::modal::ModalController;
use skyhaul::control::Mode;
use skyhaul::episode::EpisodeRunner;
use skyhaul::pets::dataset::{Dataset, DatasetBuilder};
use skyhaul::pets::model::{train, Loss, TrainConfig};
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
    for loss in [Loss::Nll, Loss::Mse] {
        let cfg = TrainConfig {
            ensemble: 2,
            hidden_layers: 2,
            hidden_units: 32,
            epochs: 30,
            batch_size: 64,
            loss,
            ..TrainConfig::default()
        };
        let mut curve = Vec::new();
        let (model, report) = train(&data, &s, &cfg, &mut |_, mse| curve.push(mse)).unwrap();
        eprintln!("{loss:?}: {report:?} curve {curve:?}");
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
    let file = dir.path().join("d.skyds");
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
