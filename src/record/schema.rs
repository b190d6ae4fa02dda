//! Topics of a recording and their schemas. skyhaul's own topics are under `/skyhaul/`: JSON
//! messages with JSON Schemas (`jsonschema` encoding) derived from the message types, so a schema
//! cannot drift from what is written (a test validates every message of a recording against
//! it). `/tf` and `/scene` are Foxglove's `foxglove.FrameTransforms` and `foxglove.SceneUpdate`
//! in protobuf (the `foxglove` crate's types and descriptors), so the file opens with a 3D view
//! in Foxglove, and Rerun's MCAP import decodes them too.

use super::messages::{
    ActionMsg, ControllerMsg, EpisodeEventMsg, InputMsg, MetricsMsg, RewardMsg, StateMsg,
};
use serde_json::Value;

/// Version of the recording layout. A reader refuses other versions with a clear error.
/// (Version 1 files wrote `/tf` and `/scene` in JSON; they read and replay the same.)
pub const FORMAT_VERSION: u32 = 1;
/// Name of the metadata record holding the session's description.
pub const SESSION_METADATA: &str = "skyhaul.session";
/// Session metadata key of a split recording's piece: the planner (model attachment name)
/// flying the MPC mode at the piece's first episode, chosen by a `model` input in an earlier
/// piece (absent: the session's start model).
pub const SELECTED_PLANNER: &str = "selected_planner";
/// Name of the attachment holding the model a session's MPC started with; models learned in
/// the session are attached as `model-1`, `model-2`, … (the names `OperatorInput::Model`
/// chooses).
pub const MODEL_ATTACHMENT: &str = crate::control::modal::START_PLANNER;

/// Whether an attachment of this name holds an MPC's model and planner settings.
pub fn is_model_attachment(name: &str) -> bool {
    name == MODEL_ATTACHMENT
        || name
            .strip_prefix(MODEL_ATTACHMENT)
            .and_then(|rest| rest.strip_prefix('-'))
            .is_some_and(|k| !k.is_empty())
}

/// How a topic's messages are encoded, with their schema.
#[derive(Debug, Clone, Copy)]
pub enum Encoding {
    /// JSON messages; the JSON Schema of their type.
    Json(fn() -> Value),
    /// Protobuf messages of a Foxglove type; its schema (a `FileDescriptorSet`).
    Protobuf(fn() -> foxglove::Schema),
}

/// A topic: its name, its schema's name and how its messages are encoded.
#[derive(Debug, Clone, Copy)]
pub struct Topic {
    /// Topic name.
    pub name: &'static str,
    /// Schema name.
    pub schema_name: &'static str,
    /// Encoding and schema.
    pub encoding: Encoding,
}

impl Topic {
    /// The MCAP schema encoding, schema bytes and message encoding of the topic's channel.
    pub fn channel_schema(&self) -> (&'static str, Vec<u8>, &'static str) {
        match self.encoding {
            Encoding::Json(schema) => (
                "jsonschema",
                serde_json::to_vec(&schema()).expect("schemas serialize"),
                "json",
            ),
            Encoding::Protobuf(schema) => ("protobuf", schema().data.into_owned(), "protobuf"),
        }
    }

    /// The topic's JSON Schema (None for a protobuf topic).
    pub fn json_schema(&self) -> Option<Value> {
        match self.encoding {
            Encoding::Json(schema) => Some(schema()),
            Encoding::Protobuf(_) => None,
        }
    }
}

/// The JSON Schema of a message type, titled with the topic's schema name.
fn derived<T: schemars::JsonSchema>(title: &str) -> Value {
    let mut schema = schemars::schema_for!(T).to_value();
    if let Some(map) = schema.as_object_mut() {
        map.insert("title".into(), Value::String(title.into()));
    }
    schema
}

fn foxglove_schema<T: foxglove::Encode>() -> foxglove::Schema {
    T::get_schema().expect("Foxglove types have schemas")
}

/// The team's true state after each control step.
pub const STATE: Topic = Topic {
    name: "/skyhaul/state",
    schema_name: "skyhaul.State",
    encoding: Encoding::Json(|| derived::<StateMsg>("skyhaul.State")),
};
/// Every drone's stick input of each control step.
pub const ACTION: Topic = Topic {
    name: "/skyhaul/action",
    schema_name: "skyhaul.Action",
    encoding: Encoding::Json(|| derived::<ActionMsg>("skyhaul.Action")),
};
/// Operator inputs, at the control step they took effect.
pub const INPUT: Topic = Topic {
    name: "/skyhaul/operator_input",
    schema_name: "skyhaul.OperatorInput",
    encoding: Encoding::Json(|| derived::<InputMsg>("skyhaul.OperatorInput")),
};
/// Reward and return of each control step.
pub const REWARD: Topic = Topic {
    name: "/skyhaul/reward",
    schema_name: "skyhaul.Reward",
    encoding: Encoding::Json(|| derived::<RewardMsg>("skyhaul.Reward")),
};
/// Swing, formation error, goal error, wind of each control step.
pub const METRICS: Topic = Topic {
    name: "/skyhaul/metrics",
    schema_name: "skyhaul.Metrics",
    encoding: Encoding::Json(|| derived::<MetricsMsg>("skyhaul.Metrics")),
};
/// Episode start and end (with the reason).
pub const EPISODE: Topic = Topic {
    name: "/skyhaul/episode",
    schema_name: "skyhaul.EpisodeEvent",
    encoding: Encoding::Json(|| derived::<EpisodeEventMsg>("skyhaul.EpisodeEvent")),
};
/// The controller's internal signals.
pub const CONTROLLER: Topic = Topic {
    name: "/skyhaul/controller",
    schema_name: "skyhaul.ControllerDiagnostics",
    encoding: Encoding::Json(|| derived::<ControllerMsg>("skyhaul.ControllerDiagnostics")),
};
/// Foxglove frame transforms of drones and payload.
pub const TF: Topic = Topic {
    name: "/tf",
    schema_name: "foxglove.FrameTransforms",
    encoding: Encoding::Protobuf(foxglove_schema::<foxglove::messages::FrameTransforms>),
};
/// Foxglove 3D scene: drones, payload, cables, goal.
pub const SCENE: Topic = Topic {
    name: "/scene",
    schema_name: "foxglove.SceneUpdate",
    encoding: Encoding::Protobuf(foxglove_schema::<foxglove::messages::SceneUpdate>),
};

/// Foxglove point cloud of the drones, the payload, points along the cables and the goal, in
/// `world` (what Rerun's MCAP import draws in 3D: it maps `PointCloud` to `Points3D` and
/// `FrameTransforms` to `Transform3D`, but keeps `SceneUpdate` as a raw message).
pub const POINTS: Topic = Topic {
    name: "/points",
    schema_name: "foxglove.PointCloud",
    encoding: Encoding::Protobuf(foxglove_schema::<foxglove::messages::PointCloud>),
};

/// Every topic a recording has.
pub const ALL_TOPICS: [Topic; 10] = [
    STATE, ACTION, INPUT, REWARD, METRICS, EPISODE, CONTROLLER, TF, SCENE, POINTS,
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schema_names_match_the_foxglove_types() {
        for t in [TF, SCENE, POINTS] {
            let Encoding::Protobuf(schema) = t.encoding else {
                panic!("{} is protobuf", t.name)
            };
            let s = schema();
            assert_eq!(s.name, t.schema_name);
            assert_eq!(s.encoding, "protobuf");
            assert!(!s.data.is_empty());
        }
    }

    #[test]
    fn derived_schemas_name_their_fields() {
        let state = STATE.json_schema().unwrap();
        assert_eq!(state["title"], "skyhaul.State");
        for field in ["episode", "step", "time_s", "drones", "payload"] {
            assert!(state["properties"].get(field).is_some(), "{field}: {state}");
        }
        let reward = REWARD.json_schema().unwrap();
        assert!(reward["properties"].get("return").is_some(), "{reward}");
    }
}
