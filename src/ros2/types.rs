//! The ROS 2 message types skyhaul speaks: their definitions (the `.msg` fields of ROS 2 Jazzy,
//! without comments or default values), the `ros2msg` schema text a bag carries (the type, then
//! each type it uses after a `MSG:` line), the DDS type name rmw_zenoh puts in its keys, and the
//! RIHS01 type hash (REP 2011: SHA-256 of the type description's JSON) — kept as constants
//! copied from rosidl's generated descriptions, and recomputed from the definitions in a test.

use sha2::{Digest, Sha256};

/// A message type: its name (`pkg/msg/Type`) and the RIHS01 hash rosidl generates for it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MessageType {
    /// `pkg/msg/Type`.
    pub name: &'static str,
    /// `RIHS01_<64 hex digits>`, as in `share/<pkg>/msg/<Type>.json` of a ROS 2 Jazzy install.
    pub hash: &'static str,
}

/// `tf2_msgs/msg/TFMessage`.
pub const TF_MESSAGE: MessageType = MessageType {
    name: "tf2_msgs/msg/TFMessage",
    hash: "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
};
/// `geometry_msgs/msg/PoseStamped`.
pub const POSE_STAMPED: MessageType = MessageType {
    name: "geometry_msgs/msg/PoseStamped",
    hash: "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
};
/// `visualization_msgs/msg/MarkerArray`.
pub const MARKER_ARRAY: MessageType = MessageType {
    name: "visualization_msgs/msg/MarkerArray",
    hash: "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf",
};
/// `std_msgs/msg/Float64MultiArray`.
pub const FLOAT64_MULTI_ARRAY: MessageType = MessageType {
    name: "std_msgs/msg/Float64MultiArray",
    hash: "RIHS01_1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f",
};
/// `rosgraph_msgs/msg/Clock`.
pub const CLOCK: MessageType = MessageType {
    name: "rosgraph_msgs/msg/Clock",
    hash: "RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564",
};

/// Every type skyhaul publishes or reads.
pub const ALL_TYPES: [MessageType; 5] = [
    TF_MESSAGE,
    POSE_STAMPED,
    MARKER_ARRAY,
    FLOAT64_MULTI_ARRAY,
    CLOCK,
];

/// Each type's fields, one `type name` per line (a nested type as `pkg/Type`, a sequence as
/// `type[]`); constants as `type NAME=value` (part of the schema text, not of the hash).
const DEFINITIONS: &[(&str, &str)] = &[
    ("builtin_interfaces/msg/Time", "int32 sec\nuint32 nanosec\n"),
    (
        "builtin_interfaces/msg/Duration",
        "int32 sec\nuint32 nanosec\n",
    ),
    (
        "std_msgs/msg/Header",
        "builtin_interfaces/Time stamp\nstring frame_id\n",
    ),
    (
        "geometry_msgs/msg/Vector3",
        "float64 x\nfloat64 y\nfloat64 z\n",
    ),
    (
        "geometry_msgs/msg/Point",
        "float64 x\nfloat64 y\nfloat64 z\n",
    ),
    (
        "geometry_msgs/msg/Quaternion",
        "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n",
    ),
    (
        "geometry_msgs/msg/Transform",
        "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n",
    ),
    (
        "geometry_msgs/msg/TransformStamped",
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n",
    ),
    (
        "tf2_msgs/msg/TFMessage",
        "geometry_msgs/TransformStamped[] transforms\n",
    ),
    (
        "geometry_msgs/msg/Pose",
        "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
    ),
    (
        "geometry_msgs/msg/PoseStamped",
        "std_msgs/Header header\ngeometry_msgs/Pose pose\n",
    ),
    (
        "std_msgs/msg/ColorRGBA",
        "float32 r\nfloat32 g\nfloat32 b\nfloat32 a\n",
    ),
    (
        "sensor_msgs/msg/CompressedImage",
        "std_msgs/Header header\nstring format\nuint8[] data\n",
    ),
    (
        "visualization_msgs/msg/UVCoordinate",
        "float32 u\nfloat32 v\n",
    ),
    (
        "visualization_msgs/msg/MeshFile",
        "string filename\nuint8[] data\n",
    ),
    (
        "visualization_msgs/msg/Marker",
        "int32 ARROW=0\nint32 CUBE=1\nint32 SPHERE=2\nint32 CYLINDER=3\nint32 LINE_STRIP=4\n\
         int32 LINE_LIST=5\nint32 CUBE_LIST=6\nint32 SPHERE_LIST=7\nint32 POINTS=8\n\
         int32 TEXT_VIEW_FACING=9\nint32 MESH_RESOURCE=10\nint32 TRIANGLE_LIST=11\n\
         int32 ARROW_STRIP=12\nint32 ADD=0\nint32 MODIFY=0\nint32 DELETE=2\nint32 DELETEALL=3\n\
         std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\n\
         geometry_msgs/Pose pose\ngeometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\n\
         builtin_interfaces/Duration lifetime\nbool frame_locked\ngeometry_msgs/Point[] points\n\
         std_msgs/ColorRGBA[] colors\nstring texture_resource\n\
         sensor_msgs/CompressedImage texture\nvisualization_msgs/UVCoordinate[] uv_coordinates\n\
         string text\nstring mesh_resource\nvisualization_msgs/MeshFile mesh_file\n\
         bool mesh_use_embedded_materials\n",
    ),
    (
        "visualization_msgs/msg/MarkerArray",
        "visualization_msgs/Marker[] markers\n",
    ),
    (
        "std_msgs/msg/MultiArrayDimension",
        "string label\nuint32 size\nuint32 stride\n",
    ),
    (
        "std_msgs/msg/MultiArrayLayout",
        "std_msgs/MultiArrayDimension[] dim\nuint32 data_offset\n",
    ),
    (
        "std_msgs/msg/Float64MultiArray",
        "std_msgs/MultiArrayLayout layout\nfloat64[] data\n",
    ),
    ("rosgraph_msgs/msg/Clock", "builtin_interfaces/Time clock\n"),
];

fn definition(name: &str) -> &'static str {
    DEFINITIONS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, d)| *d)
        .unwrap_or_else(|| panic!("no definition of {name}"))
}

/// `pkg/Type` in a definition → `pkg/msg/Type`.
fn full_name(short: &str) -> String {
    match short.split_once('/') {
        Some((pkg, ty)) => format!("{pkg}/msg/{ty}"),
        None => short.to_string(),
    }
}

/// One field of a definition: its type (without `[]`), whether it is a sequence, its name.
struct Field<'a> {
    ty: &'a str,
    sequence: bool,
    name: &'a str,
}

fn fields(definition: &str) -> impl Iterator<Item = Field<'_>> {
    definition.lines().filter_map(|line| {
        let (ty, name) = line.split_once(' ')?;
        if name.contains('=') {
            return None; // a constant
        }
        let (ty, sequence) = match ty.strip_suffix("[]") {
            Some(t) => (t, true),
            None => (ty, false),
        };
        Some(Field { ty, sequence, name })
    })
}

fn is_nested(ty: &str) -> bool {
    ty.contains('/')
}

/// The types `name` uses, depth first in the order they appear, each once (not `name`).
fn dependencies(name: &str) -> Vec<String> {
    fn walk(name: &str, seen: &mut Vec<String>) {
        for f in fields(definition(name)).filter(|f| is_nested(f.ty)) {
            let dep = full_name(f.ty);
            if !seen.contains(&dep) {
                seen.push(dep.clone());
                walk(&dep, seen);
            }
        }
    }
    let mut seen = Vec::new();
    walk(name, &mut seen);
    seen
}

/// The `ros2msg` schema of a type as rosbag2 and Foxglove read it: its definition, then each
/// type it uses under a line of 80 `=` and `MSG: pkg/Type`.
pub fn schema_text(ty: MessageType) -> String {
    let mut text = definition(ty.name).to_string();
    for dep in dependencies(ty.name) {
        text.push_str(&"=".repeat(80));
        text.push_str(&format!("\nMSG: {}\n", dep.replacen("/msg/", "/", 1)));
        text.push_str(definition(&dep));
    }
    text
}

/// The DDS type name rmw_zenoh puts in keys: `geometry_msgs::msg::dds_::PoseStamped_`.
pub fn dds_type_name(ty: MessageType) -> String {
    let mut parts = ty.name.split('/');
    let (pkg, kind, name) = (
        parts.next().unwrap_or(""),
        parts.next().unwrap_or(""),
        parts.next().unwrap_or(""),
    );
    format!("{pkg}::{kind}::dds_::{name}_")
}

/// The RIHS01 hash of a type, computed from its definition as rosidl does: the JSON of its
/// description and of every type it references (sorted by name), without default values, with
/// Python's `json.dumps` separators, through SHA-256.
pub fn rihs01(name: &str) -> String {
    fn type_id(ty: &str) -> u32 {
        match ty {
            "int8" => 2,
            "uint8" => 3,
            "int16" => 4,
            "uint16" => 5,
            "int32" => 6,
            "uint32" => 7,
            "int64" => 8,
            "uint64" => 9,
            "float32" => 10,
            "float64" => 11,
            "char" => 13,
            "bool" => 15,
            "byte" => 16,
            "string" => 17,
            nested if is_nested(nested) => 1,
            other => panic!("no type id for {other}"),
        }
    }
    let description = |name: &str| -> String {
        let fields: Vec<String> = fields(definition(name))
            .map(|f| {
                let id = type_id(f.ty) + if f.sequence { 144 } else { 0 };
                let nested = if is_nested(f.ty) {
                    full_name(f.ty)
                } else {
                    String::new()
                };
                format!(
                    "{{\"name\": \"{}\", \"type\": {{\"type_id\": {id}, \"capacity\": 0, \
                     \"string_capacity\": 0, \"nested_type_name\": \"{nested}\"}}}}",
                    f.name
                )
            })
            .collect();
        format!(
            "{{\"type_name\": \"{name}\", \"fields\": [{}]}}",
            fields.join(", ")
        )
    };
    let mut referenced = dependencies(name);
    referenced.sort();
    let json = format!(
        "{{\"type_description\": {}, \"referenced_type_descriptions\": [{}]}}",
        description(name),
        referenced
            .iter()
            .map(|r| description(r))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let digest = Sha256::digest(json.as_bytes());
    let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
    format!("RIHS01_{hex}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hash_constants_are_what_the_definitions_hash_to() {
        for ty in ALL_TYPES {
            assert_eq!(rihs01(ty.name), ty.hash, "{}", ty.name);
        }
    }

    #[test]
    fn a_schema_names_each_dependency_once_after_the_type() {
        let text = schema_text(POSE_STAMPED);
        assert!(text.starts_with("std_msgs/Header header\ngeometry_msgs/Pose pose\n"));
        let order: Vec<&str> = text
            .lines()
            .filter_map(|l| l.strip_prefix("MSG: "))
            .collect();
        assert_eq!(
            order,
            [
                "std_msgs/Header",
                "builtin_interfaces/Time",
                "geometry_msgs/Pose",
                "geometry_msgs/Point",
                "geometry_msgs/Quaternion"
            ]
        );
        assert_eq!(
            dds_type_name(MARKER_ARRAY),
            "visualization_msgs::msg::dds_::MarkerArray_"
        );
    }
}
