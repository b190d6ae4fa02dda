//! Transition datasets `(s, a, s' − s)` for learning the team's dynamics (thesis §3.3.1): built
//! from flights or recordings, filtered (out-of-bounds samples and their neighbours, implausible
//! jumps, non-finite values), normalized by the training mean and standard deviation.
//!
//! File format (`skyhaul-dataset-2`, `.safetensors`): tensors `states` and `deltas`
//! (`rows × state_dim`) and `actions` (`rows × action_dim`), the [`DatasetHeader`] in the
//! `skyhaul` metadata entry (see `super::tensors`). Files of the old `skyhaul-dataset-1` format
//! (a JSON line and raw f32) are refused, naming it.

use crate::control::pid::wrap_angle;
use crate::control::Stick;
use crate::scenario::Scenario;
use crate::sim::state::{state_dim, TeamState, DRONE_STATE_DIM};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Whether component `i` of a state vector is an angle (roll, pitch, yaw of a drone or the payload).
pub fn is_angle(i: usize, drones: usize) -> bool {
    let base = DRONE_STATE_DIM * drones;
    if i < base {
        (6..9).contains(&(i % DRONE_STATE_DIM))
    } else {
        (6..9).contains(&(i - base))
    }
}

/// The model's view of a state: every body's position relative to the leader's (the dynamics do
/// not depend on where the team is, so the model need not learn them at every place).
pub fn model_features(
    state: &[f32],
    drones: usize,
    payload: bool,
    leader: usize,
    out: &mut Vec<f32>,
) {
    out.clear();
    out.extend_from_slice(state);
    relative_to_leader(out, drones, payload, leader);
}

/// The shape of a team as a model sees it: how many drones, whether a payload, which leads
/// (positions are taken relative to it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TeamLayout {
    /// Drones.
    pub drones: usize,
    /// Whether there is a payload.
    pub payload: bool,
    /// The leader.
    pub leader: usize,
}

/// Appends the model's normalized input for one `(state, action)` of a team shaped like `h` to
/// `x`: the state's [`model_features`] through `norms[0]`, then the action through `norms[1]`
/// (what the trainer fits, every open-loop rollout and the planner's disturbance observer feed;
/// `features` is scratch).
pub fn push_model_input(
    h: TeamLayout,
    state: &[f32],
    action: &[f32],
    norms: [&Normalizer; 2],
    features: &mut Vec<f32>,
    x: &mut Vec<f32>,
) {
    model_features(state, h.drones, h.payload, h.leader, features);
    x.extend(
        features
            .iter()
            .enumerate()
            .map(|(i, v)| norms[0].apply(i, *v)),
    );
    x.extend(
        action
            .iter()
            .enumerate()
            .map(|(i, v)| norms[1].apply(i, *v)),
    );
}

/// [`model_features`] in place: every body's position made relative to the leader's.
#[inline(always)]
pub fn relative_to_leader(state: &mut [f32], drones: usize, payload: bool, leader: usize) {
    let lead = DRONE_STATE_DIM * leader;
    let origin = [state[lead], state[lead + 1], state[lead + 2]];
    let bodies = drones + usize::from(payload);
    for b in 0..bodies {
        let base = DRONE_STATE_DIM * b;
        for k in 0..3 {
            state[base + k] -= origin[k];
        }
    }
}

/// For each state value, the value [`relative_to_leader`] subtracts from it (the leader's
/// coordinate of a body position), if any: the same features computed value by value.
pub fn leader_origins(
    dim: usize,
    drones: usize,
    payload: bool,
    leader: usize,
) -> Vec<Option<usize>> {
    let bodies = drones + usize::from(payload);
    (0..dim)
        .map(|j| {
            let (body, k) = (j / DRONE_STATE_DIM, j % DRONE_STATE_DIM);
            (body < bodies && k < 3).then_some(DRONE_STATE_DIM * leader + k)
        })
        .collect()
}

/// `next − state`, with angle differences wrapped to (−π, π].
pub fn state_delta(state: &[f32], next: &[f32], drones: usize) -> Vec<f32> {
    state
        .iter()
        .zip(next)
        .enumerate()
        .map(|(i, (a, b))| {
            if is_angle(i, drones) {
                wrap_angle(b - a)
            } else {
                b - a
            }
        })
        .collect()
}

/// A stable hash of the scenario's world (FNV-1a over its text), stored with datasets and
/// models: what a model learns depends on it. Left out: the episode length (`learn
/// --episode-s` and `fly --duration` shorten episodes of the same world), faults and the
/// failover response, and the whole `[reward]` table: how plans are scored changes nothing a
/// model learns, so a model learned with the planner's costs overridden (`learn --set
/// reward.…`) belongs to the scenario it was flown in. Models and datasets made before
/// 2026-12-18 hold [`legacy_scenario_hash`]; [`same_world`] accepts either.
pub fn scenario_hash(s: &Scenario) -> u64 {
    hash_scenario_text(s, &|section, _| section == "reward")
}

/// The hash models and datasets stored before the reward table was left out: it still holds
/// the reward fields that existed before the transport terms were added.
pub fn legacy_scenario_hash(s: &Scenario) -> u64 {
    /// Fields added after models were shipped that do not change the dynamics (how an episode
    /// is scored, reward terms): left out of the text, so the models learned before them still
    /// match.
    const UNHASHED: [&str; 8] = [
        "pendulum_weight",
        "pendulum_rate_weight",
        "pendulum_excess_weight",
        "pendulum_limit_deg",
        "approach_weight",
        "approach_speed_m_s",
        "approach_gain_1_s",
        "terminal_weight",
    ];
    hash_scenario_text(s, &|section, key| {
        section == "reward" && UNHASHED.contains(&key)
    })
}

/// Whether a stored hash (a model's or a dataset's) is of scenario `s`'s world, by either hash.
pub fn same_world(stored: u64, s: &Scenario) -> bool {
    stored == scenario_hash(s) || stored == legacy_scenario_hash(s)
}

/// FNV-1a over the canonical text of `s`, without the lines `skip(section, key)` names.
fn hash_scenario_text(s: &Scenario, skip: &dyn Fn(&str, &str) -> bool) -> u64 {
    let mut canonical = s.clone();
    canonical.episode.duration_s = Scenario::default().episode.duration_s;
    // Failures and the response to them do not change the dynamics a model learns.
    canonical.faults.clear();
    canonical.failover = Scenario::default().failover;
    // Nor does the planner that flies it.
    canonical.planner = Default::default();
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut section = "";
    for line in canonical.to_toml_string().split_inclusive('\n') {
        if let Some(name) = line
            .trim()
            .strip_prefix('[')
            .and_then(|l| l.strip_suffix(']'))
        {
            section = name;
        } else if let Some((key, _)) = line.split_once(" = ") {
            // How an episode is scored (added after models were shipped).
            if (section == "episode" && key.trim() == "settle_radius_m")
                || skip(section, key.trim())
            {
                continue;
            }
        }
        for b in line.bytes() {
            h ^= b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    }
    h
}

/// The format name of dataset files.
pub const DATASET_FORMAT: &str = "skyhaul-dataset-2";

/// The header of a dataset file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetHeader {
    /// Format name and version.
    pub format: String,
    /// Scenario name.
    pub scenario: String,
    /// Hash of the scenario text.
    pub scenario_hash: u64,
    /// Drones in the team.
    pub drones: usize,
    /// Whether there is a payload.
    pub payload: bool,
    /// The leader's index.
    #[serde(default)]
    pub leader: usize,
    /// State vector length.
    pub state_dim: usize,
    /// Action vector length.
    pub action_dim: usize,
    /// Rows.
    pub rows: usize,
    /// Simulated time the rows cover, s.
    pub sim_time_s: f64,
}

impl DatasetHeader {
    /// The team's shape, as the model's input needs it.
    pub fn layout(&self) -> TeamLayout {
        TeamLayout {
            drones: self.drones,
            payload: self.payload,
            leader: self.leader,
        }
    }
}

/// Transitions, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    /// Shape and provenance.
    pub header: DatasetHeader,
    /// States, `rows × state_dim`.
    pub states: Vec<f32>,
    /// Actions, `rows × action_dim`.
    pub actions: Vec<f32>,
    /// State deltas, `rows × state_dim`.
    pub deltas: Vec<f32>,
}

/// Limits beyond which one control step's change is implausible (a reset, a blow-up).
#[derive(Debug, Clone, Copy)]
pub struct JumpLimits {
    /// Position change, m.
    pub position_m: f32,
    /// Velocity change, m/s.
    pub velocity_m_s: f32,
    /// Angle change, rad.
    pub angle_rad: f32,
    /// Body-rate change, rad/s.
    pub rate_rad_s: f32,
}

impl Default for JumpLimits {
    fn default() -> Self {
        JumpLimits {
            position_m: 1.0,
            velocity_m_s: 3.0,
            angle_rad: 0.8,
            rate_rad_s: 15.0,
        }
    }
}

/// A row waiting for its episode to end: state, action, delta, and whether it passed the filter.
type CandidateRow = (Vec<f32>, Vec<f32>, Vec<f32>, bool);

/// Builds datasets episode by episode, filtering as it goes.
#[derive(Clone)]
pub struct DatasetBuilder {
    data: Dataset,
    lo: [f32; 3],
    hi: [f32; 3],
    limits: JumpLimits,
    /// Candidate rows of the current episode, with whether each is acceptable.
    episode: Vec<CandidateRow>,
    dt_s: f64,
    /// Rows dropped by the filter.
    pub dropped: usize,
    /// The most rows kept (the oldest go first), if bounded.
    max_rows: Option<usize>,
    /// Rows let go to stay within `max_rows`.
    pub forgotten: usize,
}

impl DatasetBuilder {
    /// An empty dataset for a scenario.
    pub fn new(s: &Scenario) -> DatasetBuilder {
        let drones = s.team.drones;
        let payload = s.payload.enabled;
        DatasetBuilder {
            data: Dataset {
                header: DatasetHeader {
                    format: DATASET_FORMAT.into(),
                    scenario: s.name.clone(),
                    scenario_hash: scenario_hash(s),
                    drones,
                    payload,
                    leader: s.team.leader,
                    state_dim: state_dim(drones, payload),
                    action_dim: 4 * drones,
                    rows: 0,
                    sim_time_s: 0.0,
                },
                states: Vec::new(),
                actions: Vec::new(),
                deltas: Vec::new(),
            },
            lo: s.world.bounds_min_m,
            hi: s.world.bounds_max_m,
            limits: JumpLimits::default(),
            episode: Vec::new(),
            dt_s: s.world.control_dt_s as f64,
            dropped: 0,
            max_rows: None,
            forgotten: 0,
        }
    }

    /// Rows kept so far (ended episodes).
    pub fn rows(&self) -> usize {
        self.data.header.rows
    }

    /// Keeps only the latest `max_rows` rows (a window of the latest flight), so that a long
    /// session's data and training time stay bounded. Rows go when an episode ends.
    pub fn keeping_latest(mut self, max_rows: usize) -> DatasetBuilder {
        self.max_rows = Some(max_rows);
        self
    }

    fn plausible(&self, state: &[f32], action: &[f32], delta: &[f32]) -> bool {
        let h = &self.data.header;
        if !state
            .iter()
            .chain(action)
            .chain(delta)
            .all(|x| x.is_finite())
        {
            return false;
        }
        if action.iter().any(|a| a.abs() > 1.0 + 1e-6) {
            return false;
        }
        let inside = |p: &[f32]| (0..3).all(|k| p[k] >= self.lo[k] && p[k] <= self.hi[k]);
        let bodies = h.drones + usize::from(h.payload);
        for b in 0..bodies {
            let base = DRONE_STATE_DIM * b;
            if !inside(&state[base..base + 3]) {
                return false;
            }
        }
        delta.iter().enumerate().all(|(i, d)| {
            // Component within its body: drones have 12 values, the payload 9 (no body rates).
            let base = if i < DRONE_STATE_DIM * h.drones {
                i % DRONE_STATE_DIM
            } else {
                i - DRONE_STATE_DIM * h.drones
            };
            let limit = match base {
                0..=2 => self.limits.position_m,
                3..=5 => self.limits.velocity_m_s,
                6..=8 => self.limits.angle_rad,
                _ => self.limits.rate_rad_s,
            };
            d.abs() <= limit
        })
    }

    /// Adds one transition of the current episode.
    pub fn push(&mut self, state: &TeamState, actions: &[Stick], next: &TeamState) {
        let s = state.to_vector();
        let n = next.to_vector();
        let a: Vec<f32> = actions.iter().flat_map(|x| x.to_array()).collect();
        let d = state_delta(&s, &n, self.data.header.drones);
        let ok = self.plausible(&s, &a, &d);
        self.episode.push((s, a, d, ok));
    }

    /// Ends the current episode: rows that failed the filter are dropped with their neighbours.
    pub fn end_episode(&mut self) {
        let rows = std::mem::take(&mut self.episode);
        let bad: Vec<bool> = rows.iter().map(|r| !r.3).collect();
        for (i, (s, a, d, _)) in rows.into_iter().enumerate() {
            let near_bad =
                bad[i] || (i > 0 && bad[i - 1]) || bad.get(i + 1).copied().unwrap_or(false);
            if near_bad {
                self.dropped += 1;
                continue;
            }
            self.data.states.extend(s);
            self.data.actions.extend(a);
            self.data.deltas.extend(d);
            self.data.header.rows += 1;
            self.data.header.sim_time_s += self.dt_s;
        }
        if let Some(max) = self.max_rows.filter(|m| self.data.header.rows > *m) {
            let h = &mut self.data.header;
            let extra = h.rows - max;
            self.data.states.drain(..extra * h.state_dim);
            self.data.actions.drain(..extra * h.action_dim);
            self.data.deltas.drain(..extra * h.state_dim);
            h.rows = max;
            h.sim_time_s = max as f64 * self.dt_s;
            self.forgotten += extra;
        }
    }

    /// The dataset built so far, the current episode's rows included (they are filtered as if
    /// it ended now); the builder goes on.
    pub fn snapshot(&self) -> Dataset {
        self.clone().finish()
    }

    /// The dataset built so far (the current episode must be ended first).
    pub fn finish(mut self) -> Dataset {
        self.end_episode();
        self.data
    }
}

impl DatasetBuilder {
    /// Flies one episode per seed with `controller` and adds every transition (episode k of the
    /// run uses seed k of `seeds`); `inputs(episode, step)` gives the operator inputs of a step,
    /// `on_step` is told after each step. Returns the episodes' summaries.
    pub fn fly(
        &mut self,
        s: &Scenario,
        controller: &mut dyn crate::control::Controller,
        seeds: std::ops::Range<u64>,
        inputs: &dyn Fn(u64, u64) -> Vec<crate::control::OperatorInput>,
        on_step: &mut dyn FnMut(),
    ) -> Result<Vec<crate::episode::EpisodeSummary>, crate::sim::SimError> {
        let mut out = Vec::new();
        for (episode, seed) in seeds.enumerate() {
            let episode = episode as u64;
            let mut runner = crate::episode::EpisodeRunner::new(s, episode, seed)?;
            controller.reset();
            while !runner.is_done() {
                let before = runner.sim().true_state();
                let report = runner.step(controller, &inputs(episode, runner.steps()))?;
                self.push(&before, &report.actions, &report.state);
                on_step();
            }
            self.end_episode();
            out.push(runner.summary());
        }
        Ok(out)
    }
}

impl Dataset {
    /// Rows.
    pub fn len(&self) -> usize {
        self.header.rows
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.header.rows == 0
    }

    /// Appends another dataset of the same shape.
    pub fn extend(&mut self, other: &Dataset) -> super::Result<()> {
        let (a, b) = (&self.header, &other.header);
        super::ensure!(
            a.state_dim == b.state_dim && a.action_dim == b.action_dim,
            "datasets do not fit together: {}+{} vs {}+{} values",
            a.state_dim,
            a.action_dim,
            b.state_dim,
            b.action_dim
        );
        self.states.extend_from_slice(&other.states);
        self.actions.extend_from_slice(&other.actions);
        self.deltas.extend_from_slice(&other.deltas);
        self.header.rows += other.header.rows;
        self.header.sim_time_s += other.header.sim_time_s;
        Ok(())
    }

    /// Writes the dataset file.
    pub fn save(&self, path: &Path) -> super::Result<()> {
        let h = &self.header;
        super::tensors::write(
            path,
            h,
            &[
                ("states".into(), vec![h.rows, h.state_dim], &self.states),
                ("actions".into(), vec![h.rows, h.action_dim], &self.actions),
                ("deltas".into(), vec![h.rows, h.state_dim], &self.deltas),
            ],
        )?;
        Ok(())
    }

    /// Reads a dataset file, checking its shape.
    pub fn load(path: &Path) -> super::Result<Dataset> {
        let (header, mut t): (DatasetHeader, _) = super::tensors::read(path, DATASET_FORMAT)?;
        let origin = path.display().to_string();
        let (rows, s, a) = (header.rows, header.state_dim, header.action_dim);
        let mut take =
            |name: &str, cols: usize| super::tensors::take(&mut t, name, &[rows, cols], &origin);
        let states = take("states", s)?;
        let actions = take("actions", a)?;
        let deltas = take("deltas", s)?;
        Ok(Dataset {
            header,
            states,
            actions,
            deltas,
        })
    }
}

/// Mean and standard deviation per column, for normalization (eq. 3.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    /// Column means.
    pub mean: Vec<f32>,
    /// Column standard deviations (at least 1e-3).
    pub std: Vec<f32>,
}

impl Normalizer {
    /// Fits columns of a row-major matrix with `cols` columns.
    pub fn fit(data: &[f32], cols: usize) -> Normalizer {
        let rows = (data.len() / cols).max(1);
        let mut mean = vec![0.0f64; cols];
        for row in data.chunks_exact(cols) {
            for (m, x) in mean.iter_mut().zip(row) {
                *m += *x as f64;
            }
        }
        mean.iter_mut().for_each(|m| *m /= rows as f64);
        let mut var = vec![0.0f64; cols];
        for row in data.chunks_exact(cols) {
            for ((v, x), m) in var.iter_mut().zip(row).zip(&mean) {
                *v += (*x as f64 - m).powi(2);
            }
        }
        Normalizer {
            mean: mean.iter().map(|m| *m as f32).collect(),
            std: var
                .iter()
                .map(|v| ((v / rows as f64).sqrt() as f32).max(1e-3))
                .collect(),
        }
    }

    /// Identity (for actions, already in [-1, 1], as in the thesis).
    pub fn identity(cols: usize) -> Normalizer {
        Normalizer {
            mean: vec![0.0; cols],
            std: vec![1.0; cols],
        }
    }

    /// Normalizes one value of column `i`.
    pub fn apply(&self, i: usize, x: f32) -> f32 {
        (x - self.mean[i]) / self.std[i]
    }

    /// Un-normalizes one value of column `i`.
    pub fn invert(&self, i: usize, z: f32) -> f32 {
        z * self.std[i] + self.mean[i]
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn leader_origins_are_what_relative_to_leader_subtracts() {
        for (drones, payload, leader) in [(3, true, 0), (4, true, 2), (2, false, 1)] {
            let dim = state_dim(drones, payload);
            let state: Vec<f32> = (0..dim).map(|i| (i * i) as f32 * 0.37 - 3.0).collect();
            let mut features = state.clone();
            relative_to_leader(&mut features, drones, payload, leader);
            let origins = leader_origins(dim, drones, payload, leader);
            for j in 0..dim {
                let expected = match origins[j] {
                    Some(o) => state[j] - state[o],
                    None => state[j],
                };
                assert_eq!(expected.to_bits(), features[j].to_bits(), "value {j}");
            }
        }
    }
    use super::*;

    #[test]
    fn the_scenario_hash_ignores_episode_length_only() {
        let s = Scenario::default();
        let mut shorter = s.clone();
        shorter.episode.duration_s = 5.0;
        assert_eq!(scenario_hash(&s), scenario_hash(&shorter));
        let mut heavier = s.clone();
        heavier.payload.mass_kg += 0.1;
        assert_ne!(scenario_hash(&s), scenario_hash(&heavier));
        // Scoring fields added later stay out, so models shipped before them still match.
        let mut scored = s.clone();
        scored.episode.settle_radius_m = 0.5;
        scored.reward.pendulum_weight = 3.0;
        scored.reward.terminal_weight = 1.0;
        assert_eq!(scenario_hash(&s), scenario_hash(&scored));
        assert_eq!(legacy_scenario_hash(&s), legacy_scenario_hash(&scored));
        // The planner's costs are out of the hash: a model learned with them overridden
        // belongs to the scenario; the legacy hash still holds the older reward fields.
        let mut costs = scored.clone();
        costs.reward.precision_weight = 4.0;
        costs.reward.precision_radius_m = 0.5;
        assert_eq!(scenario_hash(&s), scenario_hash(&costs));
        assert_ne!(legacy_scenario_hash(&s), legacy_scenario_hash(&costs));
        assert!(!same_world(legacy_scenario_hash(&s), &costs));
        assert!(same_world(scenario_hash(&s), &costs));
        assert!(same_world(legacy_scenario_hash(&s), &s));
        assert!(!same_world(scenario_hash(&heavier), &s));
        // Nor is the planner that flies the world.
        let residual = s
            .with_overrides(&["planner.preset=residual".into(), "planner.horizon=9".into()])
            .unwrap();
        assert_eq!(scenario_hash(&s), scenario_hash(&residual));
        assert_eq!(legacy_scenario_hash(&s), legacy_scenario_hash(&residual));
    }

    #[test]
    fn shipped_models_match_their_scenarios() {
        // Regression: adding the transport fields had changed every scenario's hash, and every
        // shipped model then said it was learned on another version of its scenario.
        for name in ["single", "single_payload", "default"] {
            let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("scenarios/{name}.toml"));
            let s = Scenario::from_file(&path).unwrap();
            let model = crate::pets::model::Ensemble::shipped(name)
                .unwrap()
                .unwrap();
            assert!(model.same_scenario(&s), "{name}");
        }
    }

    #[test]
    fn a_bounded_builder_keeps_the_latest_rows() {
        let mut s = Scenario::default();
        s.episode.duration_s = 1.5;
        let fly = |builder: &mut DatasetBuilder| {
            let mut pid = crate::control::team::TeamController::new(&s);
            builder
                .fly(&s, &mut pid, 1..4, &|_, _| Vec::new(), &mut || {})
                .unwrap();
        };
        let mut all = DatasetBuilder::new(&s);
        fly(&mut all);
        let all = all.finish();
        let mut window = DatasetBuilder::new(&s).keeping_latest(50);
        fly(&mut window);
        let forgotten = window.forgotten;
        let window = window.finish();
        assert!(all.len() > 80, "{} rows", all.len());
        assert_eq!((window.len(), forgotten), (50, all.len() - 50));
        let tail = |v: &[f32], width: usize| v[v.len() - 50 * width..].to_vec();
        let (sd, ad) = (all.header.state_dim, all.header.action_dim);
        assert_eq!(window.states, tail(&all.states, sd));
        assert_eq!(window.actions, tail(&all.actions, ad));
        assert_eq!(window.deltas, tail(&all.deltas, sd));
    }
}
