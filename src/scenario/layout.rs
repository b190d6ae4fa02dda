//! Where everything starts: the team hovering in formation with the payload hanging still below.

use super::Scenario;
use rapier3d::glamx::Vec3;

/// The hover geometry of a scenario: slots, cable anchors and the start positions.
#[derive(Debug, Clone, PartialEq)]
pub struct HoverLayout {
    /// Each drone's start position, m.
    pub drone_positions_m: Vec<Vec3>,
    /// The payload's start position, m (None without a payload).
    pub payload_position_m: Option<Vec3>,
    /// Each cable's anchor on the payload, payload frame, m.
    pub payload_anchors_m: Vec<Vec3>,
    /// The leader's position minus the payload's in hover, m: where the leader must be for the
    /// payload to hang at a point.
    pub leader_from_payload_m: Vec3,
}

/// The hover layout with the scenario's nominal cable length.
pub fn hover_layout(s: &Scenario) -> Result<HoverLayout, String> {
    hover_layout_with(s, s.cable.length_m)
}

/// The hover layout for a given cable length (randomized episodes change it). Each drone hangs
/// its cable towards its formation slot; the drones fly at the height where the shortest vertical
/// reach is taut, so no cable is over-stretched. Errors when a slot is too far out for its cable.
pub fn hover_layout_with(s: &Scenario, cable_length_m: f32) -> Result<HoverLayout, String> {
    let offsets: Vec<Vec3> = s
        .formation_offsets()
        .iter()
        .map(|o| Vec3::from_array(*o))
        .collect();
    let n = offsets.len();
    let centroid = offsets.iter().copied().sum::<Vec3>() / n as f32;
    let start = Vec3::from_array(s.team.start_position_m);
    if !s.payload.enabled {
        // The leader starts at the start point; the others at their slots.
        let lead = offsets[s.team.leader];
        let drone_positions_m = offsets.iter().map(|o| start + (*o - lead)).collect();
        return Ok(HoverLayout {
            drone_positions_m,
            payload_position_m: None,
            payload_anchors_m: Vec::new(),
            leader_from_payload_m: Vec3::ZERO,
        });
    }
    let slots: Vec<Vec3> = offsets.iter().map(|o| *o - centroid).collect();
    let half = Vec3::from_array(s.payload.size_m) * 0.5;
    let payload_anchors_m: Vec<Vec3> = if s.payload.attachment_points_m.is_empty() {
        slots
            .iter()
            .map(|slot| default_anchor(*slot, half))
            .collect()
    } else {
        s.payload
            .attachment_points_m
            .iter()
            .map(|a| Vec3::from_array(*a))
            .collect()
    };
    let drone_anchor = Vec3::from_array(s.cable.drone_attachment_m);
    // Height of each drone's centre above the payload's centre if its own cable is taut.
    let mut height = f32::INFINITY;
    for (i, slot) in slots.iter().enumerate() {
        let horizontal = (*slot + drone_anchor - payload_anchors_m[i])
            .truncate()
            .length();
        if horizontal >= 0.97 * cable_length_m {
            return Err(format!(
                "drone {i}'s slot is {horizontal:.2} m sideways from its payload anchor; the cable ({cable_length_m:.2} m) cannot reach it hanging"
            ));
        }
        let vertical = libm::sqrtf(cable_length_m * cable_length_m - horizontal * horizontal);
        let h = payload_anchors_m[i].z - drone_anchor.z + vertical - slot.z;
        height = height.min(h);
    }
    let drone_positions_m: Vec<Vec3> = slots
        .iter()
        .map(|slot| start + *slot + Vec3::Z * height)
        .collect();
    let leader_from_payload_m = drone_positions_m[s.team.leader] - start;
    Ok(HoverLayout {
        drone_positions_m,
        payload_position_m: Some(start),
        payload_anchors_m,
        leader_from_payload_m,
    })
}

/// The payload's static balance in the hover geometry: each cable's direction and tension.
#[derive(Debug, Clone, PartialEq)]
pub struct CableStatics {
    /// Unit vector along each cable from the payload's anchor to the drone's, world frame.
    pub directions: Vec<Vec3>,
    /// Each cable's tension, N (0 for a drone that does not carry).
    pub tensions_n: Vec<f64>,
}

/// The statics of the hover layout ([`cable_statics`] of its drones and payload; None without
/// a payload, a layout or a carrier).
pub fn static_cable_tensions_n(s: &Scenario, carrying: &[bool]) -> Option<CableStatics> {
    let layout = hover_layout(s).ok()?;
    let payload = layout.payload_position_m?;
    let anchor = Vec3::from_array(s.cable.drone_attachment_m);
    let drone_anchors: Vec<Vec3> = layout
        .drone_positions_m
        .iter()
        .map(|p| *p + anchor)
        .collect();
    let weight_n = s.payload.mass_kg as f64 * s.world.gravity_m_s2 as f64;
    cable_statics(
        &drone_anchors,
        payload,
        &layout.payload_anchors_m,
        weight_n,
        carrying,
    )
}

/// The least-squares tensions `t` of a hanging payload's balance of forces and of moments
/// about its centre, `Σ tᵢ uᵢ = W ẑ` and `Σ tᵢ rᵢ × uᵢ = 0`, with `uᵢ` the unit vector along
/// cable i from the payload's anchor to the drone's (`drone_anchors_m[i]`, world frame) and
/// `rᵢ` the cable's anchor relative to the payload's centre `payload_m` (world axes), over the
/// cables of the drones that carry (`carrying[i]`). Three cables have one solution; four or
/// more the one of least norm. None without a carrier.
pub fn cable_statics(
    drone_anchors_m: &[Vec3],
    payload_m: Vec3,
    payload_anchors_m: &[Vec3],
    weight_n: f64,
    carrying: &[bool],
) -> Option<CableStatics> {
    let n = drone_anchors_m.len();
    let directions: Vec<Vec3> = (0..n)
        .map(|i| (drone_anchors_m[i] - payload_m - payload_anchors_m[i]).normalize_or_zero())
        .collect();
    let carriers: Vec<usize> = (0..n).filter(|i| carrying[*i]).collect();
    if carriers.is_empty() {
        return None;
    }
    let columns: Vec<nalgebra::Vector6<f64>> = carriers
        .iter()
        .map(|&i| {
            let u = directions[i];
            let m = payload_anchors_m[i].cross(u);
            nalgebra::Vector6::new(u.x, u.y, u.z, m.x, m.y, m.z).map(|x| x as f64)
        })
        .collect();
    let a = nalgebra::Matrix6xX::from_columns(&columns);
    let mut weight = nalgebra::Vector6::zeros();
    weight[2] = weight_n;
    let solved = a.pseudo_inverse(1e-9).ok()? * weight;
    let mut tensions_n = vec![0.0; n];
    for (k, &i) in carriers.iter().enumerate() {
        tensions_n[i] = solved[k];
    }
    Some(CableStatics {
        directions,
        tensions_n,
    })
}

/// A point on the edge of the payload's top face in the direction of the drone's slot (the top
/// centre for a drone right above it).
fn default_anchor(slot: Vec3, half: Vec3) -> Vec3 {
    let dir = slot.truncate();
    if dir.length() < 1e-6 {
        return Vec3::new(0.0, 0.0, half.z);
    }
    let scale_x = if dir.x.abs() > 1e-6 {
        half.x / dir.x.abs()
    } else {
        f32::INFINITY
    };
    let scale_y = if dir.y.abs() > 1e-6 {
        half.y / dir.y.abs()
    } else {
        f32::INFINITY
    };
    let edge = dir * scale_x.min(scale_y);
    Vec3::new(edge.x, edge.y, half.z)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn single_drone_hangs_payload_one_cable_below() {
        let mut s = Scenario::default();
        s.team.drones = 1;
        s.team.formation_offsets_m = vec![];
        let l = hover_layout(&s).unwrap();
        let drop = l.drone_positions_m[0] - l.payload_position_m.unwrap();
        let expected = s.cable.length_m + s.payload.size_m[2] / 2.0 - s.cable.drone_attachment_m[2];
        assert!((drop.z - expected).abs() < 1e-5);
        assert!(drop.truncate().length() < 1e-6);
    }

    #[test]
    fn too_wide_formation_is_refused() {
        let mut s = Scenario::default();
        s.team.formation_offsets_m.clear();
        s.team.formation_radius_m = 5.0;
        assert!(hover_layout(&s).is_err());
    }
}
