//! The team controller: the leader flies PID toward the point above the goal from which the
//! payload hangs at the goal; the followers hold formation around the leader. A slow integral on
//! the payload's own error moves the leader's target, so that steady wind drag on the payload
//! does not leave it off the goal.

use super::formation::FormationLaw;
use super::pid::{PositionPid, Reference};
use super::stick::{Stick, StickMapper};
use super::Controller;
use crate::scenario::layout::{hover_layout, static_cable_tensions_n};
use crate::scenario::Scenario;
use crate::sim::state::TeamState;
use rapier3d::glamx::Vec3;

/// Leader PID to the waypoint plus followers in formation (thesis §3.4–3.5).
#[derive(Debug, Clone)]
pub struct TeamController {
    leader: usize,
    /// Drones still flying (a drone that cannot fly gets its motors off).
    flying: Vec<bool>,
    leader_pid: PositionPid,
    followers: Vec<Option<FormationLaw>>,
    leader_from_payload_m: Vec3,
    has_payload: bool,
    payload_ki: f32,
    payload_correction_limit_m: f32,
    payload_correction_m: Vec3,
    swing_damping: f32,
    reference: Option<Reference>,
    reference_speed_m_s: f32,
    reference_accel_m_s2: f32,
    dt_s: f32,
}

/// The map from acceleration to stick of each drone in a scenario (nominal masses).
pub fn stick_mappers(s: &Scenario) -> Vec<StickMapper> {
    let mapper = StickMapper {
        carried_mass_kg: s.drone.mass_kg + s.equal_payload_share_kg(),
        gravity_m_s2: s.world.gravity_m_s2,
        max_tilt_rad: s.drone.max_tilt_deg.to_radians(),
        max_thrust_n: s.drone.max_total_thrust_n(),
    };
    vec![mapper; s.team.drones]
}

/// The formation law of each drone (None for the leader).
pub fn formation_laws(s: &Scenario) -> Vec<Option<FormationLaw>> {
    let mappers = stick_mappers(s);
    s.formation_offsets()
        .iter()
        .enumerate()
        .map(|(i, o)| {
            (i != s.team.leader)
                .then(|| FormationLaw::new(&s.formation, &s.pid, Vec3::from_array(*o), mappers[i]))
        })
        .collect()
}

impl TeamController {
    /// The team controller of a scenario.
    pub fn new(s: &Scenario) -> TeamController {
        let mappers = stick_mappers(s);
        let layout = hover_layout(s).expect("a validated scenario has a hover layout");
        TeamController {
            leader: s.team.leader,
            flying: vec![true; s.team.drones],
            leader_pid: PositionPid::new(&s.pid, mappers[s.team.leader]),
            followers: formation_laws(s),
            leader_from_payload_m: layout.leader_from_payload_m,
            has_payload: s.payload.enabled,
            payload_ki: s.pid.payload_ki,
            payload_correction_limit_m: s.pid.payload_correction_limit_m,
            payload_correction_m: Vec3::ZERO,
            swing_damping: s.pid.swing_damping,
            reference: None,
            reference_speed_m_s: s.pid.reference_speed_m_s,
            reference_accel_m_s2: s.pid.reference_accel_m_s2,
            dt_s: s.world.control_dt_s,
        }
    }

    /// Where the leader is being sent now, for a goal of the carried point.
    pub fn leader_target_m(&self, goal_m: Vec3) -> Vec3 {
        if self.has_payload {
            goal_m + self.leader_from_payload_m + self.payload_correction_m
        } else {
            goal_m
        }
    }
}

/// The leader's PID law as it stands after a step, with its integrators held: what a planner
/// applies to imagined states to search corrections on top of the team's own feedback
/// (`PlannerConfig::residual`).
#[derive(Debug, Clone)]
pub struct LeaderLaw {
    /// Gains and limits.
    pub pid: crate::scenario::PidConfig,
    /// The forward, lateral and vertical loops' integral terms, held, m/s².
    pub integral_terms_m_s2: [f32; 3],
    /// The leader's acceleration per m/s of payload velocity relative to it, 1/s.
    pub swing_damping: f32,
    /// The leader's map from acceleration to stick.
    pub mapper: StickMapper,
    /// The leader's reference after this step.
    pub reference: Reference,
    /// Where the reference goes, m.
    pub target_m: Vec3,
    /// The reference's limits and step.
    pub reference_speed_m_s: f32,
    pub reference_accel_m_s2: f32,
    pub dt_s: f32,
}

impl LeaderLaw {
    /// The accelerations, m/s², by which the law's own reference would move over the next
    /// `steps` control steps from where it is (each step's change of velocity over the step):
    /// the PID's reference profile, for a planner that plans references.
    pub fn reference_accelerations(&self, steps: usize) -> Vec<Vec3> {
        let mut r = self.reference;
        (0..steps)
            .map(|_| {
                let v = r.velocity_m_s;
                r.advance(
                    self.target_m,
                    self.reference_speed_m_s,
                    self.reference_accel_m_s2,
                    self.dt_s,
                );
                (r.velocity_m_s - v) / self.dt_s
            })
            .collect()
    }

    /// The reference at each of the next `steps` control steps, the present one first.
    pub fn references(&self, steps: usize) -> Vec<Reference> {
        let mut r = self.reference;
        (0..steps)
            .map(|t| {
                if t > 0 {
                    r.advance(
                        self.target_m,
                        self.reference_speed_m_s,
                        self.reference_accel_m_s2,
                        self.dt_s,
                    );
                }
                r
            })
            .collect()
    }
}

impl TeamController {
    /// The leader's reference now (`None` before the first [`Controller::act`]).
    pub fn reference(&self) -> Option<Reference> {
        self.reference
    }

    /// The leader's law after the last [`Controller::act`] (`None` before the first).
    pub fn leader_law(&self, goal_m: Vec3) -> Option<LeaderLaw> {
        self.reference.map(|r| self.leader_law_at(goal_m, r))
    }

    /// The leader's law as it stands, with `reference` as its reference.
    pub fn leader_law_at(&self, goal_m: Vec3, reference: Reference) -> LeaderLaw {
        LeaderLaw {
            pid: self.leader_pid.config().clone(),
            integral_terms_m_s2: self.leader_pid.integral_terms(),
            swing_damping: if self.has_payload {
                self.swing_damping
            } else {
                0.0
            },
            mapper: *self.leader_pid.mapper(),
            reference,
            target_m: self.leader_target_m(goal_m),
            reference_speed_m_s: self.reference_speed_m_s,
            reference_accel_m_s2: self.reference_accel_m_s2,
            dt_s: self.dt_s,
        }
    }
}

impl Controller for TeamController {
    fn name(&self) -> &'static str {
        "pid"
    }

    fn reset(&mut self) {
        self.leader_pid.reset();
        self.payload_correction_m = Vec3::ZERO;
        self.reference = None;
    }

    fn diagnostics(&self) -> serde_json::Value {
        serde_json::json!({
            "payload_correction_m": self.payload_correction_m.to_array(),
            "reference_m": self.reference.map(|r| r.position_m.to_array()),
            "reference_velocity_m_s": self.reference.map(|r| r.velocity_m_s.to_array()),
        })
    }

    fn act(&mut self, state: &TeamState, goal_m: Vec3, actions: &mut [Stick]) {
        self.act_with(state, goal_m, None, actions);
    }
}

impl TeamController {
    /// [`Controller::act`], with the leader tracking `planned` — a reference (position and
    /// velocity after this step) and its acceleration, added as feed-forward — instead of
    /// advancing its own; the planned reference becomes the controller's, so the PID carries
    /// on from it. The followers, the payload loop and the swing damping are as in `act`.
    pub fn act_with(
        &mut self,
        state: &TeamState,
        goal_m: Vec3,
        planned: Option<(Reference, Vec3)>,
        actions: &mut [Stick],
    ) {
        if let Some(p) = &state.payload {
            let error = goal_m - p.position_m;
            // Integrate only near the goal: in transit the error is the route, not a bias.
            if error.length() < 1.5 {
                self.payload_correction_m = (self.payload_correction_m
                    + error * self.payload_ki * self.dt_s)
                    .clamp_length_max(self.payload_correction_limit_m);
            }
        }
        let leader = state.drones[self.leader];
        let target = self.leader_target_m(goal_m);
        let (reference, feed_forward) = match planned {
            Some((r, a)) => {
                self.reference = Some(r);
                (r, a)
            }
            None => {
                // The leader follows a smooth reference from where it is to the target.
                let reference = self
                    .reference
                    .get_or_insert(Reference::at(leader.position_m));
                reference.advance(
                    target,
                    self.reference_speed_m_s,
                    self.reference_accel_m_s2,
                    self.dt_s,
                );
                (*reference, Vec3::ZERO)
            }
        };
        // Swing damping: move with the payload's motion relative to the leader, which damps the
        // pendulum (its angular rate is that relative velocity over the cable length).
        let damping = match &state.payload {
            Some(p) => ((p.velocity_m_s - leader.velocity_m_s) * self.swing_damping)
                .truncate()
                .extend(0.0),
            None => Vec3::ZERO,
        };
        // (Adding a zero feed-forward leaves the damping's bits as they were.)
        let damping = if planned.is_some() {
            damping + feed_forward
        } else {
            damping
        };
        for (i, action) in actions.iter_mut().enumerate() {
            if !self.flying[i] {
                *action = Stick {
                    throttle: -1.0,
                    ..Stick::default()
                };
                continue;
            }
            *action = match &self.followers[i] {
                None => self.leader_pid.stick_tracking(
                    &leader,
                    reference.position_m,
                    reference.velocity_m_s,
                    damping,
                    self.dt_s,
                ),
                Some(law) => law.stick(&state.drones[i], &leader),
            };
        }
    }
}

/// Each carrier's share of the payload's weight, kg: the vertical part of its cable's static
/// tension ([`static_cable_tensions_n`]) over g. Computed for any set of carriers (the whole
/// team, or N − 1 after a failure): three corners of a square share as the lever rule says (the
/// corner opposite the lost one carries nothing). Negative tensions (a cable cannot push) are
/// left out.
pub fn payload_shares_kg(s: &Scenario, carrying: &[bool]) -> Vec<f32> {
    let n = s.team.drones;
    let mut shares = vec![0.0; n];
    let Some(statics) = static_cable_tensions_n(s, carrying) else {
        return shares;
    };
    let g = s.world.gravity_m_s2 as f64;
    let mut total = 0.0;
    for i in (0..n).filter(|i| carrying[*i]) {
        let share = (statics.tensions_n[i].max(0.0) * statics.directions[i].z as f64 / g).max(0.0);
        shares[i] = share as f32;
        total += share;
    }
    // The vertical balance holds exactly: scale what rounding and left-out pushes lost.
    if total > 0.0 {
        let scale = s.payload.mass_kg as f64 / total;
        for x in &mut shares {
            *x = (*x as f64 * scale) as f32;
        }
    }
    shares
}

impl TeamController {
    /// Re-forms the team after failures: `flying[i]` says whether drone i still flies and
    /// `carrying[i]` whether it still holds the payload. The payload's weight is shared anew
    /// among the carriers ([`payload_shares_kg`]), the leader role moves to a flying carrier if
    /// the leader failed, the followers keep their slots relative to the (new) leader, and the
    /// leader's reference starts again from where it is. Returns the new team.
    pub fn reform(
        &mut self,
        s: &Scenario,
        flying: &[bool],
        carrying: &[bool],
    ) -> super::TeamDecision {
        let n = s.team.drones;
        let carrying: Vec<bool> = (0..n).map(|i| carrying[i] && flying[i]).collect();
        let shares = payload_shares_kg(s, &carrying);
        let old_leader = self.leader;
        if !flying[self.leader] {
            let pick = (0..n)
                .find(|i| carrying[*i])
                .or((0..n).find(|i| flying[*i]));
            self.leader = pick.unwrap_or(self.leader);
        }
        let mut mappers = stick_mappers(s);
        for (i, m) in mappers.iter_mut().enumerate() {
            m.carried_mass_kg = s.drone.mass_kg + shares[i];
        }
        let slots = s.formation_offsets_from(self.leader);
        self.followers = (0..n)
            .map(|i| {
                (i != self.leader && flying[i]).then(|| {
                    let slot = Vec3::from_array(slots[i]);
                    FormationLaw::new(&s.formation, &s.pid, slot, mappers[i])
                })
            })
            .collect();
        if self.leader != old_leader {
            // The old leader's slot seen from the new one, negated: the same bits as lead − old.
            self.leader_from_payload_m -= Vec3::from_array(slots[old_leader]);
            self.leader_pid = PositionPid::new(&s.pid, mappers[self.leader]);
            self.reference = None;
        } else {
            self.leader_pid.set_mapper(mappers[self.leader]);
        }
        self.flying = flying.to_vec();
        super::TeamDecision::Reformed {
            flying: (0..n).filter(|i| flying[*i]).collect(),
            carrying: (0..n).filter(|i| carrying[*i]).collect(),
            leader: self.leader,
            shares_kg: shares,
        }
    }
}
