//! How far a model's open-loop predictions drift from flown data over a planning horizon: from
//! every `stride`-th row of a dataset whose next `horizon` rows are one unbroken flight, each
//! member rolls its mean prediction forward under the recorded joint actions (as a TS∞ particle
//! without the predicted spread), and the payload's position and velocity and the pendulum angle
//! (from the drones' centroid, `reward::pendulum_of`) are compared with the flown states at each
//! step. One-step validation losses say nothing of the 1–2 s a swing planner looks ahead; this
//! does, next to a constant-velocity guess of the payload as a yardstick.

use super::dataset::{is_angle, push_model_input, Dataset};
use super::model::Ensemble;
use crate::control::pid::wrap_angle;
use crate::nn::kernel::{self, Buffers, KernelPath, PackedMember};
use crate::sim::state::{TeamState, DRONE_STATE_DIM};
use serde::Serialize;

/// The errors at one step of the horizon, over every window and member.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HorizonError {
    /// Control steps ahead.
    pub steps: usize,
    /// The same in seconds.
    pub seconds: f64,
    /// Windows (start rows) measured.
    pub windows: usize,
    /// RMS distance of the predicted payload from the flown one, m (members and windows).
    pub payload_position_rmse_m: f64,
    /// RMS of the payload's velocity error, m/s.
    pub payload_velocity_rmse_m_s: f64,
    /// RMS of the pendulum angle's error, degrees.
    pub pendulum_angle_rmse_deg: f64,
    /// RMS distance of the members' payloads from their mean, m: how much the ensemble
    /// disagrees (what PETS reads as the model's uncertainty).
    pub member_spread_m: f64,
    /// The payload extrapolated at its starting velocity, RMS error, m: the yardstick.
    pub constant_velocity_rmse_m: f64,
}

/// Whether row `r + 1` continues row `r` (its state is row `r`'s state plus its delta).
fn continues(data: &Dataset, r: usize) -> bool {
    let s = data.header.state_dim;
    let (now, next, delta) = (
        &data.states[r * s..(r + 1) * s],
        &data.states[(r + 1) * s..(r + 2) * s],
        &data.deltas[r * s..(r + 1) * s],
    );
    (0..s).all(|i| {
        let mut gap = now[i] + delta[i] - next[i];
        if is_angle(i, data.header.drones) {
            gap = wrap_angle(gap);
        }
        gap.abs() <= 1e-4 * (1.0 + next[i].abs())
    })
}

/// The start rows of every unbroken window of `horizon` steps, every `stride`-th row.
pub fn windows(data: &Dataset, horizon: usize, stride: usize) -> Vec<usize> {
    let rows = data.len();
    // run[r]: how many rows follow r unbroken.
    let mut run = vec![0usize; rows];
    for r in (0..rows.saturating_sub(1)).rev() {
        if continues(data, r) {
            run[r] = run[r + 1] + 1;
        }
    }
    (0..rows)
        .step_by(stride.max(1))
        .filter(|&r| run[r] >= horizon)
        .collect()
}

/// The payload's position, velocity and pendulum angle (rad) of a state vector.
fn payload_view(state: &[f32], drones: usize) -> ([f32; 3], [f32; 3], f32) {
    let team = TeamState::from_vector(state, drones, true).expect("a payload state");
    let b = DRONE_STATE_DIM * drones;
    let angle = crate::reward::pendulum_of(&team).map_or(0.0, |(a, _)| a);
    (
        [state[b], state[b + 1], state[b + 2]],
        [state[b + 3], state[b + 4], state[b + 5]],
        angle,
    )
}

fn dist2(a: [f32; 3], b: [f32; 3]) -> f64 {
    (0..3).map(|k| ((a[k] - b[k]) as f64).powi(2)).sum()
}

/// The open-loop error of `model` on `data` at each step 1..=`horizon` (a model and data of a
/// team with a payload; `dt_s` is the control period).
pub fn open_loop_error(
    model: &Ensemble,
    data: &Dataset,
    horizon: usize,
    stride: usize,
    dt_s: f64,
) -> super::Result<Vec<HorizonError>> {
    let h = &data.header;
    super::ensure!(
        h.payload && model.payload,
        "the open-loop error is measured on the payload: this model or data has none"
    );
    super::ensure!(
        h.state_dim == model.state_dim && h.action_dim == model.action_dim,
        "the data ({} state + {} action values) does not fit the model ({} + {})",
        h.state_dim,
        h.action_dim,
        model.state_dim,
        model.action_dim
    );
    super::ensure!(horizon >= 1, "the horizon must be at least one step");
    let starts = windows(data, horizon, stride);
    super::ensure!(
        !starts.is_empty(),
        "no unbroken flight of {horizon} steps in the data ({} rows)",
        data.len()
    );
    let (s, a, drones) = (h.state_dim, h.action_dim, h.drones);
    let n = starts.len();
    let path = KernelPath::widest();
    let members: Vec<PackedMember> = model.members.iter().map(PackedMember::pack).collect();
    // states[m][w]: member m's imagined state of window w.
    let mut states: Vec<Vec<f32>> = vec![
        starts
            .iter()
            .flat_map(|&r| data.states[r * s..(r + 1) * s].to_vec())
            .collect();
        members.len()
    ];
    // The flown payload where each window starts: the constant-velocity guess starts there.
    let start_views: Vec<_> = starts
        .iter()
        .map(|&r| payload_view(&data.states[r * s..(r + 1) * s], drones))
        .collect();
    let norms = [&model.state_norm, &model.action_norm];
    let (mut x, mut features) = (Vec::with_capacity(n * (s + a)), Vec::with_capacity(s));
    let mut buffers = Buffers::default();
    let mut out = Vec::with_capacity(horizon);
    for k in 1..=horizon {
        for (member, imagined) in members.iter().zip(states.iter_mut()) {
            x.clear();
            for (w, &r) in starts.iter().enumerate() {
                let state = &imagined[w * s..(w + 1) * s];
                let action = &data.actions[(r + k - 1) * a..(r + k) * a];
                push_model_input(h.layout(), state, action, norms, &mut features, &mut x);
            }
            let y = kernel::forward(path, member, &x, s + a, n, &mut buffers);
            let stride_out = member.output_stride();
            for w in 0..n {
                for i in 0..s {
                    let delta = model.delta_norm.invert(i, y[w * stride_out + i]);
                    let v = &mut imagined[w * s + i];
                    *v += delta;
                    if is_angle(i, drones) {
                        *v = wrap_angle(*v);
                    }
                }
            }
        }
        let (mut pos, mut vel, mut ang, mut spread, mut cv) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for (w, &r) in starts.iter().enumerate() {
            let (true_p, true_v, true_a) = payload_view(&data.states[(r + k) * s..][..s], drones);
            let (p0, v0, _) = start_views[w];
            let guess = [0, 1, 2].map(|j| p0[j] + v0[j] * (k as f64 * dt_s) as f32);
            cv += dist2(guess, true_p);
            let views: Vec<_> = states
                .iter()
                .map(|m| payload_view(&m[w * s..(w + 1) * s], drones))
                .collect();
            let mean_p =
                [0, 1, 2].map(|j| views.iter().map(|v| v.0[j]).sum::<f32>() / views.len() as f32);
            for (p, v, angle) in &views {
                pos += dist2(*p, true_p);
                vel += dist2(*v, true_v);
                ang += ((angle - true_a) as f64).to_degrees().powi(2);
                spread += dist2(*p, mean_p);
            }
        }
        let samples = (n * members.len()) as f64;
        out.push(HorizonError {
            steps: k,
            seconds: k as f64 * dt_s,
            windows: n,
            payload_position_rmse_m: (pos / samples).sqrt(),
            payload_velocity_rmse_m_s: (vel / samples).sqrt(),
            pendulum_angle_rmse_deg: (ang / samples).sqrt(),
            member_spread_m: (spread / samples).sqrt(),
            constant_velocity_rmse_m: (cv / n as f64).sqrt(),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pets::dataset::{DatasetHeader, DATASET_FORMAT};
    use crate::sim::state::state_dim;

    const DT: f64 = 0.05;

    /// Three drones and the payload moving at 0.5 m/s along x, the payload hanging straight
    /// below their centroid (pendulum angle 0); 40 rows in two flights of 20 (the second starts
    /// 1 m further on, so row 19 does not continue into row 20).
    fn gliding_team() -> Dataset {
        let (drones, s, a) = (3, state_dim(3, true), 12);
        let mut start = vec![0.0f32; s];
        let corners = [[1.0, 0.0], [-0.5, 0.866], [-0.5, -0.866]];
        for (d, c) in corners.iter().enumerate() {
            let b = DRONE_STATE_DIM * d;
            start[b..b + 3].copy_from_slice(&[c[0], c[1], 3.0]);
        }
        let p = DRONE_STATE_DIM * drones;
        start[p + 2] = 1.5;
        let mut delta = vec![0.0f32; s];
        for body in 0..=drones {
            let b = DRONE_STATE_DIM * body;
            start[b + 3] = 0.5;
            delta[b] = 0.5 * DT as f32;
        }
        let (mut states, mut deltas) = (Vec::new(), Vec::new());
        for row in 0..40 {
            let (flight, t) = (row / 20, row % 20);
            let mut state = start.clone();
            for body in 0..=drones {
                state[DRONE_STATE_DIM * body] += flight as f32 + t as f32 * delta[0];
            }
            states.extend(state);
            deltas.extend(&delta);
        }
        Dataset {
            header: DatasetHeader {
                format: DATASET_FORMAT.into(),
                scenario: "test".into(),
                scenario_hash: 0,
                drones,
                payload: true,
                leader: 0,
                state_dim: s,
                action_dim: a,
                rows: 40,
                sim_time_s: 40.0 * DT,
            },
            states,
            actions: vec![0.1; 40 * a],
            deltas,
        }
    }

    #[test]
    fn windows_never_cross_a_break_in_the_flight() {
        let data = gliding_team();
        let w = windows(&data, 10, 1);
        assert_eq!(w, (0..10).chain(20..30).collect::<Vec<_>>());
        assert_eq!(windows(&data, 10, 4), vec![0, 4, 8, 20, 24, 28]);
        assert!(windows(&data, 20, 1).is_empty());
    }

    #[test]
    fn a_model_that_knows_the_motion_has_no_error() {
        let data = gliding_team();
        let s = data.header.state_dim;
        let model = Ensemble::constant(&data.deltas[..s]);
        for e in open_loop_error(&model, &data, 8, 1, DT).unwrap() {
            assert_eq!(e.windows, 24);
            assert!(e.payload_position_rmse_m < 1e-5, "{e:?}");
            assert!(e.payload_velocity_rmse_m_s < 1e-6, "{e:?}");
            assert!(e.pendulum_angle_rmse_deg < 1e-3, "{e:?}");
            assert!(e.member_spread_m < 1e-6, "{e:?}");
            assert!(e.constant_velocity_rmse_m < 1e-5, "{e:?}");
        }
    }

    #[test]
    fn a_frozen_model_falls_behind_at_the_flights_speed() {
        let data = gliding_team();
        let s = data.header.state_dim;
        let model = Ensemble::constant(&vec![0.0; s]);
        let errors = open_loop_error(&model, &data, 8, 2, DT).unwrap();
        assert_eq!(errors.len(), 8);
        for e in &errors {
            // The payload stays where it was while the flight moves on at 0.5 m/s.
            let behind = 0.5 * e.seconds;
            assert!((e.payload_position_rmse_m - behind).abs() < 1e-5, "{e:?}");
            assert!((e.seconds - e.steps as f64 * DT).abs() < 1e-12);
            assert!(e.payload_velocity_rmse_m_s < 1e-6, "{e:?}");
            assert!(e.pendulum_angle_rmse_deg < 1e-3, "{e:?}");
        }
    }

    #[test]
    fn data_without_a_long_enough_flight_is_refused() {
        let data = gliding_team();
        let model = Ensemble::constant(&vec![0.0; data.header.state_dim]);
        let err = open_loop_error(&model, &data, 25, 1, DT).unwrap_err();
        assert!(
            err.to_string().contains("no unbroken flight of 25 steps"),
            "{err}"
        );
    }
}
