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

// `skyhaul validate`'s checks, one test per group, and proof that they can fail.

use skyhaul::scenario::Scenario;
use skyhaul::validate::{self, as_stated, Check};

fn assert_all_pass(checks: &[Check]) {
    assert!(!checks.is_empty());
    let failed: Vec<String> = checks
        .iter()
        .filter(|c| !c.passed)
        .map(|c| {
            format!(
                "{}: reference {} simulated {} tolerance {} {}",
                c.name, c.reference, c.simulated, c.tolerance, c.unit
            )
        })
        .collect();
    assert!(failed.is_empty(), "{failed:#?}");
}

fn failed(checks: &[Check]) -> Vec<&'static str> {
    checks
        .iter()
        .filter(|c| !c.passed)
        .map(|c| c.name)
        .collect()
}

#[test]
fn pendulum_swings_with_the_period_and_decay_of_the_laws() {
    assert_all_pass(&validate::pendulum::checks(
        &Scenario::default(),
        &as_stated,
    ));
}

#[test]
fn cables_share_the_weight_as_statics_says() {
    assert_all_pass(&validate::statics::checks(&Scenario::default(), &as_stated));
}

#[test]
fn cables_go_slack_and_taut_as_a_rope_does() {
    assert_all_pass(&validate::cable::checks(&Scenario::default(), &as_stated));
}

#[test]
fn free_fall_and_a_lost_rotor_follow_the_laws() {
    assert_all_pass(&validate::flight::checks(&Scenario::default(), &as_stated));
}

#[test]
fn wind_has_the_scenarios_statistics() {
    assert_all_pass(&validate::wind::checks(&Scenario::default(), &as_stated));
}

#[test]
fn a_swinging_payload_keeps_its_energy() {
    let checks = validate::energy::checks(&Scenario::default(), &as_stated);
    assert_all_pass(&checks);
    // The triangle's cables stay taut, so the whole drift is checked, not only a gain.
    assert!(
        checks[0].setup.contains("every cable stayed taut"),
        "{}",
        checks[0].setup
    );
}

#[test]
fn a_cable_longer_than_the_scenario_says_fails_the_pendulum_and_cable_checks() {
    let longer = |s: &mut Scenario| s.cable.length_m *= 1.1;
    let base = Scenario::default();
    let pendulum = failed(&validate::pendulum::checks(&base, &longer));
    assert!(
        pendulum.contains(&"pendulum_period_small_angle")
            && pendulum.contains(&"pendulum_period_20_deg"),
        "{pendulum:?}"
    );
    let cable = failed(&validate::cable::checks(&base, &longer));
    assert!(cable.contains(&"slack_descent_gap"), "{cable:?}");
}

#[test]
fn a_weaker_gravity_fails_free_fall_statics_and_the_pendulum() {
    let weaker = |s: &mut Scenario| s.world.gravity_m_s2 = 9.0;
    let base = Scenario::default();
    let flight = failed(&validate::flight::checks(&base, &weaker));
    assert!(
        flight.contains(&"free_fall_speed") && flight.contains(&"free_fall_drop"),
        "{flight:?}"
    );
    let statics = failed(&validate::statics::checks(&base, &weaker));
    assert!(statics.contains(&"cable_tensions_3_drones"), "{statics:?}");
    let pendulum = failed(&validate::pendulum::checks(&base, &weaker));
    assert!(
        pendulum.contains(&"pendulum_period_small_angle"),
        "{pendulum:?}"
    );
}

#[test]
fn a_wrong_drag_torque_or_gust_fails_its_check() {
    let base = Scenario::default();
    let draggy = |s: &mut Scenario| s.payload.drag_n_s_per_m *= 1.3;
    assert!(failed(&validate::pendulum::checks(&base, &draggy)).contains(&"pendulum_decay_drag"));
    let long_arms = |s: &mut Scenario| s.drone.arm_length_m *= 1.1;
    assert!(failed(&validate::flight::checks(&base, &long_arms))
        .contains(&"rotor_out_angular_acceleration"));
    let gusty = |s: &mut Scenario| s.wind.gust_std_m_s *= 1.1;
    assert!(failed(&validate::wind::checks(&base, &gusty)).contains(&"wind_gust_std"));
    let windy = |s: &mut Scenario| s.wind.mean_m_s[0] *= 1.2;
    let checks = failed(&validate::wind::checks(&base, &windy));
    assert!(
        checks.contains(&"wind_mean") && checks.contains(&"wind_drag_deflection"),
        "{checks:?}"
    );
    let slow = |s: &mut Scenario| s.wind.correlation_time_s *= 1.2;
    assert!(failed(&validate::wind::checks(&base, &slow)).contains(&"wind_correlation_time"));
}
