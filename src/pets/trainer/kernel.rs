//! Ensemble training on the planner's kernel: the forward, the backward pass and Adam written
//! out for the one network PETS uses (SiLU hidden layers, a linear output of mean and raw
//! log-variance, the bounded log-variance and its Gaussian NLL, or MSE), instead of dfdx's
//! autograd. Every product — `z = b + x·W`, `∂W = xᵀ·∂z`, `∂x = ∂z·Wᵀ` — goes through
//! [`kernel::gemm`](crate::nn::kernel::gemm), one fused multiply-add chain per output in a fixed
//! order, so a model is the same bits on the scalar, AVX2 and AVX-512 paths and for any thread
//! count (whole members step side by side, one per thread; a member left over is cut into
//! pieces for all the threads — slices of its rows, slices of its weights' gradients — each
//! value computed by one piece in one order, see [`Batch`](super::pieces::Batch);
//! nothing is summed across members but the log-variance bounds' gradients, in member order,
//! by the caller). The element-wise maths uses
//! `fastmath`'s exp and ln (plain IEEE operations), not the platform's libm.
//!
//! dfdx's training (`dfdx.rs`, `--trainer dfdx`) is the reference: the gradients agree with
//! it to float rounding (tested), and the shipped models were made with it.

use super::pieces::{
    adam, bounds, gradient_piece, gradient_pieces, prepare, row_pieces, rows_piece, run_pieces,
    validation_terms, Batch, Crew, Workspace,
};
#[cfg(test)]
use super::Gradients;
use super::{MemberOutcome, MemberStep, Validation};
use crate::nn::kernel::{self, KernelPath, PackedMember};
use crate::nn::mlp::{Layer, Member};

/// The members in the kernel's layout (weights `inputs × padded`), with Adam's moments in the
/// same layout (the padding's gradients are zero, so it stays zero).
pub(super) struct KernelMembers {
    path: KernelPath,
    members: Vec<KernelMember>,
    /// One per training thread, reused from step to step.
    workspaces: Vec<Workspace>,
    /// One batch per training thread: a whole member's, or (the first) that of a member cut
    /// into pieces for all the threads.
    batches: Vec<Batch>,
    /// The training threads (made for the first step's thread count).
    crew: Option<Crew>,
}

struct KernelMember {
    net: PackedMember,
    /// Per layer: weights' first and second moments, then the bias's.
    moments: Vec<[Vec<f32>; 4]>,
}

impl KernelMembers {
    /// Members from their initial layers (`(inputs, outputs, weights)`, biases zero).
    pub(super) fn new(path: KernelPath, initial: Vec<Vec<(usize, usize, Vec<f32>)>>) -> Self {
        let members = initial
            .into_iter()
            .map(|layers| {
                let member = Member {
                    layers: layers
                        .into_iter()
                        .map(|(inputs, outputs, weights)| Layer {
                            inputs,
                            outputs,
                            weights,
                            bias: vec![0.0; outputs],
                        })
                        .collect(),
                };
                let net = PackedMember::pack(&member);
                let moments = net
                    .layers
                    .iter()
                    .map(|l| {
                        let (w, b) = (l.inputs * l.padded, l.padded);
                        [vec![0.0; w], vec![0.0; w], vec![0.0; b], vec![0.0; b]]
                    })
                    .collect();
                KernelMember { net, moments }
            })
            .collect();
        KernelMembers {
            path,
            members,
            workspaces: Vec::new(),
            batches: Vec::new(),
            crew: None,
        }
    }

    /// The trained members, unpadded.
    pub(super) fn to_members(&self) -> Vec<Member> {
        self.members
            .iter()
            .map(|m| Member {
                layers: m
                    .net
                    .layers
                    .iter()
                    .map(|l| Layer {
                        inputs: l.inputs,
                        outputs: l.outputs,
                        weights: l.unpad(l.weights.as_slice()),
                        bias: l.bias.as_slice()[..l.outputs].to_vec(),
                    })
                    .collect(),
            })
            .collect()
    }

    /// Makes the crew for `threads` threads (if the last one had another count), and a
    /// workspace and a batch for each thread.
    fn ready(&mut self, threads: usize) {
        let threads = threads.max(1);
        if self.crew.as_ref().map(Crew::threads) != Some(threads) {
            self.crew = Some(Crew::new(threads));
        }
        self.workspaces.resize_with(threads, Workspace::default);
        self.batches.resize_with(threads, Batch::default);
    }

    /// One Adam step of every member, member `k` on `rows_of(k)`. Whole members go to the
    /// crew's threads, one each, `threads` at a time (nothing to wait for inside a member's
    /// step, and each thread's batch stays in its own core's cache); the members left over
    /// (fewer than the threads: 5 members on 2 threads leave one) each step in the phases of
    /// [`Batch`] over all the threads. A member's step is the same bits however it is cut
    /// (every value is computed by one piece, in one order), so the split changes no model.
    pub(super) fn step<'r>(
        &mut self,
        step: &MemberStep,
        rows_of: &(dyn Fn(usize) -> &'r [usize] + Sync),
        threads: usize,
    ) -> Vec<MemberOutcome> {
        let path = self.path;
        self.ready(threads);
        let crew = self.crew.as_ref().expect("made by ready()");
        let threads = crew.threads();
        let count = self.members.len();
        let whole = count - count % threads;
        let (whole_members, rest) = self.members.split_at_mut(whole);
        let single = Crew::new(1);
        let mut contexts: Vec<_> = self
            .workspaces
            .iter_mut()
            .zip(self.batches.iter_mut())
            .collect();
        // With more threads than members there are no whole members: all are cut below.
        let mut outcomes =
            crew.split_members(whole_members, &mut contexts, &|k, member, (ws, batch)| {
                let ws = std::slice::from_mut(&mut **ws);
                step_member(path, step, member, rows_of(k), batch, ws, &single)
            });
        for (j, member) in rest.iter_mut().enumerate() {
            let (batch, workspaces) = (&mut self.batches[0], &mut self.workspaces[..]);
            outcomes.push(step_member(
                path,
                step,
                member,
                rows_of(whole + j),
                batch,
                workspaces,
                crew,
            ));
        }
        outcomes
    }

    /// Validation MSE and NLL per value of the members' predictions, averaged over members.
    pub(super) fn evaluate(
        &mut self,
        validation: &Validation,
        max_lv: &[f32],
        min_lv: &[f32],
        threads: usize,
    ) -> (f32, f32) {
        let path = self.path;
        let s = max_lv.len();
        let rows = validation.rows;
        let inputs = validation.x.len() / rows.max(1);
        self.ready(threads);
        let crew = self.crew.as_ref().expect("made by ready()");
        let one = |_: usize, member: &mut KernelMember, ws: &mut Workspace| {
            let out = kernel::forward(
                path,
                &member.net,
                &validation.x,
                inputs,
                rows,
                &mut ws.forward,
            );
            let stride = member.net.output_stride();
            let y = &validation.y[..rows * s];
            let bounds = [max_lv, min_lv];
            let (mse, nll) = validation_sums(path, out, stride, y, bounds, &mut ws.terms);
            let n = (rows * s).max(1) as f32;
            (mse / n, nll / n)
        };
        let per_member = crew.split_members(&mut self.members, &mut self.workspaces, &one);
        let b = per_member.len().max(1) as f32;
        let (mse, nll) = per_member
            .iter()
            .fold((0.0, 0.0), |(a, c), (m, n)| (a + m, c + n));
        (mse / b, nll / b)
    }
}

/// The sums of a validation's squared errors and Gaussian NLL terms
/// ([`validation_terms`], on the kernel's vector width), value after value in row order:
/// the bits of one loop computing and summing them.
fn validation_sums(
    path: KernelPath,
    out: &[f32],
    stride: usize,
    y: &[f32],
    bounds: [&[f32]; 2],
    terms: &mut [Vec<f32>; 2],
) -> (f32, f32) {
    validation_terms(path, out, stride, y, bounds[0], bounds[1], terms);
    let (mut mse, mut nll) = (0.0f32, 0.0f32);
    for (q, t) in terms[0].iter().zip(&terms[1]) {
        mse += q;
        nll += t;
    }
    (mse, nll)
}

/// One Adam step of `member` on `rows`, in the phases of [`Batch`], each phase's pieces taken
/// by the crew's threads, at most one per workspace (one workspace: all on this thread).
fn step_member(
    path: KernelPath,
    step: &MemberStep,
    member: &mut KernelMember,
    rows: &[usize],
    batch: &mut Batch,
    workspaces: &mut [Workspace],
    crew: &Crew,
) -> MemberOutcome {
    let threads = workspaces.len().min(crew.threads());
    let (lr, t) = (step.cfg.learning_rate, step.t);
    let net = &member.net;
    prepare(path, step, net, rows, batch);
    // The rows, in slices (of whole row groups of the kernel).
    let cuts = bounds(batch.rows, threads, 6);
    run_pieces(
        row_pieces(net, batch, &cuts),
        workspaces,
        crew,
        &|piece, ws| rows_piece(path, step, piece, ws),
    );
    // The weights' gradients in slices of their rows, the biases' and bounds' sums.
    run_pieces(
        gradient_pieces(net, batch, threads),
        workspaces,
        crew,
        &|piece, ws| gradient_piece(path, piece, ws),
    );
    // Adam, layer by layer.
    let grads = batch.grad_w.iter().zip(&batch.grad_b);
    let pieces: Vec<_> = member
        .net
        .layers
        .iter_mut()
        .zip(member.moments.iter_mut())
        .zip(grads)
        .collect();
    run_pieces(
        pieces,
        workspaces,
        crew,
        &|((layer, [m_w, v_w, m_b, v_b]), (grad_w, grad_b)), _| {
            let n = layer.inputs * layer.padded;
            let weights = &mut layer.weights.as_mut_slice()[..n];
            adam(path, weights, &grad_w.as_slice()[..n], m_w, v_w, lr, t);
            adam(path, layer.bias.as_mut_slice(), grad_b, m_b, v_b, lr, t);
        },
    );
    MemberOutcome {
        bound_grads: batch.bound_grads.take(),
        rows: batch.rows,
    }
}

/// The kernel trainer's gradients of `member`'s loss on `rows`, unpadded (for tests), computed
/// in `slices` slices of rows on one thread.
#[cfg(test)]
pub(super) fn gradients(
    path: KernelPath,
    step: &MemberStep,
    member: &Member,
    rows: &[usize],
) -> Gradients {
    gradients_in_slices(path, step, member, rows, 1)
}

#[cfg(test)]
fn gradients_in_slices(
    path: KernelPath,
    step: &MemberStep,
    member: &Member,
    rows: &[usize],
    slices: usize,
) -> Gradients {
    let net = PackedMember::pack(member);
    let mut batch = Batch::default();
    let mut ws = vec![Workspace::default()];
    prepare(path, step, &net, rows, &mut batch);
    let cuts = bounds(batch.rows, slices, 6);
    let crew = Crew::new(1);
    run_pieces(
        row_pieces(&net, &mut batch, &cuts),
        &mut ws,
        &crew,
        &|p, ws| rows_piece(path, step, p, ws),
    );
    run_pieces(
        gradient_pieces(&net, &mut batch, slices),
        &mut ws,
        &crew,
        &|p, ws| gradient_piece(path, p, ws),
    );
    Gradients {
        weights: net
            .layers
            .iter()
            .zip(&batch.grad_w)
            .map(|(l, g)| l.unpad(g.as_slice()))
            .collect(),
        biases: net
            .layers
            .iter()
            .zip(&batch.grad_b)
            .map(|(l, g)| g[..l.outputs].to_vec())
            .collect(),
        bounds: batch.bound_grads,
    }
}

#[cfg(test)]
mod tests {
    use super::super::{gradients_both_ways, initial_weights, MemberStep, NormalizedRows};
    use super::*;
    use crate::control::{modal::ModalController, Mode};
    use crate::pets::dataset::{Dataset, DatasetBuilder, Normalizer};
    use crate::pets::model::{Loss, TrainConfig};
    use crate::scenario::Scenario;
    use rand::{Rng, SeedableRng};

    fn close(kernel: &[f32], dfdx: &[f32], what: &str) {
        assert_eq!(kernel.len(), dfdx.len(), "{what}");
        let scale = dfdx.iter().fold(1e-12f32, |m, v| m.max(v.abs()));
        for (i, (a, b)) in kernel.iter().zip(dfdx).enumerate() {
            assert!(
                (a - b).abs() <= 2e-5 * scale,
                "{what}[{i}]: kernel {a} vs dfdx {b} (largest {scale})"
            );
        }
    }

    /// What both gradient tests step on: flight data and its normalizers, a small member
    /// (random weights and biases from `seed`), log-variance bounds tight enough that both soft
    /// limits bend, and 37 of the rows (slices of 6-row groups then end inside a group).
    struct Fixture {
        data: Dataset,
        normalized: NormalizedRows,
        member: Member,
        max_lv: Vec<f32>,
        min_lv: Vec<f32>,
        rows: Vec<usize>,
    }

    impl Fixture {
        /// Adam's first step on the fixture with `cfg`.
        fn step<'a>(&'a self, cfg: &'a TrainConfig) -> MemberStep<'a> {
            MemberStep {
                data: &self.data,
                normalized: &self.normalized,
                max_lv: &self.max_lv,
                min_lv: &self.min_lv,
                cfg,
                t: 1,
            }
        }
    }

    fn fixture(seed: u64) -> Fixture {
        let mut s = Scenario::embedded_default();
        s.episode.duration_s = 2.0;
        let mut builder = DatasetBuilder::new(&s);
        let mut controller = ModalController::new(&s, Mode::Pid);
        builder
            .fly(&s, &mut controller, 7..8, &|_, _| Vec::new(), &mut || {})
            .unwrap();
        let data = builder.finish();
        let (sd, ad) = (data.header.state_dim, data.header.action_dim);
        let norms = [
            Normalizer::fit(&data.states, sd),
            Normalizer::fit(&data.actions, ad),
            Normalizer::fit(&data.deltas, sd),
        ];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let member = Member {
            layers: initial_weights(&[sd + ad, 40, 24, 2 * sd], &mut rng)
                .into_iter()
                .map(|(inputs, outputs, weights)| Layer {
                    inputs,
                    outputs,
                    weights,
                    bias: (0..outputs).map(|_| rng.random_range(-0.2..0.2)).collect(),
                })
                .collect(),
        };
        let max_lv: Vec<f32> = (0..sd).map(|j| 0.2 + 0.05 * (j % 7) as f32).collect();
        let min_lv: Vec<f32> = (0..sd).map(|j| -0.8 - 0.1 * (j % 5) as f32).collect();
        let rows: Vec<usize> = (0..data.len()).step_by(3).take(37).collect();
        Fixture {
            normalized: NormalizedRows::new(&data, [&norms[0], &norms[1], &norms[2]]),
            data,
            member,
            max_lv,
            min_lv,
            rows,
        }
    }

    /// A batch cut into slices of rows, and the weights' gradients into slices of theirs, gives
    /// every gradient's bits as one piece does: what lets a step spread members over threads
    /// piece by piece without changing a model.
    #[test]
    fn slices_of_rows_give_the_same_gradient_bits() {
        let f = fixture(5);
        let (member, rows) = (&f.member, &f.rows);
        let bits = |v: &[Vec<f32>]| -> Vec<Vec<u32>> {
            v.iter()
                .map(|x| x.iter().map(|f| f.to_bits()).collect())
                .collect()
        };
        for loss in [Loss::Nll, Loss::Mse] {
            let cfg = TrainConfig {
                loss,
                ..TrainConfig::default()
            };
            let step = f.step(&cfg);
            for path in KernelPath::supported_paths() {
                let one = gradients_in_slices(path, &step, member, rows, 1);
                for slices in [2, 3, 7] {
                    let cut = gradients_in_slices(path, &step, member, rows, slices);
                    let what = format!("{loss:?}, {}, {slices} slices", path.name());
                    assert_eq!(bits(&one.weights), bits(&cut.weights), "{what}: weights");
                    assert_eq!(bits(&one.biases), bits(&cut.biases), "{what}: biases");
                    let bounds = |g: &Gradients| g.bounds.clone().map(|b| bits(&b));
                    assert_eq!(bounds(&one), bounds(&cut), "{what}: bounds");
                }
            }
        }
    }

    /// The written-out backward pass against dfdx's autograd: the same gradients (to float
    /// rounding) for every weight, bias and log-variance bound, on flight data, both losses,
    /// with bounds tight enough that both soft limits bend the log-variance.
    #[test]
    fn gradients_agree_with_dfdx() {
        let f = fixture(3);
        let (member, rows) = (&f.member, &f.rows);
        for loss in [Loss::Nll, Loss::Mse] {
            let cfg = TrainConfig {
                loss,
                ..TrainConfig::default()
            };
            let step = f.step(&cfg);
            let (kernel, dfdx) = gradients_both_ways(&step, member, rows);
            for (k, (a, b)) in kernel.weights.iter().zip(&dfdx.weights).enumerate() {
                close(a, b, &format!("{loss:?} layer {k} weights"));
            }
            for (k, (a, b)) in kernel.biases.iter().zip(&dfdx.biases).enumerate() {
                close(a, b, &format!("{loss:?} layer {k} bias"));
            }
            match (&kernel.bounds, &dfdx.bounds) {
                (Some([kh, kl]), Some([dh, dl])) => {
                    close(kh, dh, "upper bound");
                    close(kl, dl, "lower bound");
                }
                (None, None) => assert_eq!(loss, Loss::Mse),
                _ => panic!("{loss:?}: one trainer has bound gradients, the other not"),
            }
        }
    }

    /// The validation's terms, summed in order, are the bits of the one loop that computed
    /// and summed them value by value (before the terms were vectorized), on every path this
    /// CPU runs, with outputs beyond both bounds.
    #[test]
    fn the_validation_terms_sum_to_the_bits_of_the_plain_loop() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let (rows, s, stride) = (37, 45, 96);
        let out: Vec<f32> = (0..rows * stride)
            .map(|_| rng.random_range(-12.0..12.0))
            .collect();
        let y: Vec<f32> = (0..rows * s).map(|_| rng.random_range(-3.0..3.0)).collect();
        let max_lv: Vec<f32> = (0..s).map(|_| rng.random_range(-1.0..1.0)).collect();
        let min_lv: Vec<f32> = (0..s).map(|_| rng.random_range(-9.0..-5.0)).collect();
        let (mut mse, mut nll) = (0.0f32, 0.0f32);
        for r in 0..rows {
            for j in 0..s {
                let d = out[r * stride + j] - y[r * s + j];
                let (lv, _, _) =
                    super::super::pieces::bounded(out[r * stride + s + j], max_lv[j], min_lv[j]);
                mse += d * d;
                nll +=
                    0.5 * (d * d * crate::nn::fastmath::exp(-lv) + lv + std::f32::consts::TAU.ln());
            }
        }
        for path in KernelPath::ALL.into_iter().filter(|p| p.supported()) {
            let mut terms = [Vec::new(), Vec::new()];
            let bounds = [&max_lv[..], &min_lv[..]];
            let (m, n) = validation_sums(path, &out, stride, &y, bounds, &mut terms);
            assert_eq!(m.to_bits(), mse.to_bits(), "{}: {m} vs {mse}", path.name());
            assert_eq!(n.to_bits(), nll.to_bits(), "{}: {n} vs {nll}", path.name());
        }
    }
}
