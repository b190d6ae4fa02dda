//! The Foxglove view of a recorded state: `/tf` (world → each drone, world → payload), the
//! `/scene` of drones, payload, cables and goal, and the `/points` cloud Rerun draws, in protobuf.

use crate::scenario::Scenario;
use crate::sim::state::{rotation_from_attitude, TeamState};
use rapier3d::glamx::Vec3;

/// Drawing geometry of a team: for the Foxglove scene and the ROS 2 markers.
#[derive(Debug, Clone)]
pub struct SceneGeometry {
    /// A drone's collision radius, m.
    pub drone_radius_m: f32,
    /// A drone's arm length, m.
    pub arm_m: f32,
    /// The payload's box, m.
    pub payload_size_m: [f32; 3],
    /// Where the cables attach.
    pub cables: crate::sim::CableGeometry,
}

impl SceneGeometry {
    /// The drawing geometry of a scenario's team.
    pub fn of(scenario: &Scenario) -> SceneGeometry {
        SceneGeometry {
            drone_radius_m: scenario.drone.collision_radius_m,
            arm_m: scenario.drone.arm_length_m,
            payload_size_m: scenario.payload.size_m,
            // A validated scenario always has one; without it, cables are not drawn.
            cables: crate::sim::CableGeometry::nominal(scenario).unwrap_or(
                crate::sim::CableGeometry {
                    drone_anchor_m: Vec3::ZERO,
                    payload_anchors_m: Vec::new(),
                    length_m: 0.0,
                },
            ),
        }
    }
}

/// The `/tf` transforms, `/scene` update and `/points` cloud of `state` at `log_time_ns`,
/// protobuf-encoded; `full` re-sends the bodies' shapes (else only cables and goal).
pub(super) fn scene_messages(
    g: &SceneGeometry,
    log_time_ns: u64,
    state: &TeamState,
    goal_m: Vec3,
    full: bool,
) -> [Vec<u8>; 3] {
    use foxglove::messages::{
        line_primitive, Color, CubePrimitive, Duration as FgDuration, FrameTransform,
        FrameTransforms, LinePrimitive, Point3, Pose, Quaternion, SceneEntity, SceneUpdate,
        SpherePrimitive, Timestamp, Vector3,
    };
    let stamp = Some(Timestamp::new(
        (log_time_ns / 1_000_000_000) as u32,
        (log_time_ns % 1_000_000_000) as u32,
    ));
    // Display only: f32 precision is plenty.
    let v3 = |v: Vec3| Vector3 {
        x: v.x as f64,
        y: v.y as f64,
        z: v.z as f64,
    };
    let quat = |a: Vec3| {
        let q = rotation_from_attitude(a);
        Quaternion {
            x: q.x as f64,
            y: q.y as f64,
            z: q.z as f64,
            w: q.w as f64,
        }
    };
    let transform = |child: String, position: Vec3, attitude: Vec3| FrameTransform {
        timestamp: stamp,
        parent_frame_id: "world".into(),
        child_frame_id: child,
        translation: Some(v3(position)),
        rotation: Some(quat(attitude)),
    };
    let mut transforms: Vec<FrameTransform> = state
        .drones
        .iter()
        .enumerate()
        .map(|(i, d)| transform(format!("drone{i}"), d.position_m, d.attitude_rad))
        .collect();
    if let Some(p) = &state.payload {
        transforms.push(transform("payload".into(), p.position_m, p.attitude_rad));
    }
    let tf = encode(&FrameTransforms { transforms });

    let color = |r: f64, g: f64, b: f64, a: f64| Some(Color { r, g, b, a });
    let at = |position: Vec3| {
        Some(Pose {
            position: Some(v3(position)),
            orientation: Some(Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 1.0,
            }),
        })
    };
    let size = |x: f32, y: f32, z: f32| Some(v3(Vec3::new(x, y, z)));
    let entity = |id: String, frame: String| SceneEntity {
        timestamp: stamp,
        frame_id: frame,
        id,
        lifetime: Some(FgDuration::new(0, 0)),
        frame_locked: true,
        ..Default::default()
    };
    let mut entities = Vec::new();
    for i in (0..state.drones.len()).filter(|_| full) {
        // The body as a flat box across the rotors, and a sphere for the hub.
        let hub = g.drone_radius_m * 0.5;
        entities.push(SceneEntity {
            cubes: vec![CubePrimitive {
                pose: at(Vec3::ZERO),
                size: size(g.arm_m * 2.0, g.arm_m * 2.0, 0.04),
                color: if i == 0 {
                    color(0.95, 0.55, 0.1, 1.0)
                } else {
                    color(0.2, 0.6, 0.95, 1.0)
                },
            }],
            spheres: vec![SpherePrimitive {
                pose: at(Vec3::ZERO),
                size: size(hub, hub, hub),
                color: color(0.9, 0.9, 0.9, 1.0),
            }],
            ..entity(format!("drone{i}"), format!("drone{i}"))
        });
    }
    if state.payload.is_some() {
        if full {
            let [sx, sy, sz] = g.payload_size_m;
            entities.push(SceneEntity {
                cubes: vec![CubePrimitive {
                    pose: at(Vec3::ZERO),
                    size: size(sx, sy, sz),
                    color: color(0.6, 0.45, 0.3, 1.0),
                }],
                ..entity("payload".into(), "payload".into())
            });
        }
        let points = crate::metrics::cable_anchors_world(state, &g.cables)
            .into_iter()
            .flat_map(|(a, b)| [a, b])
            .map(|p| Point3 {
                x: p.x as f64,
                y: p.y as f64,
                z: p.z as f64,
            })
            .collect();
        entities.push(SceneEntity {
            lines: vec![LinePrimitive {
                r#type: line_primitive::Type::LineList as i32,
                pose: at(Vec3::ZERO),
                thickness: 0.02,
                scale_invariant: false,
                points,
                color: color(0.85, 0.85, 0.85, 1.0),
                colors: vec![],
                indices: vec![],
            }],
            ..entity("cables".into(), "world".into())
        });
    }
    entities.push(SceneEntity {
        spheres: vec![SpherePrimitive {
            pose: at(goal_m),
            size: size(0.3, 0.3, 0.3),
            color: color(0.2, 0.9, 0.3, 0.6),
        }],
        ..entity("goal".into(), "world".into())
    });
    let scene = encode(&SceneUpdate {
        deletions: vec![],
        entities,
    });
    [tf, scene, points_message(g, log_time_ns, state, goal_m)]
}

/// The `/points` cloud: x, y, z (f32) and r, g, b, a (u8) per point, in `world`.
fn points_message(g: &SceneGeometry, log_time_ns: u64, state: &TeamState, goal_m: Vec3) -> Vec<u8> {
    use foxglove::messages::packed_element_field::NumericType;
    use foxglove::messages::{PackedElementField, PointCloud, Timestamp};
    const STRIDE: usize = 16;
    const CABLE_POINTS: usize = 8;
    let mut data = Vec::with_capacity(STRIDE * 64);
    let mut point = |p: Vec3, rgba: [u8; 4]| {
        for v in [p.x, p.y, p.z] {
            data.extend_from_slice(&v.to_le_bytes());
        }
        data.extend_from_slice(&rgba);
    };
    for (i, d) in state.drones.iter().enumerate() {
        let leader = i == 0;
        point(
            d.position_m,
            if leader {
                [242, 140, 26, 255]
            } else {
                [51, 153, 242, 255]
            },
        );
    }
    if let Some(p) = &state.payload {
        point(p.position_m, [153, 115, 77, 255]);
        for (a, b) in crate::metrics::cable_anchors_world(state, &g.cables) {
            for k in 1..CABLE_POINTS {
                let t = k as f32 / CABLE_POINTS as f32;
                point(a + (b - a) * t, [217, 217, 217, 255]);
            }
        }
    }
    point(goal_m, [51, 230, 77, 255]);
    let field = |name: &str, offset: u32, kind: NumericType| PackedElementField {
        name: name.into(),
        offset,
        r#type: kind as i32,
    };
    let cloud = PointCloud {
        timestamp: Some(Timestamp::new(
            (log_time_ns / 1_000_000_000) as u32,
            (log_time_ns % 1_000_000_000) as u32,
        )),
        frame_id: "world".into(),
        pose: None,
        point_stride: STRIDE as u32,
        fields: vec![
            field("x", 0, NumericType::Float32),
            field("y", 4, NumericType::Float32),
            field("z", 8, NumericType::Float32),
            field("red", 12, NumericType::Uint8),
            field("green", 13, NumericType::Uint8),
            field("blue", 14, NumericType::Uint8),
            field("alpha", 15, NumericType::Uint8),
        ],
        data: foxglove::bytes::Bytes::from(data),
    };
    encode(&cloud)
}

fn encode<T: foxglove::Encode>(message: &T) -> Vec<u8> {
    let mut data = Vec::with_capacity(message.encoded_len().unwrap_or(512));
    message
        .encode(&mut data)
        .expect("a Vec grows to fit a message");
    data
}
