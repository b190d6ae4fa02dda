//! A recorded step as ROS 2 messages, CDR-encoded: `/tf` (world → each drone, world → payload),
//! `/skyhaul/payload/pose`, the `/skyhaul/markers` rviz2 draws (drones, payload, cables, goal),
//! `/skyhaul/metrics` and `/clock`. Built from the same state, metrics and reward messages the
//! recording holds, so a live session and a bag exported from its recording carry equal values.

use super::cdr::CdrWriter;
use super::types::{self, MessageType};
use crate::record::messages::{MetricsMsg, RewardMsg, StateMsg};
use crate::record::SceneGeometry;
use crate::sim::state::rotation_from_attitude;
use rapier3d::glamx::Vec3;

/// The frame every pose is given in.
pub const WORLD_FRAME: &str = "world";

/// A ROS 2 topic skyhaul publishes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RosTopic {
    /// Its fully qualified name.
    pub name: &'static str,
    /// Its message type.
    pub ty: MessageType,
    /// The history depth it is offered with (reliable, volatile, keep last).
    pub depth: u32,
}

/// `/tf`: tf2's transforms (depth 100, as tf2's broadcaster offers it).
pub const TF: RosTopic = RosTopic {
    name: "/tf",
    ty: types::TF_MESSAGE,
    depth: 100,
};
/// `/skyhaul/payload/pose`.
pub const PAYLOAD_POSE: RosTopic = RosTopic {
    name: "/skyhaul/payload/pose",
    ty: types::POSE_STAMPED,
    depth: 10,
};
/// `/skyhaul/markers`.
pub const MARKERS: RosTopic = RosTopic {
    name: "/skyhaul/markers",
    ty: types::MARKER_ARRAY,
    depth: 10,
};
/// `/skyhaul/metrics`: the values of [`METRIC_LABELS`], in order.
pub const METRICS: RosTopic = RosTopic {
    name: "/skyhaul/metrics",
    ty: types::FLOAT64_MULTI_ARRAY,
    depth: 10,
};
/// `/clock`: simulated time, for nodes run with `use_sim_time`.
pub const CLOCK: RosTopic = RosTopic {
    name: "/clock",
    ty: types::CLOCK,
    depth: 10,
};
/// `/skyhaul/goal`: a goal from ROS (honoured with `--accept-remote-commands`).
pub const GOAL: RosTopic = RosTopic {
    name: "/skyhaul/goal",
    ty: types::POSE_STAMPED,
    depth: 10,
};

/// The topics a session publishes, in this order in [`StepMessages::all`].
pub const PUBLISHED: [RosTopic; 5] = [TF, PAYLOAD_POSE, MARKERS, METRICS, CLOCK];

/// The label of `/skyhaul/metrics`' one dimension: the names of its values, comma-separated.
pub const METRIC_LABELS: [&str; 9] = [
    "episode",
    "time_s",
    "goal_error_m",
    "max_swing_deg",
    "pendulum_deg",
    "carried_speed_m_s",
    "max_formation_error_m",
    "reward",
    "return",
];

/// One step's ROS 2 messages (CDR), stamped at the step's log time (simulated ns since the
/// session's start).
#[derive(Debug, Clone, PartialEq)]
pub struct StepMessages {
    /// `/tf`.
    pub tf: Vec<u8>,
    /// `/skyhaul/payload/pose` (none without a payload).
    pub payload_pose: Option<Vec<u8>>,
    /// `/skyhaul/markers`.
    pub markers: Vec<u8>,
    /// `/skyhaul/metrics`.
    pub metrics: Vec<u8>,
    /// `/clock`.
    pub clock: Vec<u8>,
}

impl StepMessages {
    /// Each published topic with its message, in [`PUBLISHED`] order (a missing pose left out).
    pub fn all(&self) -> Vec<(RosTopic, &[u8])> {
        let mut out = vec![(TF, self.tf.as_slice())];
        if let Some(p) = &self.payload_pose {
            out.push((PAYLOAD_POSE, p.as_slice()));
        }
        out.push((MARKERS, &self.markers));
        out.push((METRICS, &self.metrics));
        out.push((CLOCK, &self.clock));
        out
    }
}

fn time(w: &mut CdrWriter, stamp_ns: u64) {
    w.i32((stamp_ns / 1_000_000_000) as i32);
    w.u32((stamp_ns % 1_000_000_000) as u32);
}

fn header(w: &mut CdrWriter, stamp_ns: u64, frame: &str) {
    time(w, stamp_ns);
    w.string(frame);
}

fn xyz(w: &mut CdrWriter, v: [f64; 3]) {
    for c in v {
        w.f64(c);
    }
}

fn quaternion(w: &mut CdrWriter, attitude_rad: Vec3) {
    let q = rotation_from_attitude(attitude_rad);
    for c in [q.x, q.y, q.z, q.w] {
        w.f64(c as f64);
    }
}

fn pose(w: &mut CdrWriter, position: [f64; 3], attitude_rad: Vec3) {
    xyz(w, position);
    quaternion(w, attitude_rad);
}

fn wide(v: Vec3) -> [f64; 3] {
    [v.x as f64, v.y as f64, v.z as f64]
}

/// The messages of one recorded step.
pub fn step_messages(
    geometry: &SceneGeometry,
    stamp_ns: u64,
    state: &StateMsg,
    metrics: &MetricsMsg,
    reward: &RewardMsg,
) -> StepMessages {
    let team = state.to_state();
    // /tf: world → drone<i>, world → payload.
    let mut w = CdrWriter::new();
    let bodies: Vec<(String, [f64; 3], Vec3)> = team
        .drones
        .iter()
        .enumerate()
        .map(|(i, d)| (format!("drone{i}"), wide(d.position_m), d.attitude_rad))
        .chain(
            team.payload
                .iter()
                .map(|p| ("payload".to_string(), wide(p.position_m), p.attitude_rad)),
        )
        .collect();
    w.len(bodies.len());
    for (child, position, attitude) in &bodies {
        header(&mut w, stamp_ns, WORLD_FRAME);
        w.string(child);
        pose(&mut w, *position, *attitude);
    }
    let tf = w.finish();

    let payload_pose = team.payload.map(|p| {
        let mut w = CdrWriter::new();
        header(&mut w, stamp_ns, WORLD_FRAME);
        pose(&mut w, wide(p.position_m), p.attitude_rad);
        w.finish()
    });

    let markers = markers(geometry, stamp_ns, &team, metrics.goal());

    let mut w = CdrWriter::new();
    w.len(1);
    w.string(&METRIC_LABELS.join(","));
    w.u32(METRIC_LABELS.len() as u32);
    w.u32(METRIC_LABELS.len() as u32);
    w.u32(0);
    let formation = metrics
        .formation_error_m
        .iter()
        .map(|x| x.0)
        .fold(0.0f32, f32::max);
    let values = [
        metrics.episode as f64,
        metrics.time_s,
        metrics.goal_error_m.0 as f64,
        metrics.max_swing_deg.0 as f64,
        metrics.pendulum_deg.map_or(f64::NAN, |x| x.0 as f64),
        metrics.carried_speed_m_s.map_or(f64::NAN, |x| x.0 as f64),
        formation as f64,
        reward.reward.0 as f64,
        reward.return_.0 as f64,
    ];
    w.len(values.len());
    for v in values {
        w.f64(v);
    }
    let metrics = w.finish();

    let mut w = CdrWriter::new();
    time(&mut w, stamp_ns);
    let clock = w.finish();

    StepMessages {
        tf,
        payload_pose,
        markers,
        metrics,
        clock,
    }
}

/// A marker's shape (visualization_msgs/Marker's type constants).
#[derive(Debug, Clone, Copy)]
enum Shape {
    Cube = 1,
    Sphere = 2,
    LineList = 5,
}

struct Marker<'a> {
    ns: &'a str,
    id: i32,
    shape: Shape,
    frame: String,
    position: [f64; 3],
    scale: [f64; 3],
    rgba: [f32; 4],
    points: Vec<[f64; 3]>,
}

fn marker(w: &mut CdrWriter, stamp_ns: u64, m: &Marker) {
    header(w, stamp_ns, &m.frame);
    w.string(m.ns);
    w.i32(m.id);
    w.i32(m.shape as i32);
    w.i32(0); // ADD (or modify)
    pose(w, m.position, Vec3::ZERO);
    xyz(w, m.scale);
    for c in m.rgba {
        w.f32(c);
    }
    w.i32(0); // lifetime 0: until replaced
    w.u32(0);
    w.bool(true); // frame_locked: bodies follow their /tf frames
    w.len(m.points.len());
    for p in &m.points {
        xyz(w, *p);
    }
    w.len(0); // colors
    w.string(""); // texture_resource
    header(w, 0, ""); // texture: an empty CompressedImage
    w.string("");
    w.bytes(&[]);
    w.len(0); // uv_coordinates
    w.string(""); // text
    w.string(""); // mesh_resource
    w.string(""); // mesh_file: none
    w.bytes(&[]);
    w.bool(false); // mesh_use_embedded_materials
}

/// The markers rviz2 draws: each drone as a flat box across its rotors (the leader orange), the
/// payload as its box, the cables as lines and the goal as a sphere — the recording's `/scene`.
fn markers(
    g: &SceneGeometry,
    stamp_ns: u64,
    team: &crate::sim::state::TeamState,
    goal_m: Vec3,
) -> Vec<u8> {
    let mut all = Vec::new();
    for i in 0..team.drones.len() {
        all.push(Marker {
            ns: "drones",
            id: i as i32,
            shape: Shape::Cube,
            frame: format!("drone{i}"),
            position: [0.0; 3],
            scale: [g.arm_m as f64 * 2.0, g.arm_m as f64 * 2.0, 0.04],
            rgba: if i == 0 {
                [0.95, 0.55, 0.1, 1.0]
            } else {
                [0.2, 0.6, 0.95, 1.0]
            },
            points: Vec::new(),
        });
    }
    if team.payload.is_some() {
        let [sx, sy, sz] = g.payload_size_m;
        all.push(Marker {
            ns: "payload",
            id: 0,
            shape: Shape::Cube,
            frame: "payload".into(),
            position: [0.0; 3],
            scale: [sx as f64, sy as f64, sz as f64],
            rgba: [0.6, 0.45, 0.3, 1.0],
            points: Vec::new(),
        });
        all.push(Marker {
            ns: "cables",
            id: 0,
            shape: Shape::LineList,
            frame: WORLD_FRAME.into(),
            position: [0.0; 3],
            scale: [0.02, 0.0, 0.0], // line width
            rgba: [0.85, 0.85, 0.85, 1.0],
            points: crate::metrics::cable_anchors_world(team, &g.cables)
                .into_iter()
                .flat_map(|(a, b)| [wide(a), wide(b)])
                .collect(),
        });
    }
    all.push(Marker {
        ns: "goal",
        id: 0,
        shape: Shape::Sphere,
        frame: WORLD_FRAME.into(),
        position: wide(goal_m),
        scale: [0.3; 3],
        rgba: [0.2, 0.9, 0.3, 0.6],
        points: Vec::new(),
    });
    let mut w = CdrWriter::new();
    w.len(all.len());
    for m in &all {
        marker(&mut w, stamp_ns, m);
    }
    w.finish()
}

/// A goal from a `geometry_msgs/PoseStamped`: its frame and position (the orientation is
/// ignored).
pub fn goal_from_pose(cdr: &[u8]) -> Result<(String, [f64; 3]), super::cdr::CdrError> {
    let mut r = super::cdr::CdrReader::new(cdr)?;
    r.i32()?;
    r.u32()?;
    let frame = r.string()?;
    Ok((frame, [r.f64()?, r.f64()?, r.f64()?]))
}
