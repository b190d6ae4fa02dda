//! A stand-in for an operator at the keyboard: it flies the team in teleop the way a person
//! does with the dashboard's keys — climbs, dashes toward points of the goal box with real tilt,
//! braking against the motion, yaw turns, stops and hovers — and notes every key change as an
//! input script. `assets/operator_flight.toml` is its flight of the default scenario
//! (`SKYHAUL_UPDATE_ASSETS=1 cargo test --test flights the_operator_flight_asset` writes it;
//! `tests/flights.rs` keeps the two equal), so the whole learn-from-the-keyboard flow runs and
//! is tested without a person.
//!
//! Keys behave as in a terminal that reports releases: a pressed key gives its axis the
//! dashboard's deflection (`AXIS_DEFLECTION` of the keyboard: roll/pitch 0.35, yaw 0.6, climb
//! 0.7), a released one gives 0. The pilot decides every other control step (a person's
//! reaction time), from what the controllers observe (sensor noise included), never from the
//! true state.

use super::script::{InputScript, ScriptEntry};
use super::teleop::TeleopController;
use super::{Controller, OperatorInput, Stick};
use crate::scenario::Scenario;
use crate::sim::rng::uniform;
use crate::sim::state::TeamState;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::glamx::Vec3;

/// The flight in `assets/operator_flight.toml`: episodes of the default scenario …
pub const OPERATOR_FLIGHT_EPISODES: u64 = 6;
/// … of this length (2 simulated minutes in all), s …
pub const OPERATOR_FLIGHT_EPISODE_S: f32 = 20.0;
/// … from this base seed (episode `k` flies seed `1 + k`; the pilot draws from it too).
pub const OPERATOR_FLIGHT_SEED: u64 = 1;

/// The comment on top of `assets/operator_flight.toml`.
pub const OPERATOR_FLIGHT_COMMENT: &str = "\
A stand-in for an operator at the keyboard: the keyboard pilot's teleop flight of the default
scenario (src/control/pilot.rs), 6 episodes of 20 s from seed 1 — climbs, dashes across the
goal box with the keys' tilt, braking, yaw turns, stops and hovers. Written by
`SKYHAUL_UPDATE_ASSETS=1 cargo test --test flights the_operator_flight_asset`.
Fly it (the same flight, bit for bit):
  skyhaul fly --controller teleop --script assets/operator_flight.toml --episodes 6 \\
    --duration 20 --seed 1 --record operator.mcap
  skyhaul learn --from-recording operator.mcap --initial-s 0 ...";

/// What one key press gives each axis (roll, pitch, yaw rate, climb), as on the dashboard.
pub const KEY_DEFLECTION: [f64; 4] = [0.35, 0.35, 0.6, 0.7];

/// The pilot's top speed toward a point, m/s.
const APPROACH_M_S: f32 = 1.0;

/// What the pilot is doing.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Leg {
    /// Climb to this leader height first, m.
    TakeOff { z_m: f32 },
    /// Fly the leader to this point and stop there, m; give up at step `until`.
    Goto { target_m: Vec3, until: u64 },
    /// Hold a yaw key (±1) until step `until`.
    Turn { dir: f64, until: u64 },
    /// Hover (the space bar) until step `until`.
    Hover { until: u64 },
}

/// The keyboard pilot: a teleop controller whose axes it sets itself.
pub struct KeyboardPilot {
    teleop: TeleopController,
    leader: usize,
    /// Leader positions the pilot aims for: the goal box, raised by the leader's height above
    /// the payload.
    lo_m: Vec3,
    hi_m: Vec3,
    rng: ChaCha8Rng,
    seed: u64,
    leg: Leg,
    keys: [f64; 4],
    episode: u64,
    step: u64,
    started: bool,
    script: InputScript,
}

impl KeyboardPilot {
    /// A pilot for a scenario's team; `seed` draws its manoeuvres.
    pub fn new(s: &Scenario, seed: u64) -> KeyboardPilot {
        let lo = s.goal.box_min_m.unwrap_or(s.world.bounds_min_m);
        let hi = s.goal.box_max_m.unwrap_or(s.world.bounds_max_m);
        // The leader flies about a cable length above the payload.
        let above = s.cable.length_m;
        KeyboardPilot {
            teleop: TeleopController::new(s),
            leader: s.team.leader,
            lo_m: Vec3::new(0.9 * lo[0], 0.9 * lo[1], lo[2] + above),
            hi_m: Vec3::new(0.9 * hi[0], 0.9 * hi[1], hi[2] + above),
            rng: ChaCha8Rng::seed_from_u64(seed),
            seed,
            leg: Leg::Hover { until: 0 },
            keys: [0.0; 4],
            episode: 0,
            step: 0,
            started: false,
            script: InputScript::default(),
        }
    }

    /// The inputs given so far, as a script (`episode` and `step` of each).
    pub fn script(&self) -> &InputScript {
        &self.script
    }

    fn note(&mut self, input: OperatorInput) {
        self.teleop.on_input(&input);
        self.script.input.push(ScriptEntry {
            episode: Some(self.episode),
            step: self.step,
            input,
        });
    }

    fn next_leg(&mut self, z_m: f32) -> Leg {
        let step = self.step;
        let draw = self.rng.random::<f32>();
        if draw < 0.15 {
            Leg::Turn {
                dir: if self.rng.random::<bool>() { 1.0 } else { -1.0 },
                until: step + self.rng.random_range(10..30),
            }
        } else if draw < 0.3 {
            Leg::Hover {
                until: step + self.rng.random_range(10..30),
            }
        } else {
            let target = [0, 1, 2].map(|k| uniform(&mut self.rng, self.lo_m[k], self.hi_m[k]));
            // Mostly level legs, a climb or descent every third one.
            let z = if self.rng.random::<f32>() < 0.33 {
                target[2]
            } else {
                z_m
            };
            Leg::Goto {
                target_m: Vec3::new(target[0], target[1], z),
                until: step + 200,
            }
        }
    }

    /// The keys the pilot holds for the observed leader, and whether the leg is over.
    fn decide(&mut self, state: &TeamState) -> ([f64; 4], bool) {
        let d = &state.drones[self.leader];
        let (p, v, yaw) = (d.position_m, d.velocity_m_s, d.attitude_rad.z);
        // A key goes down past `on` and comes up below `off` (a person does not flicker).
        let key = |held: f64, error: f32, on: f32, off: f32| -> f64 {
            if error > on || (held > 0.0 && error > off) {
                1.0
            } else if error < -on || (held < 0.0 && error < -off) {
                -1.0
            } else {
                0.0
            }
        };
        let sign = |x: f64| x.signum() * f64::from(x != 0.0);
        let held = self.keys.map(sign);
        match self.leg {
            Leg::TakeOff { z_m } => {
                let climb = key(held[3], z_m - p.z, 0.15, 0.05);
                ([0.0, 0.0, 0.0, climb.max(0.0)], climb <= 0.0)
            }
            Leg::Goto { target_m, until } => {
                let to = target_m - p;
                let horizontal = Vec3::new(to.x, to.y, 0.0);
                // Approach at up to `APPROACH_M_S`, slowing down near the point. Moving away
                // from it, stop first: reversing at full tilt drives the leader into a follower
                // that still flies the old way (the formation lags the leader by a few tenths of
                // a second).
                let moving = Vec3::new(v.x, v.y, 0.0);
                let mut wanted = 0.6 * horizontal;
                if wanted.length() > APPROACH_M_S {
                    wanted = wanted.normalize() * APPROACH_M_S;
                }
                if wanted.dot(moving) < 0.0 && moving.length() > 0.3 {
                    wanted = Vec3::ZERO;
                }
                let dv = wanted - moving;
                let (s, c) = (yaw.sin(), yaw.cos());
                let forward = c * dv.x + s * dv.y;
                let left = -s * dv.x + c * dv.y;
                let pitch = key(held[1], forward, 0.5, 0.2);
                let roll = key(held[0], -left, 0.5, 0.2);
                let climb = key(held[3], to.z, 0.3, 0.1);
                let arrived = horizontal.length() < 0.6 && v.length() < 0.5 && to.z.abs() < 0.3;
                ([roll, pitch, 0.0, climb], arrived || self.step >= until)
            }
            Leg::Turn { dir, until } => ([0.0, 0.0, dir, 0.0], self.step >= until),
            Leg::Hover { until } => ([0.0; 4], self.step >= until),
        }
    }
}

impl Controller for KeyboardPilot {
    fn name(&self) -> &'static str {
        "teleop"
    }

    fn reset(&mut self) {
        if self.started {
            self.episode += 1;
        }
        self.started = true;
        self.teleop.reset();
        self.rng = ChaCha8Rng::seed_from_u64(self.seed.wrapping_add(self.episode));
        self.step = 0;
        self.keys = [0.0; 4];
        self.leg = Leg::Hover { until: 0 };
    }

    fn act(&mut self, state: &TeamState, goal_m: Vec3, actions: &mut [Stick]) {
        if self.step == 0 {
            let z = state.drones[self.leader].position_m.z;
            self.leg = Leg::TakeOff {
                z_m: z + self.rng.random_range(0.5..1.5),
            };
        }
        // A person looks and presses keys every other control step.
        if self.step.is_multiple_of(2) {
            let (mut keys, done) = self.decide(state);
            if done {
                let z = match self.leg {
                    Leg::TakeOff { z_m } => z_m,
                    Leg::Goto { target_m, .. } => target_m.z,
                    _ => state.drones[self.leader].position_m.z,
                };
                self.leg = self.next_leg(z);
                if let Leg::Hover { .. } = self.leg {
                    keys = [0.0; 4];
                    self.keys = keys;
                    self.note(OperatorInput::Hover);
                } else {
                    keys = self.decide(state).0;
                }
            }
            let axes = [0, 1, 2, 3].map(|i| keys[i] * KEY_DEFLECTION[i]);
            if axes != self.keys {
                self.keys = axes;
                self.note(OperatorInput::Sticks {
                    roll: axes[0],
                    pitch: axes[1],
                    yaw_rate: axes[2],
                    climb: axes[3],
                });
            }
        }
        self.teleop.act(state, goal_m, actions);
        self.step += 1;
    }

    fn diagnostics(&self) -> serde_json::Value {
        self.teleop.diagnostics()
    }
}
