//! Property tests: damaged recordings never make the reader, inspector or replayer panic, and
//! recorded values read back bit for bit.

use proptest::prelude::*;
use skyhaul::control::modal::ModalController;
use skyhaul::control::{Controller, Mode};
use skyhaul::episode::EpisodeRunner;
use skyhaul::record::messages::F32;
use skyhaul::record::{inspect, Recorder, Recording, SessionInfo};
use skyhaul::scenario::Scenario;
use skyhaul::session::replay;
use std::sync::OnceLock;

/// A small, valid recording (two short episodes), made once.
fn sample() -> &'static [u8] {
    static BYTES: OnceLock<Vec<u8>> = OnceLock::new();
    BYTES.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("sample.mcap");
        let mut s = Scenario::embedded_default();
        s.episode.duration_s = 1.0;
        let info = SessionInfo {
            scenario_toml: s.to_toml_string(),
            scenario_name: s.name.clone(),
            base_seed: 3,
            episodes: 2,
            controller: "pid".into(),
            command_line: "test".into(),
        };
        let mut recorder = Recorder::create(&file, &s, &info).unwrap();
        let mut controller = ModalController::new(&s, Mode::Pid);
        for episode in 0..2 {
            let mut runner = EpisodeRunner::new(&s, episode, 3 + episode).unwrap();
            controller.reset();
            recorder.episode_start(&runner, "pid").unwrap();
            while !runner.is_done() {
                let report = runner.step(&mut controller, &[]).unwrap();
                recorder.step(episode, &report, &[]).unwrap();
                // Several chunks, so that damage can fall between them.
                recorder.flush().unwrap();
            }
            recorder.episode_end(&runner.summary()).unwrap();
        }
        recorder.finish().unwrap();
        std::fs::read(&file).unwrap()
    })
}

fn exercise(bytes: &[u8]) {
    if let Ok(rec) = Recording::from_bytes(bytes) {
        let _ = inspect(&rec);
        let _ = replay(&rec, "fuzz", false);
        let _ = replay(&rec, "fuzz", true);
    }
}

#[test]
fn the_sample_replays() {
    let rec = Recording::from_bytes(sample()).unwrap();
    assert_eq!(rec.damage, None);
    let outcome = replay(&rec, "sample", true).unwrap();
    assert_eq!(outcome.first_difference, None);
    assert_eq!(outcome.steps, 40);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn truncated_recordings_never_panic(cut in 0.0f64..1.0) {
        let bytes = sample();
        let n = (bytes.len() as f64 * cut) as usize;
        exercise(&bytes[..n]);
    }

    #[test]
    fn corrupted_recordings_never_panic(flips in proptest::collection::vec((0.0f64..1.0, 1u8..=255), 1..8)) {
        let mut bytes = sample().to_vec();
        for (at, mask) in flips {
            let i = ((bytes.len() - 1) as f64 * at) as usize;
            bytes[i] ^= mask;
        }
        exercise(&bytes);
    }

    #[test]
    fn recorded_floats_read_back_bit_for_bit(bits in any::<u32>()) {
        let x = f32::from_bits(bits);
        let json = serde_json::to_string(&F32(x)).unwrap();
        let back: F32 = serde_json::from_str(&json).unwrap();
        if x.is_finite() {
            prop_assert_eq!(back.0.to_bits(), x.to_bits(), "{} -> {}", x, json);
        } else {
            prop_assert!(back.0.is_nan());
        }
    }
}
