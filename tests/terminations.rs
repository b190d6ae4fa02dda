//! Every way an episode can end has a named reason, and none panics.

mod common;

use common::{calm, hover_stick, shipped};
use skyhaul::control::Stick;
use skyhaul::sim::{Simulation, Termination};

fn run_until_end(sim: &mut Simulation, sticks: &[Stick], steps: usize) -> Option<Termination> {
    for _ in 0..steps {
        if let Some(t) = sim.step_control(sticks).unwrap() {
            return Some(t);
        }
    }
    None
}

#[test]
fn cutting_the_rotors_crashes_into_the_ground() {
    let s = calm(shipped("single"));
    let mut sim = Simulation::new(&s, 1).unwrap();
    let off = [Stick {
        throttle: -1.0,
        ..Stick::default()
    }];
    match run_until_end(&mut sim, &off, 100) {
        Some(Termination::CrashGround {
            drone: 0,
            speed_m_s,
        }) => assert!(speed_m_s > s.world.crash_speed_m_s),
        other => panic!("expected a ground crash, got {other:?}"),
    }
}

#[test]
fn full_throttle_leaves_the_bounds() {
    let s = calm(shipped("single"));
    let mut sim = Simulation::new(&s, 1).unwrap();
    let up = [Stick {
        throttle: 1.0,
        ..Stick::default()
    }];
    assert_eq!(
        run_until_end(&mut sim, &up, 200),
        Some(Termination::OutOfBounds {
            body: "drone 0".into()
        })
    );
}

/// Drone 1 flown at 3 m/s at drone 2, `above_m` higher than it (0: head on).
fn fly_drone_1_at_drone_2(
    payload: bool,
    physics_dt_s: f32,
    above_m: f32,
) -> (Option<Termination>, f32) {
    let mut s = calm(shipped("default"));
    s.payload.enabled = payload;
    s.world.physics_dt_s = physics_dt_s;
    let mut sim = Simulation::new(&s, 1).unwrap();
    let mut state = sim.true_state();
    state.drones[1].position_m =
        state.drones[2].position_m + rapier3d::glamx::Vec3::new(0.0, 0.6, above_m);
    state.drones[1].velocity_m_s = rapier3d::glamx::Vec3::new(0.0, -3.0, 0.0);
    sim.set_state(&state);
    let hover = vec![hover_stick(&s); 3];
    let mut closest_gap_m = f32::MAX;
    for _ in 0..20 {
        let end = sim.step_control(&hover).unwrap();
        let d = sim.true_state().drones;
        let gap = d[1].position_m.distance(d[2].position_m) - 2.0 * s.drone.collision_radius_m;
        closest_gap_m = closest_gap_m.min(gap);
        if end.is_some() {
            return (end, closest_gap_m);
        }
    }
    (None, closest_gap_m)
}

#[test]
fn drones_flown_into_each_other_collide() {
    let (end, _) = fly_drone_1_at_drone_2(true, 0.005, 0.0);
    assert_eq!(end, Some(Termination::CrashCollision { a: 1, b: 2 }));
}

/// Regression: at a coarse step (10 ms) rapier's speculative contacts stop two spheres closing
/// fast at touching distance, so a check on overlap alone never saw the crash; without a payload
/// the same happened at 5 ms. A collision is an overlap or a contact impulse between two drones.
#[test]
fn drones_that_touch_collide_even_when_the_solver_keeps_them_apart() {
    for (payload, dt) in [(true, 0.005), (true, 0.01), (false, 0.005), (false, 0.01)] {
        let (end, gap) = fly_drone_1_at_drone_2(payload, dt, 0.0);
        assert_eq!(
            end,
            Some(Termination::CrashCollision { a: 1, b: 2 }),
            "payload {payload}, step {dt} s, closest gap {gap} m"
        );
    }
}

#[test]
fn drones_passing_5_mm_apart_do_not_collide() {
    for dt in [0.005, 0.01] {
        let (end, gap) = fly_drone_1_at_drone_2(false, dt, 0.505);
        assert_eq!(end, None, "step {dt} s, closest gap {gap} m");
        // It did pass within the contact solver's prediction distance (2 cm).
        assert!(gap > 0.0 && gap < 0.01, "closest gap {gap} m");
    }
}

#[test]
fn full_roll_flips_the_drone() {
    let s = calm(shipped("single"));
    let mut sim = Simulation::new(&s, 1).unwrap();
    let mut state = sim.true_state();
    state.drones[0].position_m.z = 8.0;
    state.drones[0].body_rates_rad_s.x = 20.0;
    sim.set_state(&state);
    let hover = [hover_stick(&s)];
    match run_until_end(&mut sim, &hover, 20) {
        Some(Termination::Flipped { drone: 0 }) => {}
        other => panic!("expected a flip, got {other:?}"),
    }
}

#[test]
fn nan_action_ends_the_episode_cleanly() {
    let s = calm(shipped("single"));
    let mut sim = Simulation::new(&s, 1).unwrap();
    let bad = [Stick {
        throttle: f32::NAN,
        ..Stick::default()
    }];
    let t = sim.step_control(&bad).unwrap();
    assert!(matches!(t, Some(Termination::NonFinite { .. })), "{t:?}");
    // Once ended, it stays ended and takes no more steps.
    let steps = sim.physics_steps();
    assert_eq!(sim.step_control(&[hover_stick(&s)]).unwrap(), t);
    assert_eq!(sim.physics_steps(), steps);
}

#[test]
fn nan_state_ends_the_episode_cleanly() {
    let s = calm(shipped("single_payload"));
    let mut sim = Simulation::new(&s, 1).unwrap();
    let mut state = sim.true_state();
    state.payload.as_mut().unwrap().velocity_m_s.x = f32::NAN;
    sim.set_state(&state);
    let t = run_until_end(&mut sim, &[hover_stick(&s)], 5);
    assert!(matches!(t, Some(Termination::NonFinite { .. })), "{t:?}");
}

#[test]
fn wrong_number_of_sticks_is_an_error_not_a_panic() {
    let s = calm(shipped("default"));
    let mut sim = Simulation::new(&s, 1).unwrap();
    assert!(sim.step_control(&[Stick::default()]).is_err());
}
