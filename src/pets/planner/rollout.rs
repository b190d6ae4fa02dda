//! The learned model's rollouts: a tile of up to 64 rows (sequences × particles) imagined
//! through the horizon in lanes — the team's laws (`imagined`), the network on the lanes
//! kernel or AMX, the predicted spread's draws, the reward of every step and the terminal cost.

use super::*;

/// [`ReferencePlan::advance`] of every row's reference (`reference`: position then velocity
/// lanes) by the rows' planned accelerations (`plan`: x, y, z lanes).
#[inline(always)]
fn advance_reference_lanes(p: &ReferencePlan, reference: &mut [Lane], plan: &[Lane; 3], dt: f32) {
    let (pos, vel) = reference.split_at_mut(3);
    let max = p.max_speed_m_s;
    for i in 0..LANES {
        let (vx, vy, vz) = (
            vel[0][i] + plan[0][i] * dt,
            vel[1][i] + plan[1][i] * dt,
            vel[2][i] + plan[2][i] * dt,
        );
        // glam's `clamp_length_max`.
        let l2 = vx * vx + vy * vy + vz * vz;
        let (vx, vy, vz) = if l2 > max * max {
            let len = l2.sqrt();
            (max * (vx / len), max * (vy / len), max * (vz / len))
        } else {
            (vx, vy, vz)
        };
        (vel[0][i], vel[1][i], vel[2][i]) = (vx, vy, vz);
        pos[0][i] += vx * dt;
        pos[1][i] += vy * dt;
        pos[2][i] += vz * dt;
    }
}

/// Rows per tile: a tile's states, inputs and activations stay in cache through all H steps.
pub(super) const TILE_ROWS: usize = LANES;
/// The word of a row's stream that picks its TS1 member (the noise uses words 0, 1, …).
pub(super) const MEMBER_WORD: u64 = 1 << 32;

/// One tile's working memory (one per thread, reused across plans).
#[derive(Default)]
pub(super) struct TileScratch {
    /// The rows' states in lanes, value after value (what the law, the reward and the update
    /// work on).
    lanes: Vec<Lane>,
    /// The leader's planned roll, pitch and throttle of every row (or its reference's
    /// acceleration).
    plan: Vec<Lane>,
    /// Every row's planned reference: position and velocity lanes (x, y, z each).
    reference: Vec<Lane>,
    /// Every drone's stick of every row, `4·drone + value`.
    sticks: Vec<Lane>,
    /// Every row's summed reward.
    total: Vec<Lane>,
    /// The network's predicted mean and raw log-variance of every value, in lanes.
    mean: Vec<Lane>,
    raw: Vec<Lane>,
    /// Every row's normals of this step, in lanes.
    noise: Vec<Lane>,
    members: Vec<usize>,
    /// The network's normalized inputs in lanes, and (for bf16) row after row.
    inputs_t: Vec<Lane>,
    inputs: Vec<f32>,
    /// The inputs of one member's rows where a tile holds several members.
    gathered_t: Vec<Lane>,
    gathered: Vec<f32>,
    index: Vec<usize>,
    buffers: kernel::Buffers,
    amx: amx::Bf16Buffers,
}

/// One evaluation's rollouts: what every thread reads.
pub(super) struct Rollouts<'a> {
    pub(super) planner: &'a MpcController,
    pub(super) state: &'a [f32],
    /// The scoring target of each step.
    pub(super) targets: &'a [Vec3],
    pub(super) seqs: &'a [[f32; 4]],
    /// Key of this plan and iteration's random streams.
    pub(super) key: u64,
}

impl Rollouts<'_> {
    /// The returns of `rows` (row numbers), tile by tile, into `out`.
    pub(super) fn run(&self, rows: &[usize], out: &mut [f32], scratch: &mut TileScratch) {
        for (rows, out) in rows.chunks(TILE_ROWS).zip(out.chunks_mut(TILE_ROWS)) {
            self.tile(rows, out, scratch);
        }
    }

    /// [`Rollouts::tile_body`] compiled for the kernel's instruction set, so that the work
    /// around the network (the log-variance bound, the noise, the state update) runs on the same
    /// vector width. Pure IEEE arithmetic without contraction: the same bits on every path.
    fn tile(&self, rows: &[usize], out: &mut [f32], sc: &mut TileScratch) {
        match self.planner.kernel {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the controller only holds a path the CPU runs (`KernelPath::supported`).
            KernelPath::Avx512 => unsafe { self.tile_avx512(rows, out, sc) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            KernelPath::Avx2 => unsafe { self.tile_avx2(rows, out, sc) },
            _ => self.tile_body(rows, out, sc),
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512dq")]
    unsafe fn tile_avx512(&self, rows: &[usize], out: &mut [f32], sc: &mut TileScratch) {
        self.tile_body(rows, out, sc)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn tile_avx2(&self, rows: &[usize], out: &mut [f32], sc: &mut TileScratch) {
        self.tile_body(rows, out, sc)
    }

    /// Rolls a tile of rows through the whole horizon; `out` gets each row's summed reward.
    /// The states are kept in lanes (one array of the tile's rows per state value): the
    /// features, the formation law, the spread, the noise, the update and the reward all run
    /// across the rows, so every loop vectorizes without a remainder. The f32 network reads
    /// and writes the lanes too (`lanes::forward_lanes`); bf16's tile unit takes rows, one
    /// transposition each way per step.
    #[inline(always)]
    fn tile_body(&self, rows: &[usize], out: &mut [f32], sc: &mut TileScratch) {
        let mpc = self.planner;
        let Dynamics::Learned(model) = &mpc.dynamics else {
            unreachable!("learned rollouts without a learned model")
        };
        let (s_dim, a_dim) = (model.state_dim, model.action_dim);
        let in_dim = s_dim + a_dim;
        let (h, p) = (mpc.cfg.horizon, mpc.cfg.particles);
        let members = model.members.len();
        let count = rows.len();
        debug_assert!(count <= LANES && count > 0);
        let TileScratch {
            lanes,
            plan,
            reference,
            sticks,
            total,
            mean,
            raw,
            noise,
            members: member_of,
            inputs_t,
            inputs,
            gathered_t,
            gathered,
            index,
            buffers,
            amx: amx_buffers,
        } = sc;
        // Lanes past `count` start from the start state and are computed, never read.
        lanes.clear();
        lanes.extend(self.state.iter().map(|v| [*v; LANES]));
        plan.resize(3, [0.0; LANES]);
        sticks.resize(a_dim, [0.0; LANES]);
        total.clear();
        total.push([0.0; LANES]);
        for v in [&mut *mean, &mut *raw, &mut *noise] {
            v.clear();
            v.resize(s_dim, [0.0; LANES]);
        }
        member_of.resize(count, 0);
        inputs_t.resize(in_dim, [0.0; LANES]);
        inputs.resize(count * in_dim, 0.0);
        let plan: &mut [Lane; 3] = plan.as_mut_slice().try_into().expect("three plan lanes");
        // A planned reference starts, in every row, at the leader's reference before the step.
        let planned = match (mpc.cfg.reference_plan, &mpc.base_step) {
            (Some(p), Some(b)) => {
                let r = b.start();
                reference.clear();
                for v in [r.position_m, r.velocity_m_s] {
                    reference.extend([[v.x; LANES], [v.y; LANES], [v.z; LANES]]);
                }
                Some(p)
            }
            _ => None,
        };
        // The stream of a row: its own, or its particle's (common random numbers).
        let stream_of = |r: usize| -> u64 {
            if mpc.cfg.common_noise {
                (r % p) as u64
            } else {
                r as u64
            }
        };
        let (sn, an) = (&model.state_norm, &model.action_norm);
        let (dm, ds) = (&model.delta_norm.mean, &model.delta_norm.std);
        for t in 0..mpc.rollout_steps {
            let step_key = streams::key(&[self.key, t as u64]);
            // Joint actions: the candidate's leader action, the formation law for followers.
            for (i, &r) in rows.iter().enumerate() {
                let a = self.seqs[(r / p) * h + t];
                (plan[0][i], plan[1][i], plan[2][i]) = (a[0], a[1], a[3]);
            }
            if let Some(p) = planned {
                advance_reference_lanes(&p, reference, plan, mpc.dt_s);
            }
            let base = mpc.base_step.as_ref().map(|b| {
                let to = if planned.is_some() {
                    let (pos, vel) = reference.split_at(3);
                    LeaderReference::Rows {
                        position: [&pos[0], &pos[1], &pos[2]],
                        velocity: [&vel[0], &vel[1], &vel[2]],
                        accel: [&plan[0], &plan[1], &plan[2]],
                    }
                } else {
                    LeaderReference::Shared(&b.references[t])
                };
                (&b.law, to)
            });
            mpc.imagined.joint_actions(lanes, plan, base, sticks);
            // Members and the network's normalized inputs: the features (positions relative to
            // the leader's, `dataset::relative_to_leader`) and `Normalizer::apply`, value by
            // value across the rows, then written row after row.
            for (i, &r) in rows.iter().enumerate() {
                member_of[i] = match mpc.cfg.propagation {
                    Propagation::TsInf => (r % p) % members,
                    Propagation::Ts1 => {
                        streams::RowStream::new(step_key, stream_of(r)).index(MEMBER_WORD, members)
                    }
                };
            }
            // f32 runs the network on the lanes themselves (`lanes::forward_lanes`); bf16's
            // tile unit takes rows, so its inputs are also written row after row.
            let in_lanes = mpc.cfg.precision == Precision::F32;
            for j in 0..in_dim {
                let (value, m, sd) = if j < s_dim {
                    (&lanes[j], sn.mean[j], sn.std[j])
                } else {
                    (&sticks[j - s_dim], an.mean[j - s_dim], an.std[j - s_dim])
                };
                let feature = &mut inputs_t[j];
                match mpc.leader_origins.get(j).copied().flatten() {
                    Some(o) => {
                        let origin = &lanes[o];
                        for i in 0..LANES {
                            feature[i] = (value[i] - origin[i] - m) / sd;
                        }
                    }
                    None => {
                        for i in 0..LANES {
                            feature[i] = (value[i] - m) / sd;
                        }
                    }
                }
                if !in_lanes {
                    for (i, f) in feature.iter().take(count).enumerate() {
                        inputs[i * in_dim + j] = *f;
                    }
                }
            }
            for member in 0..members {
                index.clear();
                index.extend((0..count).filter(|i| member_of[*i] == member));
                if index.is_empty() {
                    continue;
                }
                let all = index.len() == count;
                match mpc.cfg.precision {
                    Precision::F32 => {
                        let x_t: &[f32] = if all {
                            inputs_t.as_flattened()
                        } else {
                            gathered_t.resize(in_dim, [0.0; LANES]);
                            for (g, x) in gathered_t.iter_mut().zip(inputs_t.iter()) {
                                for (k, &i) in index.iter().enumerate() {
                                    g[k] = x[i];
                                }
                            }
                            gathered_t.as_flattened()
                        };
                        let packed = &mpc.packed[member];
                        let y = lanes::forward_lanes(
                            mpc.kernel,
                            packed,
                            x_t,
                            LANES,
                            index.len(),
                            buffers,
                        );
                        for j in 0..s_dim {
                            let ym = &y[j * LANES..(j + 1) * LANES];
                            let yr = &y[(s_dim + j) * LANES..(s_dim + j + 1) * LANES];
                            if all {
                                mean[j][..count].copy_from_slice(&ym[..count]);
                                raw[j][..count].copy_from_slice(&yr[..count]);
                            } else {
                                for (k, &i) in index.iter().enumerate() {
                                    (mean[j][i], raw[j][i]) = (ym[k], yr[k]);
                                }
                            }
                        }
                    }
                    Precision::Bf16 => {
                        let x: &[f32] = if all {
                            inputs
                        } else {
                            gathered.clear();
                            for &i in index.iter() {
                                gathered.extend_from_slice(&inputs[i * in_dim..(i + 1) * in_dim]);
                            }
                            gathered
                        };
                        let packed = &mpc.bf16[member];
                        let y = amx::forward(packed, x, in_dim, index.len(), amx_buffers);
                        let stride = packed.output_stride();
                        for (k, &i) in index.iter().enumerate() {
                            let row = &y[k * stride..k * stride + 2 * s_dim];
                            for j in 0..s_dim {
                                mean[j][i] = row[j];
                                raw[j][i] = row[s_dim + j];
                            }
                        }
                    }
                }
            }
            // Every row's normals, then the update: the next state is the mean plus σ times
            // the noise, `Normalizer::invert`ed, the angles wrapped.
            let row_streams: [streams::RowStream; LANES] = std::array::from_fn(|i| {
                streams::RowStream::new(step_key, stream_of(rows[i.min(count - 1)]))
            });
            if mpc.cfg.sample_noise {
                streams::fill_normal_lanes(&row_streams, 0, noise);
            }
            for j in 0..s_dim {
                let (low, high_inv) = mpc.bound.of(j);
                let (d_std, d_mean) = (ds[j], dm[j]);
                let (state, m, r, n) = (&mut lanes[j], &mean[j], &raw[j], &noise[j]);
                for i in 0..LANES {
                    let sp = fastmath::sigma(low, high_inv, r[i]);
                    state[i] += (m[i] + sp * n[i]) * d_std + d_mean;
                }
                if mpc.is_angle[j] {
                    for v in state.iter_mut() {
                        *v = fastmath::wrap_angle(*v);
                    }
                }
            }
            // Offset-free MPC: what the model missed on the last flown step, fading.
            if let Some(o) = &mpc.observer {
                for (j, push) in o.pushes_at(t) {
                    for v in lanes[j].iter_mut() {
                        *v += push;
                    }
                }
            }
            mpc.imagined
                .add_rewards(lanes, sticks, self.targets[t], &mut total[0]);
        }
        mpc.imagined.add_terminal(lanes, mpc.goal_m, &mut total[0]);
        out.copy_from_slice(&total[0][..count]);
    }
}
