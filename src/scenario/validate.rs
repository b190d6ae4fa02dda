//! A scenario's ranges and consistency ([`Scenario::validate`]): every rule names the dotted
//! field it checks.

use super::*;

impl Scenario {
    /// Checks ranges and consistency; on failure returns (dotted field, message).
    pub fn validate(&self) -> Result<(), (String, String)> {
        let err = |field: &str, message: String| Err((field.to_string(), message));
        let positive = |field: &str, v: f32| -> Result<(), (String, String)> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                err(field, format!("must be a positive number, got {v}"))
            }
        };
        let non_negative = |field: &str, v: f32| -> Result<(), (String, String)> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                err(field, format!("must be zero or positive, got {v}"))
            }
        };
        let finite3 = |field: &str, v: &[f32; 3]| -> Result<(), (String, String)> {
            if v.iter().all(|x| x.is_finite()) {
                Ok(())
            } else {
                err(field, format!("must be finite, got {v:?}"))
            }
        };

        self.planner.validate()?;
        if self.name.trim().is_empty() {
            return err("name", "must not be empty".into());
        }
        let t = &self.team;
        if t.drones == 0 || t.drones > MAX_DRONES {
            return err(
                "team.drones",
                format!("must be between 1 and {MAX_DRONES}, got {}", t.drones),
            );
        }
        if t.leader >= t.drones {
            return err(
                "team.leader",
                format!("must be a drone index below {}, got {}", t.drones, t.leader),
            );
        }
        if !t.formation_offsets_m.is_empty() {
            if t.formation_offsets_m.len() != t.drones {
                return err(
                    "team.formation_offsets_m",
                    format!(
                        "needs one offset per drone ({}), got {}",
                        t.drones,
                        t.formation_offsets_m.len()
                    ),
                );
            }
            for o in &t.formation_offsets_m {
                finite3("team.formation_offsets_m", o)?;
            }
            if t.formation_offsets_m[t.leader] != [0.0, 0.0, 0.0] {
                return err(
                    "team.formation_offsets_m",
                    "the leader's offset must be [0, 0, 0]".into(),
                );
            }
        }
        non_negative("team.formation_radius_m", t.formation_radius_m)?;
        finite3("team.start_position_m", &t.start_position_m)?;

        let d = &self.drone;
        positive("drone.mass_kg", d.mass_kg)?;
        positive("drone.arm_length_m", d.arm_length_m)?;
        for &i in &d.inertia_kg_m2 {
            positive("drone.inertia_kg_m2", i)?;
        }
        positive("drone.rotor_max_thrust_n", d.rotor_max_thrust_n)?;
        non_negative("drone.rotor_min_thrust_n", d.rotor_min_thrust_n)?;
        if d.rotor_min_thrust_n >= d.rotor_max_thrust_n {
            return err(
                "drone.rotor_min_thrust_n",
                "must be below drone.rotor_max_thrust_n".into(),
            );
        }
        positive("drone.motor_time_constant_s", d.motor_time_constant_s)?;
        non_negative("drone.yaw_moment_per_thrust_m", d.yaw_moment_per_thrust_m)?;
        non_negative("drone.drag_n_s_per_m", d.drag_n_s_per_m)?;
        positive("drone.collision_radius_m", d.collision_radius_m)?;
        if !(d.max_tilt_deg > 0.0 && d.max_tilt_deg < 80.0) {
            return err(
                "drone.max_tilt_deg",
                format!("must be in (0, 80), got {}", d.max_tilt_deg),
            );
        }
        positive("drone.max_yaw_rate_deg_s", d.max_yaw_rate_deg_s)?;
        positive("drone.attitude_kp", d.attitude_kp)?;
        non_negative("drone.attitude_kd", d.attitude_kd)?;
        positive("drone.yaw_rate_kp", d.yaw_rate_kp)?;

        let p = &self.payload;
        if p.enabled {
            positive("payload.mass_kg", p.mass_kg)?;
            for &s in &p.size_m {
                positive("payload.size_m", s)?;
            }
            non_negative("payload.drag_n_s_per_m", p.drag_n_s_per_m)?;
            if !p.attachment_points_m.is_empty() && p.attachment_points_m.len() != t.drones {
                return err(
                    "payload.attachment_points_m",
                    format!(
                        "needs one point per drone ({}), got {}",
                        t.drones,
                        p.attachment_points_m.len()
                    ),
                );
            }
            for a in &p.attachment_points_m {
                finite3("payload.attachment_points_m", a)?;
            }
            positive("cable.length_m", self.cable.length_m)?;
            finite3("cable.drone_attachment_m", &self.cable.drone_attachment_m)?;
            // The team must be able to lift drones and payload with margin for control.
            let lift = 4.0 * d.rotor_max_thrust_n * t.drones as f32;
            let weight = (d.mass_kg * t.drones as f32 + p.mass_kg) * self.world.gravity_m_s2;
            if lift < 1.3 * weight {
                return err(
                    "payload.mass_kg",
                    format!("the team cannot lift it: total thrust {lift:.1} N < 1.3 × weight {weight:.1} N"),
                );
            }
        } else if 4.0 * d.rotor_max_thrust_n < 1.3 * d.mass_kg * self.world.gravity_m_s2 {
            return err(
                "drone.rotor_max_thrust_n",
                "too weak to lift the drone with margin".into(),
            );
        }

        let w = &self.world;
        positive("world.gravity_m_s2", w.gravity_m_s2)?;
        positive("world.physics_dt_s", w.physics_dt_s)?;
        if w.physics_dt_s > 0.02 {
            return err(
                "world.physics_dt_s",
                format!(
                    "must be at most 0.02 s for a stable attitude loop, got {}",
                    w.physics_dt_s
                ),
            );
        }
        positive("world.control_dt_s", w.control_dt_s)?;
        let ratio = w.control_dt_s / w.physics_dt_s;
        if ratio < 0.999 || (ratio - ratio.round()).abs() > 1e-3 {
            return err(
                "world.control_dt_s",
                format!(
                    "must be a whole multiple of world.physics_dt_s ({}), got {}",
                    w.physics_dt_s, w.control_dt_s
                ),
            );
        }
        finite3("world.bounds_min_m", &w.bounds_min_m)?;
        finite3("world.bounds_max_m", &w.bounds_max_m)?;
        for k in 0..3 {
            if w.bounds_min_m[k] >= w.bounds_max_m[k] {
                return err(
                    "world.bounds_max_m",
                    "must be above world.bounds_min_m on every axis".into(),
                );
            }
        }
        if w.bounds_min_m[2] < 0.0 {
            return err(
                "world.bounds_min_m",
                "must not reach below the ground (z = 0)".into(),
            );
        }
        positive("world.crash_speed_m_s", w.crash_speed_m_s)?;
        if w.solver_iterations == 0 || w.solver_iterations > 64 {
            return err(
                "world.solver_iterations",
                format!("must be between 1 and 64, got {}", w.solver_iterations),
            );
        }

        finite3("wind.mean_m_s", &self.wind.mean_m_s)?;
        non_negative("wind.gust_std_m_s", self.wind.gust_std_m_s)?;
        positive("wind.correlation_time_s", self.wind.correlation_time_s)?;

        let n = &self.sensor_noise;
        non_negative("sensor_noise.position_std_m", n.position_std_m)?;
        non_negative("sensor_noise.velocity_std_m_s", n.velocity_std_m_s)?;
        non_negative("sensor_noise.attitude_std_deg", n.attitude_std_deg)?;
        non_negative("sensor_noise.rate_std_deg_s", n.rate_std_deg_s)?;

        let r = &self.randomization;
        for (field, v) in [
            ("randomization.drone_mass_fraction", r.drone_mass_fraction),
            (
                "randomization.payload_mass_fraction",
                r.payload_mass_fraction,
            ),
            (
                "randomization.cable_length_fraction",
                r.cable_length_fraction,
            ),
        ] {
            if !(0.0..0.5).contains(&v) {
                return err(field, format!("must be in [0, 0.5), got {v}"));
            }
        }

        let e = &self.episode;
        positive("episode.duration_s", e.duration_s)?;
        if e.duration_s < w.control_dt_s {
            return err(
                "episode.duration_s",
                "must be at least one control period".into(),
            );
        }
        positive("episode.success_radius_m", e.success_radius_m)?;
        non_negative("episode.success_hold_s", e.success_hold_s)?;
        positive("episode.settle_radius_m", e.settle_radius_m)?;

        let g = &self.goal;
        let inside =
            |v: &[f32; 3]| (0..3).all(|k| v[k] > w.bounds_min_m[k] && v[k] < w.bounds_max_m[k]);
        match (&g.box_min_m, &g.box_max_m, g.waypoints_m.is_empty()) {
            (None, None, true) => {
                return err(
                    "goal",
                    "give either goal.waypoints_m or goal.box_min_m and goal.box_max_m".into(),
                )
            }
            (Some(_), None, _) => {
                return err("goal.box_max_m", "is needed with goal.box_min_m".into())
            }
            (None, Some(_), _) => {
                return err("goal.box_min_m", "is needed with goal.box_max_m".into())
            }
            (Some(_), Some(_), false) => {
                return err(
                    "goal.waypoints_m",
                    "give either waypoints or a box, not both".into(),
                )
            }
            (Some(lo), Some(hi), true) => {
                finite3("goal.box_min_m", lo)?;
                finite3("goal.box_max_m", hi)?;
                if (0..3).any(|k| lo[k] > hi[k]) {
                    return err(
                        "goal.box_max_m",
                        "must not be below goal.box_min_m on any axis".into(),
                    );
                }
                if !inside(lo) || !inside(hi) {
                    return err(
                        "goal.box_min_m",
                        "the waypoint box must lie inside the world bounds".into(),
                    );
                }
            }
            (None, None, false) => {
                for wp in &g.waypoints_m {
                    finite3("goal.waypoints_m", wp)?;
                    if !inside(wp) {
                        return err(
                            "goal.waypoints_m",
                            format!("waypoint {wp:?} is outside the world bounds"),
                        );
                    }
                }
            }
        }

        let rw = &self.reward;
        for (field, v) in [
            ("reward.distance_weight", rw.distance_weight),
            ("reward.velocity_weight", rw.velocity_weight),
            ("reward.action_weight", rw.action_weight),
            ("reward.swing_weight", rw.swing_weight),
            ("reward.formation_weight", rw.formation_weight),
            ("reward.proximity_weight", rw.proximity_weight),
            ("reward.leader_weight", rw.leader_weight),
            ("reward.pendulum_weight", rw.pendulum_weight),
            ("reward.pendulum_rate_weight", rw.pendulum_rate_weight),
            ("reward.pendulum_excess_weight", rw.pendulum_excess_weight),
            ("reward.approach_weight", rw.approach_weight),
            ("reward.terminal_weight", rw.terminal_weight),
        ] {
            non_negative(field, v)?;
        }
        positive("reward.pendulum_limit_deg", rw.pendulum_limit_deg)?;
        positive("reward.approach_speed_m_s", rw.approach_speed_m_s)?;
        positive("reward.approach_gain_1_s", rw.approach_gain_1_s)?;
        positive("reward.position_scale_m", rw.position_scale_m)?;
        positive("reward.precision_radius_m", rw.precision_radius_m)?;
        positive("reward.velocity_scale_m_s", rw.velocity_scale_m_s)?;
        if !p.enabled && rw.kind != RewardKind::Navigation {
            return err(
                "reward.kind",
                "must be \"navigation\" when there is no payload".into(),
            );
        }

        let pid = &self.pid;
        for (field, gains) in [
            ("pid.horizontal", pid.horizontal),
            ("pid.vertical", pid.vertical),
            ("pid.yaw", pid.yaw),
        ] {
            for (name, v) in [("kp", gains.kp), ("ki", gains.ki), ("kd", gains.kd)] {
                non_negative(&format!("{field}.{name}"), v)?;
            }
        }
        positive("pid.max_position_error_m", pid.max_position_error_m)?;
        positive("pid.max_vertical_error_m", pid.max_vertical_error_m)?;
        positive(
            "pid.max_horizontal_accel_m_s2",
            pid.max_horizontal_accel_m_s2,
        )?;
        positive("pid.max_vertical_accel_m_s2", pid.max_vertical_accel_m_s2)?;
        non_negative("pid.integral_limit_m_s2", pid.integral_limit_m_s2)?;
        if !pid.yaw_setpoint_deg.is_finite() {
            return err("pid.yaw_setpoint_deg", "must be finite".into());
        }
        non_negative("pid.payload_ki", pid.payload_ki)?;
        non_negative(
            "pid.payload_correction_limit_m",
            pid.payload_correction_limit_m,
        )?;
        non_negative("pid.swing_damping", pid.swing_damping)?;
        positive("pid.reference_speed_m_s", pid.reference_speed_m_s)?;
        positive("pid.reference_accel_m_s2", pid.reference_accel_m_s2)?;

        let f = &self.formation;
        non_negative("formation.kp", f.kp)?;
        positive("formation.velocity_gain", f.velocity_gain)?;
        positive("formation.max_speed_m_s", f.max_speed_m_s)?;
        positive("formation.max_accel_m_s2", f.max_accel_m_s2)?;

        // The geometry must close: every cable must reach from its slot to the payload.
        if p.enabled {
            layout::hover_layout(self).map_err(|m| ("team.formation_offsets_m".to_string(), m))?;
        }

        let length = self.episode.duration_s;
        for (i, fault) in self.faults.iter().enumerate() {
            let field = |name: &str| format!("faults[{i}].{name}");
            if let Some(d) = fault.drone.filter(|d| *d >= t.drones) {
                return err(
                    &field("drone"),
                    format!("the team has drones 0..{}, got {d}", t.drones),
                );
            }
            match (fault.at_s, fault.window_s) {
                (Some(at), None) => {
                    if !(at.is_finite() && at >= 0.0 && at < length) {
                        return err(
                            &field("at_s"),
                            format!("must lie in the episode (0 ≤ at_s < {length} s), got {at}"),
                        );
                    }
                }
                (None, Some([a, b])) => {
                    if !(a.is_finite() && b.is_finite() && 0.0 <= a && a <= b && b < length) {
                        return err(&field("window_s"), format!("must be [from, to] with 0 ≤ from ≤ to < {length} s, got [{a}, {b}]"));
                    }
                }
                _ => {
                    return err(
                        &field("at_s"),
                        "give `at_s` or `window_s` (one of them)".into(),
                    )
                }
            }
            if let Some(r) = fault.rotor {
                if fault.kind != FaultKindConfig::Rotor || r >= 4 {
                    return err(
                        &field("rotor"),
                        format!(
                            "a rotor failure's rotor is 0..3, got {r} (kind {:?})",
                            fault.kind
                        ),
                    );
                }
            }
            match (fault.kind, fault.duration_s) {
                (FaultKindConfig::Sensor, Some(d)) => positive(&field("duration_s"), d)?,
                (FaultKindConfig::Sensor, None) => {
                    return err(
                        &field("duration_s"),
                        "a sensor dropout needs its duration".into(),
                    )
                }
                (_, Some(_)) => return err(&field("duration_s"), "is for sensor dropouts".into()),
                _ => {}
            }
            if matches!(fault.kind, FaultKindConfig::Cable | FaultKindConfig::Any) && !p.enabled {
                return err(&field("kind"), "there is no cable without a payload".into());
            }
        }
        Ok(())
    }
}
