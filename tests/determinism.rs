//! The same seed gives bit-identical flights; different seeds give different wind.

mod common;

use common::shipped;
use skyhaul::control::team::TeamController;
use skyhaul::episode::run_episode;
use skyhaul::scenario::Scenario;
use skyhaul::sim::Simulation;

/// Every state, observation and action value of an episode, as bits.
fn flight_bits(s: &Scenario, seed: u64) -> Vec<u32> {
    let mut controller = TeamController::new(s);
    let mut bits = Vec::new();
    run_episode(s, &mut controller, 0, seed, &mut |r| {
        bits.extend(r.state.to_vector().iter().map(|x| x.to_bits()));
        bits.extend(r.observation.to_vector().iter().map(|x| x.to_bits()));
        bits.extend(
            r.actions
                .iter()
                .flat_map(|a| a.to_array())
                .map(|x| x.to_bits()),
        );
        bits.push(r.reward.to_bits());
    })
    .unwrap();
    bits
}

#[test]
fn same_seed_gives_bit_identical_states() {
    let mut s = shipped("default");
    s.episode.duration_s = 10.0;
    s.randomization.enabled = true;
    let a = flight_bits(&s, 42);
    let b = flight_bits(&s, 42);
    assert_eq!(a.len(), b.len());
    if let Some(i) = a.iter().zip(&b).position(|(x, y)| x != y) {
        panic!("runs differ at value {i}: {:#x} vs {:#x}", a[i], b[i]);
    }
}

#[test]
fn different_seeds_give_different_wind_and_flights() {
    let s = shipped("default");
    let mut one = Simulation::new(&s, 1).unwrap();
    let mut two = Simulation::new(&s, 2).unwrap();
    assert_ne!(one.wind_m_s(), two.wind_m_s());
    let hover = vec![common::hover_stick(&s); 3];
    let mut differ = 0;
    for _ in 0..20 {
        one.step_control(&hover).unwrap();
        two.step_control(&hover).unwrap();
        if one.wind_m_s() != two.wind_m_s() {
            differ += 1;
        }
    }
    assert_eq!(differ, 20, "wind should differ at every step");
    let mut short = s.clone();
    short.episode.duration_s = 3.0;
    assert_ne!(flight_bits(&short, 1), flight_bits(&short, 2));
}

#[test]
fn wind_off_and_noise_off_make_seeds_irrelevant_to_physics() {
    let mut s = common::calm(shipped("default"));
    s.goal.waypoints_m = vec![[2.0, 1.0, 3.0]];
    s.goal.box_min_m = None;
    s.goal.box_max_m = None;
    s.episode.duration_s = 3.0;
    assert_eq!(flight_bits(&s, 1), flight_bits(&s, 99));
}
