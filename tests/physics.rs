//! Physical sanity of the simulation: hover equilibrium, free fall, taut and slack cables.

mod common;

use common::{calm, hover_stick, shipped};
use skyhaul::control::Stick;
use skyhaul::sim::Simulation;

#[test]
fn hovering_drone_holds_payload_one_cable_length_below() {
    let s = calm(shipped("single_payload"));
    let mut sim = Simulation::new(&s, 1).unwrap();
    let stick = [hover_stick(&s)];
    for _ in 0..60 {
        assert_eq!(sim.step_control(&stick).unwrap(), None);
    }
    let state = sim.true_state();
    let drone = state.drones[0];
    let payload = state.payload.unwrap();
    let span = sim.cable_spans_m()[0];
    assert!(
        (span - s.cable.length_m).abs() < 1e-3,
        "cable span {span} m, length {}",
        s.cable.length_m
    );
    let below = drone.position_m - payload.position_m;
    assert!(
        below.truncate().length() < 0.01,
        "payload is {:?} off the vertical",
        below.truncate()
    );
    let expected_drop =
        s.cable.length_m + s.payload.size_m[2] / 2.0 - s.cable.drone_attachment_m[2];
    assert!(
        (below.z - expected_drop).abs() < 2e-3,
        "drop {} m, expected {expected_drop} m",
        below.z
    );
    assert!(
        drone.velocity_m_s.length() < 0.01,
        "drone drifts at {:?}",
        drone.velocity_m_s
    );
    assert!(
        payload.velocity_m_s.length() < 0.01,
        "payload moves at {:?}",
        payload.velocity_m_s
    );
    assert!(sim.cables_taut()[0]);
}

#[test]
fn team_falls_freely_at_g_with_rotors_off() {
    let mut s = calm(shipped("default"));
    s.drone.drag_n_s_per_m = 0.0;
    s.payload.drag_n_s_per_m = 0.0;
    s.drone.rotor_min_thrust_n = 0.0;
    s.drone.motor_time_constant_s = 0.005;
    s.team.start_position_m = [0.0, 0.0, 6.0];
    let mut sim = Simulation::new(&s, 1).unwrap();
    let off = vec![
        Stick {
            throttle: -1.0,
            ..Stick::default()
        };
        3
    ];
    // Let the motors spin down (0.2 s = 40 time constants).
    for _ in 0..4 {
        sim.step_control(&off).unwrap();
    }
    let before = sim.true_state();
    for _ in 0..10 {
        assert_eq!(sim.step_control(&off).unwrap(), None);
    }
    let after = sim.true_state();
    let dt = 10.0 * s.world.control_dt_s;
    let g = s.world.gravity_m_s2;
    for (b, a) in before.drones.iter().zip(&after.drones) {
        let accel = (a.velocity_m_s.z - b.velocity_m_s.z) / dt;
        assert!((accel + g).abs() < 0.01 * g, "drone falls at {accel} m/s²");
    }
    let (pb, pa) = (before.payload.unwrap(), after.payload.unwrap());
    let accel = (pa.velocity_m_s.z - pb.velocity_m_s.z) / dt;
    assert!(
        (accel + g).abs() < 0.01 * g,
        "payload falls at {accel} m/s²"
    );
}

#[test]
fn cable_goes_slack_when_payload_is_tossed_up_and_taut_when_it_falls_back() {
    let s = calm(shipped("single_payload"));
    let length = s.cable.length_m;
    let mut sim = Simulation::new(&s, 1).unwrap();
    let stick = [hover_stick(&s)];
    for _ in 0..10 {
        sim.step_control(&stick).unwrap();
    }
    assert!(sim.cables_taut()[0], "hanging cable should be taut");
    // Toss the payload upward at 2.5 m/s.
    let mut state = sim.true_state();
    state.payload.as_mut().unwrap().velocity_m_s.z = 2.5;
    sim.set_state(&state);

    let mut min_span = f32::INFINITY;
    let mut max_span: f32 = 0.0;
    let mut slack_seen = false;
    let mut taut_again = false;
    for _ in 0..60 {
        sim.step_control(&stick).unwrap();
        let span = sim.cable_spans_m()[0];
        min_span = min_span.min(span);
        max_span = max_span.max(span);
        if span < length - 0.2 {
            slack_seen = true;
        }
        if slack_seen && sim.cables_taut()[0] {
            taut_again = true;
        }
    }
    assert!(slack_seen, "cable never went slack (min span {min_span} m)");
    assert!(taut_again, "cable never went taut again");
    assert!(
        max_span < length + 0.01,
        "rope over-stretched to {max_span} m"
    );
}

#[test]
fn rope_stays_within_its_length_during_a_windy_flight() {
    use skyhaul::control::team::TeamController;
    use skyhaul::control::Controller;
    let s = shipped("default");
    let mut sim = Simulation::new(&s, 5).unwrap();
    let mut controller = TeamController::new(&s);
    let goal = rapier3d::glamx::Vec3::new(3.0, -2.0, 3.0);
    let mut actions = vec![Stick::default(); 3];
    for _ in 0..300 {
        let obs = sim.observe();
        controller.act(&obs, goal, &mut actions);
        assert_eq!(sim.step_control(&actions).unwrap(), None);
        for span in sim.cable_spans_m() {
            assert!(
                span < s.cable.length_m + 0.01,
                "cable stretched to {span} m"
            );
        }
    }
}
