//! A recording as a ROS 2 bag: an MCAP file of the `ros2` profile (CDR messages, `ros2msg`
//! schemas with their dependencies, each channel's `offered_qos_profiles` and type hash, log
//! times = simulated time) that `ros2 bag play`, rosbag2's readers and Foxglove open, with the
//! rosbag2 metadata inside it; or a bag directory (`metadata.yaml` beside `<name>_0.mcap`, what
//! `ros2 bag record` writes and `rosbags` reads).

use super::messages::{step_messages, RosTopic, PUBLISHED};
use crate::record::messages::{MetricsMsg, RewardMsg, StateMsg};
use crate::record::{schema, Recording, SceneGeometry};
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// The ROS 2 distribution the bag's types are those of.
pub const ROS_DISTRO: &str = "jazzy";

/// What an export wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct BagSummary {
    /// The MCAP file.
    pub file: PathBuf,
    /// `metadata.yaml`, when a bag directory was written.
    pub metadata_yaml: Option<PathBuf>,
    /// Messages per topic.
    pub messages: BTreeMap<&'static str, u64>,
    /// Steps exported.
    pub steps: u64,
}

/// The QoS a topic is offered with, as rosbag2 (metadata version 9) writes it.
fn qos_yaml(topic: RosTopic, indent: &str) -> String {
    // rmw's "infinite" durations, as rosbag2 writes them since Iron.
    let infinite = format!("\n{indent}    sec: 9223372036\n{indent}    nsec: 854775807");
    format!(
        "{indent}- history: keep_last\n{indent}  depth: {}\n{indent}  reliability: reliable\n\
         {indent}  durability: volatile\n{indent}  deadline:{infinite}\n{indent}  lifespan:{infinite}\n\
         {indent}  liveliness: automatic\n{indent}  liveliness_lease_duration:{infinite}\n\
         {indent}  avoid_ros_namespace_conventions: false\n",
        topic.depth
    )
}

/// rosbag2's `metadata.yaml` (version 9) for one file.
fn metadata_yaml(
    file_name: &str,
    start_ns: u64,
    duration_ns: u64,
    counts: &BTreeMap<&'static str, u64>,
) -> String {
    let total: u64 = counts.values().sum();
    let mut y = format!(
        "rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n  duration:\n    \
         nanoseconds: {duration_ns}\n  starting_time:\n    nanoseconds_since_epoch: {start_ns}\n  \
         message_count: {total}\n  topics_with_message_count:\n"
    );
    for topic in PUBLISHED {
        let n = counts.get(topic.name).copied().unwrap_or(0);
        if n == 0 {
            continue;
        }
        y.push_str(&format!(
            "    - topic_metadata:\n        name: {}\n        type: {}\n        \
             serialization_format: cdr\n        offered_qos_profiles:\n{}        \
             type_description_hash: {}\n      message_count: {n}\n",
            topic.name,
            topic.ty.name,
            qos_yaml(topic, "          "),
            topic.ty.hash
        ));
    }
    y.push_str(&format!(
        "  compression_format: \"\"\n  compression_mode: \"\"\n  relative_file_paths:\n    - \
         {file_name}\n  files:\n    - path: {file_name}\n      starting_time:\n        \
         nanoseconds_since_epoch: {start_ns}\n      duration:\n        nanoseconds: {duration_ns}\n      \
         message_count: {total}\n  custom_data: ~\n  ros_distro: {ROS_DISTRO}\n"
    ));
    y
}

/// Where an export goes: `OUT.mcap` is one file; any other `OUT` a bag directory.
pub fn bag_file(out: &Path) -> (PathBuf, bool) {
    if out.extension().is_some_and(|e| e == "mcap") {
        (out.to_path_buf(), false)
    } else {
        let stem = out
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_else(|| "bag".into());
        (out.join(format!("{stem}_0.mcap")), true)
    }
}

/// Writes the recording `rec` (read from `source`) as a ROS 2 bag at `out`.
pub fn export(rec: &Recording, source: &str, out: &Path) -> Result<BagSummary, String> {
    let info = rec.session(source).map_err(|e| e.to_string())?;
    let scenario = crate::scenario::Scenario::from_toml_str(&info.scenario_toml, source)
        .map_err(|e| format!("{source}: its scenario: {e}"))?;
    let geometry = SceneGeometry::of(&scenario);
    let rewards: BTreeMap<(u64, u64), RewardMsg> = rec
        .decode::<RewardMsg>(schema::REWARD.name)?
        .into_iter()
        .map(|r| ((r.episode, r.step), r))
        .collect();
    let metrics: BTreeMap<(u64, u64), MetricsMsg> = rec
        .decode::<MetricsMsg>(schema::METRICS.name)?
        .into_iter()
        .map(|m| ((m.episode, m.step), m))
        .collect();

    let (file, directory) = bag_file(out);
    if directory {
        std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    } else if let Some(dir) = file.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    let f = std::fs::File::create(&file).map_err(|e| format!("{}: {e}", file.display()))?;
    let mc = |e: mcap::McapError| format!("{}: {e}", file.display());
    let mut writer = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .profile("ros2")
        .library(format!("skyhaul {}", crate::VERSION))
        .create(BufWriter::new(f))
        .map_err(mc)?;
    let mut channels = BTreeMap::new();
    for topic in PUBLISHED {
        let schema_id = writer
            .add_schema(
                topic.ty.name,
                "ros2msg",
                super::types::schema_text(topic.ty).as_bytes(),
            )
            .map_err(mc)?;
        let metadata = BTreeMap::from([
            ("offered_qos_profiles".to_string(), qos_yaml(topic, "")),
            ("topic_type_hash".to_string(), topic.ty.hash.to_string()),
        ]);
        let id = writer
            .add_channel(schema_id, topic.name, "cdr", &metadata)
            .map_err(mc)?;
        channels.insert(topic.name, id);
    }

    let mut counts: BTreeMap<&'static str, u64> = BTreeMap::new();
    let mut sequence = 0u32;
    let (mut first_ns, mut last_ns, mut steps) = (None, 0u64, 0u64);
    for raw in rec.messages_on(schema::STATE.name) {
        let state: StateMsg = serde_json::from_slice(&raw.data).map_err(|e| {
            format!(
                "{source}: {}: message {}: {e}",
                schema::STATE.name,
                raw.sequence
            )
        })?;
        let key = (state.episode, state.step);
        let (Some(m), Some(r)) = (metrics.get(&key), rewards.get(&key)) else {
            // A recording cut in the middle of a step keeps its state without the rest.
            continue;
        };
        let step = step_messages(&geometry, raw.log_time_ns, &state, m, r);
        for (topic, data) in step.all() {
            sequence = sequence.wrapping_add(1);
            let header = mcap::records::MessageHeader {
                channel_id: channels[topic.name],
                sequence,
                log_time: raw.log_time_ns,
                publish_time: raw.log_time_ns,
            };
            writer.write_to_known_channel(&header, data).map_err(mc)?;
            *counts.entry(topic.name).or_default() += 1;
        }
        first_ns.get_or_insert(raw.log_time_ns);
        last_ns = raw.log_time_ns;
        steps += 1;
    }
    let start_ns = first_ns.unwrap_or(0);
    let file_name = file
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    let yaml = metadata_yaml(
        &file_name,
        start_ns,
        last_ns.saturating_sub(start_ns),
        &counts,
    );
    // rosbag2 (Iron and later) keeps its metadata inside the file too, so one .mcap plays.
    writer
        .write_metadata(&mcap::records::Metadata {
            name: "rosbag2".into(),
            metadata: BTreeMap::from([("serialized_metadata".to_string(), yaml.clone())]),
        })
        .map_err(mc)?;
    writer.finish().map_err(mc)?;
    let metadata_yaml = if directory {
        let path = out.join("metadata.yaml");
        std::fs::write(&path, yaml).map_err(|e| format!("{}: {e}", path.display()))?;
        Some(path)
    } else {
        None
    };
    Ok(BagSummary {
        file,
        metadata_yaml,
        messages: counts,
        steps,
    })
}
