//! Topics of a recording and their JSON Schemas (`jsonschema` schema encoding, `json` messages).
//!
//! skyhaul's own topics are under `/skyhaul/`; `/tf` and `/scene` use Foxglove's well-known
//! schemas `foxglove.FrameTransforms` and `foxglove.SceneUpdate`, so the file opens in Foxglove
//! with a 3D view and plots, without conversion.

use serde_json::{json, Value};

/// Version of the recording layout. A reader refuses other versions with a clear error.
pub const FORMAT_VERSION: u32 = 1;
/// Name of the metadata record holding the session's description.
pub const SESSION_METADATA: &str = "skyhaul.session";
/// Name of the attachment holding a learned model's weights.
pub const MODEL_ATTACHMENT: &str = "model";

/// A topic: its name, its schema's name and the schema.
#[derive(Debug, Clone, Copy)]
pub struct Topic {
    /// Topic name.
    pub name: &'static str,
    /// Schema name.
    pub schema_name: &'static str,
    /// Builds the JSON Schema.
    pub schema: fn() -> Value,
}

/// The team's true state after each control step.
pub const STATE: Topic = Topic {
    name: "/skyhaul/state",
    schema_name: "skyhaul.State",
    schema: state_schema,
};
/// Every drone's stick input of each control step.
pub const ACTION: Topic = Topic {
    name: "/skyhaul/action",
    schema_name: "skyhaul.Action",
    schema: action_schema,
};
/// Operator inputs, at the control step they took effect.
pub const INPUT: Topic = Topic {
    name: "/skyhaul/operator_input",
    schema_name: "skyhaul.OperatorInput",
    schema: input_schema,
};
/// Reward and return of each control step.
pub const REWARD: Topic = Topic {
    name: "/skyhaul/reward",
    schema_name: "skyhaul.Reward",
    schema: reward_schema,
};
/// Swing, formation error, goal error, wind of each control step.
pub const METRICS: Topic = Topic {
    name: "/skyhaul/metrics",
    schema_name: "skyhaul.Metrics",
    schema: metrics_schema,
};
/// Episode start and end (with the reason).
pub const EPISODE: Topic = Topic {
    name: "/skyhaul/episode",
    schema_name: "skyhaul.EpisodeEvent",
    schema: episode_schema,
};
/// The controller's internal signals.
pub const CONTROLLER: Topic = Topic {
    name: "/skyhaul/controller",
    schema_name: "skyhaul.ControllerDiagnostics",
    schema: controller_schema,
};
/// Foxglove frame transforms of drones and payload.
pub const TF: Topic = Topic {
    name: "/tf",
    schema_name: "foxglove.FrameTransforms",
    schema: frame_transforms_schema,
};
/// Foxglove 3D scene: drones, payload, cables, goal.
pub const SCENE: Topic = Topic {
    name: "/scene",
    schema_name: "foxglove.SceneUpdate",
    schema: scene_update_schema,
};

/// Every topic a recording has.
pub const ALL_TOPICS: [Topic; 9] = [
    STATE, ACTION, INPUT, REWARD, METRICS, EPISODE, CONTROLLER, TF, SCENE,
];

fn number() -> Value {
    json!({ "type": "number" })
}

fn integer() -> Value {
    json!({ "type": "integer", "minimum": 0 })
}

fn array_of(items: Value) -> Value {
    json!({ "type": "array", "items": items })
}

/// A fixed-length numeric vector; `null` stands for a non-finite value.
fn vector(len: usize, what: &str) -> Value {
    json!({ "type": "array", "items": { "type": ["number", "null"] }, "minItems": len, "maxItems": len, "description": what })
}

fn object(title: &str, properties: Value) -> Value {
    json!({ "title": title, "type": "object", "properties": properties })
}

fn step_fields(mut extra: Value) -> Value {
    let map = extra.as_object_mut().expect("an object");
    map.insert("episode".into(), integer());
    map.insert("step".into(), integer());
    map.insert(
        "time_s".into(),
        json!({ "type": "number", "description": "simulated time since the episode start, s" }),
    );
    extra
}

fn state_schema() -> Value {
    let drone = object(
        "skyhaul.DroneState",
        json!({
            "position_m": vector(3, "world frame, m"),
            "velocity_m_s": vector(3, "world frame, m/s"),
            "attitude_rad": vector(3, "roll, pitch, yaw (Z-Y-X Euler), rad"),
            "body_rates_rad_s": vector(3, "p, q, r in the drone frame, rad/s"),
        }),
    );
    let payload = object(
        "skyhaul.PayloadState",
        json!({
            "position_m": vector(3, "world frame, m"),
            "velocity_m_s": vector(3, "world frame, m/s"),
            "attitude_rad": vector(3, "roll, pitch, yaw, rad"),
        }),
    );
    object(
        "skyhaul.State",
        step_fields(
            json!({ "drones": array_of(drone), "payload": { "anyOf": [payload, { "type": "null" }] } }),
        ),
    )
}

fn action_schema() -> Value {
    object(
        "skyhaul.Action",
        step_fields(json!({
            "controller": { "type": "string" },
            "sticks": array_of(vector(4, "roll, pitch, yaw_rate, throttle in [-1, 1]")),
        })),
    )
}

fn input_schema() -> Value {
    object(
        "skyhaul.OperatorInput",
        step_fields(json!({
            "input": {
                "type": "object",
                "properties": {
                    "kind": { "enum": ["waypoint", "mode", "sticks", "hover"] },
                    "goal_m": vector(3, "new goal, m"),
                    "mode": { "enum": ["teleop", "pid"] },
                    "roll": number(), "pitch": number(), "yaw_rate": number(), "climb": number(),
                },
                "required": ["kind"],
            },
            "source": { "type": "string", "description": "keyboard, script or remote" },
        })),
    )
}

fn reward_schema() -> Value {
    object(
        "skyhaul.Reward",
        step_fields(json!({ "reward": number(), "return": number() })),
    )
}

fn metrics_schema() -> Value {
    object(
        "skyhaul.Metrics",
        step_fields(json!({
            "swing_deg": array_of(number()),
            "max_swing_deg": number(),
            "formation_error_m": array_of(number()),
            "goal_error_m": number(),
            "goal_m": vector(3, "goal, m"),
            "wind_m_s": vector(3, "wind velocity, m/s"),
            "cables_taut": array_of(json!({ "type": "boolean" })),
        })),
    )
}

fn episode_schema() -> Value {
    object(
        "skyhaul.EpisodeEvent",
        json!({
            "event": { "enum": ["start", "end"] },
            "episode": integer(),
            "seed": integer(),
            "time_s": number(),
            "goal_m": vector(3, "goal, m"),
            "controller": { "type": "string" },
            "params": { "type": ["object", "null"], "description": "physical parameters of the episode" },
            "summary": { "type": ["object", "null"], "description": "episode summary (end events)" },
        }),
    )
}

fn controller_schema() -> Value {
    object(
        "skyhaul.ControllerDiagnostics",
        step_fields(
            json!({ "controller": { "type": "string" }, "diagnostics": { "type": ["object", "null"] } }),
        ),
    )
}

// Foxglove's well-known schemas, by their field names and types.

fn fg_time(what: &str) -> Value {
    json!({
        "type": "object", "title": "time", "description": what,
        "properties": { "sec": { "type": "integer", "minimum": 0 }, "nsec": { "type": "integer", "minimum": 0, "maximum": 999999999 } }
    })
}

fn fg_duration(what: &str) -> Value {
    json!({
        "type": "object", "title": "duration", "description": what,
        "properties": { "sec": { "type": "integer" }, "nsec": { "type": "integer", "minimum": 0, "maximum": 999999999 } }
    })
}

fn fg_vector3(what: &str) -> Value {
    json!({ "title": "foxglove.Vector3", "type": "object", "description": what,
        "properties": { "x": number(), "y": number(), "z": number() } })
}

fn fg_point3() -> Value {
    json!({ "title": "foxglove.Point3", "type": "object", "properties": { "x": number(), "y": number(), "z": number() } })
}

fn fg_quaternion(what: &str) -> Value {
    json!({ "title": "foxglove.Quaternion", "type": "object", "description": what,
        "properties": { "x": number(), "y": number(), "z": number(), "w": number() } })
}

fn fg_pose(what: &str) -> Value {
    json!({ "title": "foxglove.Pose", "type": "object", "description": what,
        "properties": { "position": fg_vector3("position"), "orientation": fg_quaternion("orientation") } })
}

fn fg_color() -> Value {
    json!({ "title": "foxglove.Color", "type": "object",
        "properties": { "r": number(), "g": number(), "b": number(), "a": number() } })
}

fn fg_shape(title: &str, what: &str) -> Value {
    json!({ "title": title, "type": "object", "description": what,
        "properties": { "pose": fg_pose("centre and orientation"), "size": fg_vector3("size along each axis"), "color": fg_color() } })
}

fn frame_transforms_schema() -> Value {
    let transform = json!({
        "title": "foxglove.FrameTransform", "type": "object",
        "description": "A transform between two reference frames in 3D space",
        "properties": {
            "timestamp": fg_time("Timestamp of transform"),
            "parent_frame_id": { "type": "string" },
            "child_frame_id": { "type": "string" },
            "translation": fg_vector3("Translation component of the transform"),
            "rotation": fg_quaternion("Rotation component of the transform"),
        }
    });
    json!({ "title": "foxglove.FrameTransforms", "type": "object",
        "description": "An array of FrameTransform messages",
        "properties": { "transforms": array_of(transform) } })
}

fn scene_update_schema() -> Value {
    let deletion = json!({
        "title": "foxglove.SceneEntityDeletion", "type": "object",
        "properties": {
            "timestamp": fg_time("Only matching entities earlier than this are deleted"),
            "type": { "title": "foxglove.SceneEntityDeletionType", "oneOf": [
                { "title": "MATCHING_ID", "const": 0 }, { "title": "ALL", "const": 1 } ] },
            "id": { "type": "string" },
        }
    });
    let line = json!({
        "title": "foxglove.LinePrimitive", "type": "object",
        "properties": {
            "type": { "title": "foxglove.LineType", "oneOf": [
                { "title": "LINE_STRIP", "const": 0 }, { "title": "LINE_LOOP", "const": 1 }, { "title": "LINE_LIST", "const": 2 } ] },
            "pose": fg_pose("origin of the points"),
            "thickness": number(),
            "scale_invariant": { "type": "boolean" },
            "points": array_of(fg_point3()),
            "color": fg_color(),
            "colors": array_of(fg_color()),
            "indices": array_of(json!({ "type": "integer", "minimum": 0 })),
        }
    });
    let key_value = json!({ "title": "foxglove.KeyValuePair", "type": "object",
        "properties": { "key": { "type": "string" }, "value": { "type": "string" } } });
    let entity = json!({
        "title": "foxglove.SceneEntity", "type": "object",
        "properties": {
            "timestamp": fg_time("Timestamp of the entity"),
            "frame_id": { "type": "string" },
            "id": { "type": "string" },
            "lifetime": fg_duration("Zero: until replaced or deleted"),
            "frame_locked": { "type": "boolean" },
            "metadata": array_of(key_value),
            "arrows": array_of(json!({ "type": "object" })),
            "cubes": array_of(fg_shape("foxglove.CubePrimitive", "A cube or rectangular prism")),
            "spheres": array_of(fg_shape("foxglove.SpherePrimitive", "A sphere or ellipsoid")),
            "cylinders": array_of(json!({ "type": "object" })),
            "lines": array_of(line),
            "triangles": array_of(json!({ "type": "object" })),
            "texts": array_of(json!({ "type": "object" })),
            "models": array_of(json!({ "type": "object" })),
        }
    });
    json!({ "title": "foxglove.SceneUpdate", "type": "object",
        "description": "An update to the entities displayed in a 3D scene",
        "properties": { "deletions": array_of(deletion), "entities": array_of(entity) } })
}
