//! Every message a recording holds validates against the schema stored with its channel: the JSON
//! topics against their JSON Schemas (derived from the message types), the Foxglove topics decode
//! as the protobuf types their schema names say. The golden recordings' skyhaul topics still
//! validate against today's schemas.

mod common;
use common::{root, run, text};
use std::collections::HashMap;
use std::path::Path;

/// Checks every message of `file`; returns (messages checked per topic).
fn validate_recording(file: &Path) -> HashMap<String, usize> {
    let bytes = std::fs::read(file).unwrap();
    let mut validators: HashMap<u16, jsonschema::Validator> = HashMap::new();
    let mut counts: HashMap<String, usize> = HashMap::new();
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let m = message.unwrap();
        let channel = &m.channel;
        let schema = channel.schema.as_ref().expect("every channel has a schema");
        match channel.message_encoding.as_str() {
            "json" => {
                assert_eq!(schema.encoding, "jsonschema", "{}", channel.topic);
                let validator = validators.entry(channel.id).or_insert_with(|| {
                    let s: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
                    jsonschema::validator_for(&s)
                        .unwrap_or_else(|e| panic!("{}: bad schema: {e}", channel.topic))
                });
                let value: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
                let errors: Vec<String> = validator
                    .iter_errors(&value)
                    .map(|e| format!("{} at {}", e, e.instance_path()))
                    .collect();
                assert!(
                    errors.is_empty(),
                    "{} message {value} does not match its schema: {errors:#?}",
                    channel.topic
                );
            }
            "protobuf" => {
                assert_eq!(schema.encoding, "protobuf", "{}", channel.topic);
                use foxglove::Decode;
                match schema.name.as_str() {
                    "foxglove.FrameTransforms" => {
                        let tf = foxglove::messages::FrameTransforms::decode(&m.data[..]).unwrap();
                        assert!(!tf.transforms.is_empty());
                        assert!(tf.transforms.iter().all(|t| t.parent_frame_id == "world"));
                    }
                    "foxglove.SceneUpdate" => {
                        let scene = foxglove::messages::SceneUpdate::decode(&m.data[..]).unwrap();
                        assert!(scene.entities.iter().any(|e| e.id == "goal"));
                    }
                    "foxglove.PointCloud" => {
                        let cloud = foxglove::messages::PointCloud::decode(&m.data[..]).unwrap();
                        assert_eq!(cloud.frame_id, "world");
                        assert_eq!(cloud.data.len() % cloud.point_stride as usize, 0);
                        assert!(cloud.data.len() >= 4 * cloud.point_stride as usize);
                    }
                    other => panic!("{}: unexpected protobuf schema {other}", channel.topic),
                }
            }
            other => panic!("{}: unexpected encoding {other}", channel.topic),
        }
        *counts.entry(channel.topic.clone()).or_default() += 1;
    }
    counts
}

#[test]
fn every_recorded_message_validates_against_its_schema() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("flight.mcap");
    let script = root().join("assets/teleop_script.toml");
    let out = run(&[
        "fly",
        "--no-zenoh",
        "--controller",
        "teleop",
        "--script",
        script.to_str().unwrap(),
        "--episodes",
        "2",
        "--duration",
        "3",
        "--record",
        file.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let counts = validate_recording(&file);
    for topic in [
        "/skyhaul/state",
        "/skyhaul/action",
        "/skyhaul/operator_input",
        "/skyhaul/reward",
        "/skyhaul/metrics",
        "/skyhaul/episode",
        "/skyhaul/controller",
        "/tf",
        "/scene",
        "/points",
    ] {
        assert!(
            counts.get(topic).copied().unwrap_or(0) > 0,
            "{topic}: {counts:?}"
        );
    }
    // Two episodes of 3 s at 20 Hz: 120 states, 4 episode events.
    assert_eq!(counts["/skyhaul/state"], 120);
    assert_eq!(counts["/skyhaul/episode"], 4);
}

#[test]
fn a_message_that_breaks_its_schema_is_caught() {
    // The validation above can fail: a state without its drones does not validate.
    let schema = skyhaul::record::schema::STATE.json_schema().unwrap();
    let validator = jsonschema::validator_for(&schema).unwrap();
    let good = serde_json::json!({ "episode": 0, "step": 0, "time_s": 0.0, "drones": [], "payload": null });
    assert!(validator.is_valid(&good));
    let bad = serde_json::json!({ "episode": -1, "step": "x", "time_s": 0.0, "payload": null });
    assert!(!validator.is_valid(&bad));
}

#[test]
fn golden_recordings_validate_against_todays_schemas() {
    let dir = root().join("recordings/golden");
    let mut checked = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "mcap") {
            continue;
        }
        let rec = skyhaul::record::Recording::read(&path).unwrap();
        for topic in skyhaul::record::schema::ALL_TOPICS {
            let Some(schema) = topic.json_schema() else {
                continue;
            };
            let validator = jsonschema::validator_for(&schema).unwrap();
            for m in rec.messages_on(topic.name) {
                let value: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
                assert!(
                    validator.is_valid(&value),
                    "{}: {} {value}",
                    path.display(),
                    topic.name
                );
                checked += 1;
            }
        }
    }
    assert!(checked > 100, "only {checked} messages checked");
}
