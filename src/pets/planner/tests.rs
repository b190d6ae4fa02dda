//! The planner's tests.

#[test]
fn the_model_attachment_reads_back_bit_for_bit() {
    let model = Ensemble::random(45, 12, 3, true, &[64], 2, 9);
    let a = ModelAttachment::new(&model, &PlannerConfig::default());
    let back = ModelAttachment::from_bytes(&a.to_bytes()).unwrap();
    let bits = |m: &Ensemble| -> Vec<u32> {
        m.members
            .iter()
            .flat_map(|m| &m.layers)
            .flat_map(|l| l.weights.iter().chain(&l.bias))
            .map(|x| x.to_bits())
            .collect()
    };
    assert_eq!(bits(back.model.as_ref().unwrap()), bits(&model));
    assert_eq!(back.planner, a.planner);
    assert!(back.engine.is_some());
    // The simulator's: no model written (the scenario is the model), the settings the same.
    let oracle = ModelAttachment::simulator(&PlannerConfig::default());
    let bytes = oracle.to_bytes();
    assert!(!String::from_utf8_lossy(&bytes).contains("\"model\""));
    let back = ModelAttachment::from_bytes(&bytes).unwrap();
    assert!(back.model.is_none());
    assert_eq!(back.planner, oracle.planner);
    assert_eq!(back.engine.unwrap().kernel, "simulator");
}
use super::*;

/// The chosen action and expected return of a few plans, as bits.
fn plan_bits(
    model: &Ensemble,
    cfg: &PlannerConfig,
    kernel: KernelPath,
    threads: usize,
) -> Vec<u32> {
    let s = Scenario::embedded_default();
    let mut mpc = MpcController::new(&s, model.clone(), cfg.clone()).unwrap();
    mpc.set_kernel(kernel).unwrap();
    mpc.set_threads(threads);
    let state = crate::sim::Simulation::new(&s, 3).unwrap().true_state();
    let mut out = Vec::new();
    for goal in [Vec3::new(3.0, -2.0, 3.0), Vec3::new(-1.0, 1.0, 2.0)] {
        let action = mpc.plan(&state, goal);
        out.extend(action.map(f32::to_bits));
        out.push(mpc.last_best_return().to_bits());
    }
    out
}

/// With no spread the corrections stay zero, so the MPC on the PID base flies the PID
/// team's sticks exactly, step after step (integrators, reference and all); with a spread
/// it flies something else.
#[test]
fn corrections_with_no_spread_fly_the_pid_team_exactly() {
    let s = Scenario::embedded_default();
    let model = Ensemble::random(45, 12, 3, true, &[32], 2, 4);
    let fly = |tilt: f32| {
        let cfg = PlannerConfig {
            residual: Some(ResidualSpread {
                tilt,
                throttle: tilt,
            }),
            sequences: 8,
            elites: 2,
            particles: 2,
            ..PlannerConfig::for_scenario(&s, 7)
        };
        let mpc = MpcController::new(&s, model.clone(), cfg).unwrap();
        let pid = TeamController::new(&s);
        let mut sims = [
            crate::sim::Simulation::new(&s, 11).unwrap(),
            crate::sim::Simulation::new(&s, 11).unwrap(),
        ];
        let mut controllers: [Box<dyn Controller>; 2] = [Box::new(mpc), Box::new(pid)];
        let goal = Vec3::new(2.0, -1.0, 2.5);
        let mut sticks = vec![vec![Stick::from_array([0.0; 4]); 3]; 2];
        let mut same = true;
        for _ in 0..40 {
            for k in 0..2 {
                let state = sims[k].true_state();
                controllers[k].act(&state, goal, &mut sticks[k]);
                sims[k].step_control(&sticks[k]).unwrap();
            }
            let bits = |v: &[Stick]| -> Vec<u32> {
                v.iter()
                    .flat_map(|s| s.to_array().map(f32::to_bits))
                    .collect()
            };
            same &= bits(&sticks[0]) == bits(&sticks[1]);
        }
        same
    };
    assert!(fly(0.0), "no spread: the PID team's sticks");
    assert!(!fly(0.1), "a spread: corrections");
}

/// Colored noise has unit variance; β = 2 makes neighbours alike, β = 0 leaves them
/// independent; the same seed gives the same draws.
#[test]
fn colored_noise_has_unit_variance_and_the_asked_correlation() {
    let stats = |beta: f32, n: usize| {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (mut var, mut lag1, mut count) = (0.0f64, 0.0f64, 0.0f64);
        for _ in 0..4000 {
            let x = colored_noise(n, beta, &mut rng);
            assert_eq!(x.len(), n);
            var += x.iter().map(|v| (*v as f64).powi(2)).sum::<f64>() / n as f64;
            lag1 += x.windows(2).map(|w| w[0] as f64 * w[1] as f64).sum::<f64>() / (n - 1) as f64;
            count += 1.0;
        }
        (var / count, lag1 / count)
    };
    for n in [7, 8, 30] {
        let (var, lag1) = stats(2.0, n);
        assert!((var - 1.0).abs() < 0.1, "β 2, n {n}: variance {var}");
        assert!(lag1 > 0.5, "β 2, n {n}: lag-1 correlation {lag1}");
        let (var, lag1) = stats(0.0, n);
        assert!((var - 1.0).abs() < 0.05, "β 0, n {n}: variance {var}");
        assert!(lag1.abs() < 0.05, "β 0, n {n}: lag-1 correlation {lag1}");
    }
    let draw = || colored_noise(9, 2.0, &mut ChaCha8Rng::seed_from_u64(3));
    assert_eq!(draw(), draw());
}

/// With common random numbers the same sequence twice in a population gets the same
/// return, in every iteration; without, each row has its own draws.
#[test]
fn common_random_numbers_give_every_sequence_the_same_noise() {
    let s = Scenario::embedded_default();
    let model = Ensemble::random(45, 12, 3, true, &[24], 3, 2);
    let state = crate::sim::Simulation::new(&s, 3).unwrap().true_state();
    let goal = Vec3::new(2.0, 1.0, 2.5);
    let returns = |common_noise: bool| {
        let cfg = PlannerConfig {
            common_noise,
            horizon: 6,
            particles: 4,
            ..PlannerConfig::default()
        };
        let mut mpc = MpcController::new(&s, model.clone(), cfg).unwrap();
        let targets = mpc.targets(&state, goal);
        let seq = [[0.1f32, -0.2, 0.0, 0.05]; 6];
        let seqs: Vec<[f32; 4]> = seq.iter().chain(seq.iter()).copied().collect();
        let a = mpc.evaluate(&state.to_vector(), &targets, &seqs, 2, 0);
        let b = mpc.evaluate(&state.to_vector(), &targets, &seqs, 2, 1);
        (a, b)
    };
    let (a, b) = returns(true);
    assert_eq!(a[0].to_bits(), a[1].to_bits());
    assert_eq!(a, b, "the same noise in every iteration");
    let (a, _) = returns(false);
    assert_ne!(a[0].to_bits(), a[1].to_bits());
}

/// iCEM on corrections with the PID team injected: with no spread it flies the PID team's
/// sticks exactly; with a spread, its plan's expected return is never below the PID's own
/// under the model, and the diagnostics say when the PID's closed loop won.
#[test]
fn icem_with_the_pid_injected_is_never_worse_than_the_pid_under_the_model() {
    let s = Scenario::embedded_default();
    let model = Ensemble::random(45, 12, 3, true, &[32], 2, 4);
    let cfg = |tilt: f32| PlannerConfig {
        optimizer: Optimizer::Icem,
        residual: Some(ResidualSpread {
            tilt,
            throttle: tilt,
        }),
        inject_base: true,
        horizon: 8,
        knot_steps: 3,
        sequences: 12,
        elites: 3,
        particles: 2,
        iterations: 3,
        ..PlannerConfig::for_scenario(&s, 7)
    };
    let mut mpc = MpcController::new(&s, model.clone(), cfg(0.0)).unwrap();
    let mut pid = TeamController::new(&s);
    let mut sims = [
        crate::sim::Simulation::new(&s, 11).unwrap(),
        crate::sim::Simulation::new(&s, 11).unwrap(),
    ];
    let goal = Vec3::new(2.0, -1.0, 2.5);
    let mut sticks = vec![vec![Stick::from_array([0.0; 4]); 3]; 2];
    for _ in 0..20 {
        let state = sims[0].true_state();
        mpc.act(&state, goal, &mut sticks[0]);
        pid.act(&sims[1].true_state(), goal, &mut sticks[1]);
        let bits = |v: &[Stick]| -> Vec<u32> {
            v.iter()
                .flat_map(|s| s.to_array().map(f32::to_bits))
                .collect()
        };
        assert_eq!(bits(&sticks[0]), bits(&sticks[1]));
        for k in 0..2 {
            sims[k].step_control(&sticks[k]).unwrap();
        }
    }
    let mut mpc = MpcController::new(&s, model, cfg(0.3)).unwrap();
    let mut sim = crate::sim::Simulation::new(&s, 11).unwrap();
    let (mut won, mut lost) = (0, 0);
    for _ in 0..15 {
        let state = sim.true_state();
        let mut actions = vec![Stick::from_array([0.0; 4]); 3];
        mpc.act(&state, goal, &mut actions);
        let d = mpc.diagnostics();
        let base = d["base_return"].as_f64().expect("the PID's return") as f32;
        assert!(
            mpc.last_best_return() >= base,
            "{} < {base}",
            mpc.last_best_return()
        );
        if d["base_won"] == true {
            assert_eq!(mpc.last_best_return(), base);
            won += 1;
        } else {
            lost += 1;
        }
        sim.step_control(&actions).unwrap();
    }
    assert!(lost > 0, "a spread finds something ({won} won)");
}

#[test]
fn a_reference_leads_from_the_payload_to_the_goal_within_its_limits() {
    let s = Scenario::embedded_default();
    let model = Ensemble::random(45, 12, 3, true, &[16], 2, 1);
    let cfg = PlannerConfig {
        horizon: 40,
        reference: Some(ReferenceLimits {
            speed_m_s: 1.0,
            accel_m_s2: 0.4,
        }),
        ..PlannerConfig::default()
    };
    let mut mpc = MpcController::new(&s, model.clone(), cfg.clone()).unwrap();
    let state = crate::sim::Simulation::new(&s, 3).unwrap().true_state();
    let start = state.payload.unwrap().position_m;
    let goal = start + Vec3::new(4.0, 0.0, 0.0);
    let targets = mpc.targets(&state, goal);
    // The next plan continues the same reference one step on, wherever the team is.
    let next = mpc.targets(
        &crate::sim::Simulation::new(&s, 4).unwrap().true_state(),
        goal,
    );
    assert_eq!(next[0], targets[1]);
    mpc.reset();
    assert_eq!(mpc.targets(&state, goal), targets);
    assert_eq!(targets.len(), 40);
    let dt = s.world.control_dt_s;
    let mut previous = start;
    for t in &targets {
        let step = t.distance(previous);
        assert!(step <= 1.0 * dt + 1e-4, "{step}");
        assert!(t.distance(goal) < previous.distance(goal) + 1e-4);
        previous = *t;
    }
    // 2 s at 0.4 m/s² from rest: 0.8 m along.
    assert!(
        (targets[39].x - start.x - 0.8).abs() < 0.1,
        "{:?}",
        targets[39]
    );
    // Without a reference every step scores against the goal.
    let mut plain = MpcController::new(&s, model.clone(), PlannerConfig::default()).unwrap();
    assert!(plain.targets(&state, goal).iter().all(|t| *t == goal));
    // Limits that are not positive are refused with a reason.
    let bad = PlannerConfig {
        reference: Some(ReferenceLimits {
            speed_m_s: 0.0,
            accel_m_s2: 0.4,
        }),
        ..cfg
    };
    let err = MpcController::new(&s, model, bad)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("reference"), "{err}");
}

#[test]
fn the_integral_moves_the_aim_only_near_the_goal_and_within_its_limit() {
    let s = Scenario::embedded_default();
    let model = Ensemble::random(45, 12, 3, true, &[16], 2, 1);
    let cfg = PlannerConfig {
        horizon: 3,
        integral: Some(IntegralGain {
            ki: 0.5,
            limit_m: 0.3,
        }),
        ..PlannerConfig::default()
    };
    let mut mpc = MpcController::new(&s, model, cfg).unwrap();
    let state = crate::sim::Simulation::new(&s, 3).unwrap().true_state();
    let at = state.payload.unwrap().position_m;
    // Far from the goal: no correction, the aim is the goal.
    let far = at + Vec3::new(4.0, 0.0, 0.0);
    assert!(mpc.targets(&state, far).iter().all(|t| *t == far));
    // Near it: the aim moves past the goal, away from the payload, up to the limit.
    let near = at + Vec3::new(0.5, 0.0, 0.0);
    for _ in 0..200 {
        mpc.targets(&state, near);
    }
    let aim = mpc.targets(&state, near)[0];
    assert!(
        (aim - near - Vec3::new(0.3, 0.0, 0.0)).length() < 1e-5,
        "{aim:?}"
    );
    mpc.reset();
    assert_eq!(
        mpc.targets(&state, near)[0].x,
        near.x + 0.5 * 0.5 * s.world.control_dt_s
    );
}

#[test]
fn plans_are_the_same_bits_on_every_thread_count_and_kernel_path() {
    // Odd sizes: tiles, row groups and vector widths all have remainders.
    let model = Ensemble::random(45, 12, 3, true, &[40, 24], 3, 11);
    for (optimizer, propagation, version) in [
        (Optimizer::Cem, Propagation::TsInf, 3),
        (Optimizer::Cem, Propagation::Ts1, 3),
        (Optimizer::Random, Propagation::TsInf, 3),
        (Optimizer::Cem, Propagation::Ts1, 4),
        (Optimizer::Icem, Propagation::TsInf, 4),
        (Optimizer::Cem, Propagation::TsInf, 5),
        (Optimizer::Icem, Propagation::Ts1, 5),
    ] {
        let cfg = PlannerConfig {
            optimizer,
            propagation,
            version,
            horizon: 4,
            sequences: 37,
            particles: 5,
            elites: 6,
            iterations: 2,
            knot_steps: if optimizer == Optimizer::Icem { 2 } else { 1 },
            ..PlannerConfig::default()
        };
        let reference = plan_bits(&model, &cfg, KernelPath::Scalar, 1);
        for kernel in KernelPath::supported_paths() {
            for threads in [1, 2, 4] {
                assert_eq!(
                    plan_bits(&model, &cfg, kernel, threads),
                    reference,
                    "{optimizer:?} {propagation:?} on {} with {threads} threads",
                    kernel.name()
                );
            }
        }
    }
}

/// bf16 plans on AMX: the same bits for 1, 2 and 4 threads, near the f32 plans; where the
/// CPU has no AMX the planner is refused, naming it.
#[test]
fn bf16_plans_are_the_same_bits_on_every_thread_count_where_amx_runs() {
    let model = Ensemble::random(45, 12, 3, true, &[40, 24], 3, 11);
    let cfg = PlannerConfig {
        horizon: 4,
        sequences: 37,
        particles: 5,
        elites: 6,
        iterations: 2,
        precision: Precision::Bf16,
        ..PlannerConfig::default()
    };
    let s = Scenario::embedded_default();
    if !amx::available() {
        let err = MpcController::new(&s, model, cfg)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("AMX"), "{err}");
        return;
    }
    let reference = plan_bits(&model, &cfg, KernelPath::widest(), 1);
    for threads in [2, 4] {
        assert_eq!(
            plan_bits(&model, &cfg, KernelPath::widest(), threads),
            reference
        );
    }
    let f32_plan = plan_bits(
        &model,
        &PlannerConfig {
            precision: Precision::F32,
            ..cfg.clone()
        },
        KernelPath::widest(),
        1,
    );
    assert_ne!(f32_plan, reference, "bf16 computed in f32?");
}

#[test]
fn a_deadline_cuts_cem_short_and_a_recorded_count_overrides_it() {
    let s = Scenario::embedded_default();
    let model = Ensemble::random(45, 12, 3, true, &[16], 2, 5);
    let cfg = PlannerConfig {
        horizon: 3,
        sequences: 8,
        particles: 2,
        elites: 2,
        iterations: 4,
        ..PlannerConfig::default()
    };
    let state = crate::sim::Simulation::new(&s, 3).unwrap().true_state();
    let goal = Vec3::new(1.0, 0.0, 2.0);
    let iterations = |mpc: &MpcController| mpc.diagnostics()["iterations"].as_u64();
    // Without a deadline every iteration runs.
    let mut full = MpcController::new(&s, model.clone(), cfg.clone()).unwrap();
    let full_action = full.plan(&state, goal);
    assert_eq!(iterations(&full), Some(4));
    // A deadline already spent after the first iteration: one iteration.
    let mut live = MpcController::new(
        &s,
        model.clone(),
        PlannerConfig {
            deadline_s: Some(0.0),
            ..cfg.clone()
        },
    )
    .unwrap();
    live.plan(&state, goal);
    assert_eq!(iterations(&live), Some(1));
    // Told that the step ran four, the same planner runs four despite its deadline, and
    // makes the plan of the planner without one — also when a replayed switch into MPC
    // resets it after the count was given (the order `replay` calls them in).
    live.follow_recorded(&serde_json::json!({ "iterations": 4 }));
    live.reset();
    let replayed = live.plan(&state, goal);
    assert_eq!(iterations(&live), Some(4));
    assert_eq!(replayed.map(f32::to_bits), full_action.map(f32::to_bits));
}

#[test]
fn a_plan_of_another_planner_version_is_refused_with_the_reason() {
    let model = Ensemble::random(45, 12, 3, true, &[8], 1, 1);
    let cfg = PlannerConfig {
        version: 1,
        ..PlannerConfig::default()
    };
    let err = MpcController::new(&Scenario::embedded_default(), model, cfg)
        .err()
        .expect("version 1 refused")
        .to_string();
    assert!(err.contains("planner version 1"), "{err}");
}

#[test]
fn recorded_settings_without_a_version_read_as_version_1() {
    let mut json = serde_json::to_value(PlannerConfig::default()).unwrap();
    json.as_object_mut().unwrap().remove("version");
    let cfg: PlannerConfig = serde_json::from_value(json).unwrap();
    assert_eq!(cfg.version, 1);
    assert_eq!(PlannerConfig::default().version, DEFAULT_PLANNER_VERSION);
}

/// The observer's estimate is the smoothed part of each velocity change the model did not
/// predict: a payload sped up by 0.01 m/s per step more than the model says converges to
/// 0.01 there and 0 elsewhere (positions are never estimated); a reset forgets it; and the
/// push reaches the rollouts (the same plan call scores differently with it).
#[test]
fn the_observer_estimates_the_unpredicted_push_and_the_rollouts_feel_it() {
    let s = Scenario::embedded_default();
    let dim = crate::sim::state::state_dim(3, true);
    let mut delta = vec![0.0f32; dim];
    let payload_vx = 3 * crate::sim::state::DRONE_STATE_DIM + 3;
    delta[payload_vx] = 0.002; // what the model expects per step
    let model = Ensemble::constant(&delta);
    let cfg = PlannerConfig {
        disturbance: Some(DisturbanceObserver {
            gain: 0.2,
            hold_s: 0.0,
        }),
        sequences: 8,
        elites: 2,
        particles: 2,
        horizon: 5,
        sample_noise: false,
        ..PlannerConfig::for_scenario(&s, 7)
    };
    let mut mpc = MpcController::new(&s, model, cfg).unwrap();
    let start = crate::sim::Simulation::new(&s, 3).unwrap().true_state();
    let goal = Vec3::new(1.0, 0.0, 2.5);
    let mut sticks = vec![Stick::from_array([0.0; 4]); 3];
    let mut state = start.clone();
    for _ in 0..60 {
        mpc.act(&state, goal, &mut sticks);
        // The world: the payload gains 0.012 m/s per step, the rest stands still.
        state.payload.as_mut().unwrap().velocity_m_s.x += 0.012;
    }
    let o = mpc.observer.as_ref().unwrap();
    let e = o.estimate();
    assert!((e[payload_vx] - 0.01).abs() < 1e-4, "{}", e[payload_vx]);
    for (j, v) in e.iter().enumerate() {
        if j != payload_vx {
            assert!(v.abs() < 1e-6, "value {j}: {v}");
        }
    }
    let accel = o.payload_accel_m_s2(s.world.control_dt_s).unwrap();
    assert!((accel[0] - 0.2).abs() < 2e-3, "{accel:?}");
    // The same plan, with and without the push in the rollouts.
    let plan = |mpc: &mut MpcController| {
        mpc.plans = 0;
        mpc.rng = ChaCha8Rng::seed_from_u64(1);
        mpc.mean = vec![[0.0; 4]; 5];
        mpc.plan(&start, goal);
        mpc.last_best_return()
    };
    let pushed = plan(&mut mpc);
    mpc.observer.as_mut().unwrap().reset();
    assert!(mpc
        .observer
        .as_ref()
        .unwrap()
        .estimate()
        .iter()
        .all(|v| *v == 0.0));
    let calm = plan(&mut mpc);
    assert_ne!(pushed.to_bits(), calm.to_bits());
}

/// With the observer, a flight's sticks are the same bits on every kernel path and thread
/// count (the one-step predictions it takes its residuals from included); the oracle takes
/// its residuals from the simulator.
#[test]
fn observed_flights_are_the_same_bits_on_every_kernel_path() {
    // The reward as it was before the swing planner's terms (with them the injected PID wins
    // all six calm and pushed plans alike, and the pushes cannot show).
    let s = Scenario::embedded_default()
        .with_overrides(&[
            "reward.precision_weight=1.0".into(),
            "reward.precision_radius_m=1.0".into(),
            "reward.pendulum_weight=0.0".into(),
            "reward.pendulum_rate_weight=0.0".into(),
            "reward.pendulum_excess_weight=0.0".into(),
            "reward.pendulum_limit_deg=90.0".into(),
            "reward.approach_weight=0.0".into(),
            "reward.terminal_weight=0.0".into(),
        ])
        .unwrap();
    let model = Ensemble::random(45, 12, 3, true, &[24], 3, 5);
    let cfg = PlannerConfig {
        disturbance: Some(DisturbanceObserver {
            gain: 0.1,
            hold_s: 2.0,
        }),
        optimizer: Optimizer::Icem,
        sequences: 9,
        elites: 3,
        particles: 3,
        horizon: 4,
        knot_steps: 2,
        inject_base: true,
        ..PlannerConfig::for_scenario(&s, 3)
    };
    // Six steps of a gusty flight with noisy sensors; the sticks' bits.
    let fly_six = |mpc: &mut MpcController| -> Vec<u32> {
        let mut sim = crate::sim::Simulation::new(&s, 5).unwrap();
        let mut sticks = vec![Stick::from_array([0.0; 4]); 3];
        let mut bits = Vec::new();
        for _ in 0..6 {
            mpc.act(&sim.observe(), Vec3::new(2.0, 1.0, 2.5), &mut sticks);
            bits.extend(sticks.iter().flat_map(|s| s.to_array().map(f32::to_bits)));
            if sim.step_control(&sticks).unwrap().is_some() {
                break;
            }
        }
        bits
    };
    let fly = |kernel: KernelPath, threads: usize| -> Vec<u32> {
        let mut mpc = MpcController::new(&s, model.clone(), cfg.clone()).unwrap();
        mpc.set_kernel(kernel).unwrap();
        mpc.set_threads(threads);
        fly_six(&mut mpc)
    };
    let reference = fly(KernelPath::Scalar, 1);
    for kernel in KernelPath::supported_paths() {
        for threads in [1, 2] {
            assert_eq!(
                fly(kernel, threads),
                reference,
                "{} ×{threads}",
                kernel.name()
            );
        }
    }
    // The oracle plans in the calm mean world and takes its residuals from the simulator's
    // own one-step prediction: the gusts it was not told of make its plans lean.
    let oracle_cfg = PlannerConfig {
        particles: 1,
        sample_noise: false,
        ..cfg.clone()
    };
    let fly_oracle = |cfg: &PlannerConfig| -> (Vec<u32>, Option<serde_json::Value>) {
        let mut mpc = MpcController::with_simulator(&s, cfg.clone()).unwrap();
        let bits = fly_six(&mut mpc);
        let push = mpc.diagnostics().get("payload_disturbance_m_s2").cloned();
        (bits, push)
    };
    let (observed, push) = fly_oracle(&oracle_cfg);
    assert_eq!(
        fly_oracle(&oracle_cfg).0,
        observed,
        "the oracle's observer is deterministic"
    );
    let push: Vec<f32> =
        serde_json::from_value(push.expect("the oracle reports its push")).unwrap();
    assert!(push.iter().any(|v| *v != 0.0 && v.is_finite()), "{push:?}");
    let calm = fly_oracle(&PlannerConfig {
        disturbance: None,
        ..oracle_cfg.clone()
    });
    assert_ne!(calm.0, observed, "the pushes change the oracle's plans");
}

/// A planned reference's weight on its distance from the PID's own profile: heavy enough, no
/// sampled sequence is worth its cost and the PID's profile is flown (the injected sequence
/// wins every plan); without it, the search's sequences win; without a planned reference the
/// weight is refused.
#[test]
fn a_heavy_reference_weight_flies_the_pids_own_profile() {
    let s = Scenario::embedded_default();
    let model = Ensemble::random(45, 12, 3, true, &[24], 2, 9);
    let cfg = |weight: f32| PlannerConfig {
        optimizer: Optimizer::Icem,
        reference_plan: Some(ReferencePlan {
            spread_m_s2: 0.5,
            vertical_spread_m_s2: 0.25,
            max_accel_m_s2: 2.0,
            max_speed_m_s: 2.0,
        }),
        reference_weight: weight,
        residual: None,
        inject_base: true,
        sample_noise: false,
        horizon: 8,
        knot_steps: 2,
        sequences: 12,
        elites: 3,
        particles: 2,
        iterations: 2,
        ..PlannerConfig::for_scenario(&s, 3)
    };
    let base_wins = |weight: f32| -> usize {
        let mut mpc = MpcController::new(&s, model.clone(), cfg(weight)).unwrap();
        let mut sim = crate::sim::Simulation::new(&s, 4).unwrap();
        let mut sticks = vec![Stick::from_array([0.0; 4]); 3];
        let mut won = 0;
        for _ in 0..8 {
            mpc.act(&sim.true_state(), Vec3::new(2.0, -1.0, 2.5), &mut sticks);
            won += usize::from(mpc.diagnostics()["base_won"] == true);
            sim.step_control(&sticks).unwrap();
        }
        won
    };
    assert_eq!(base_wins(1e6), 8);
    assert!(base_wins(0.0) < 8, "the search's sequences never won");
    let refused = MpcController::new(
        &s,
        model.clone(),
        PlannerConfig {
            reference_plan: None,
            ..cfg(1.0)
        },
    );
    assert!(refused.is_err_and(|e| e.to_string().contains("planned reference")));
}

/// Near the goal the rollouts stop at the near-goal horizon: far from it, or with the whole
/// horizon as the near one, the plans are the bits of a planner without it; within the radius
/// they differ (learned model and oracle), the same bits on every path and thread count; a
/// near horizon of 0 or past the horizon is refused.
#[test]
fn a_near_goal_horizon_shortens_the_rollouts_only_near_the_goal() {
    let model = Ensemble::random(45, 12, 3, true, &[24], 3, 11);
    let base = small_icem();
    let near = |radius_m: f32, horizon: usize| PlannerConfig {
        near_goal: Some(NearGoalHorizon { radius_m, horizon }),
        ..base.clone()
    };
    // `plan_bits` plans from the payload at rest at (0, 0, 2) for a goal 3.7 m away, then
    // for one 1.4 m away: four action values and the return each.
    let without = plan_bits(&model, &base, KernelPath::Scalar, 1);
    assert_eq!(
        plan_bits(&model, &near(0.5, 3), KernelPath::Scalar, 1),
        without
    );
    assert_eq!(
        plan_bits(&model, &near(100.0, 6), KernelPath::Scalar, 1),
        without
    );
    let mixed = plan_bits(&model, &near(2.0, 3), KernelPath::Scalar, 1);
    assert_eq!(
        mixed[..5],
        without[..5],
        "the far goal plans over the whole horizon"
    );
    assert_ne!(
        mixed[5..],
        without[5..],
        "the near goal plans over three steps"
    );
    for kernel in KernelPath::supported_paths() {
        for threads in [1, 2] {
            assert_eq!(
                plan_bits(&model, &near(2.0, 3), kernel, threads),
                mixed,
                "{} ×{threads}",
                kernel.name()
            );
        }
    }
    let s = Scenario::embedded_default();
    let oracle = |cfg: PlannerConfig| -> Vec<u32> {
        let mut mpc = MpcController::with_simulator(&s, small_oracle(cfg)).unwrap();
        let state = crate::sim::Simulation::new(&s, 3).unwrap().true_state();
        let action = mpc.plan(&state, Vec3::new(-1.0, 1.0, 2.0));
        action
            .iter()
            .chain([&mpc.last_best_return()])
            .map(|v| v.to_bits())
            .collect()
    };
    assert_ne!(
        oracle(near(2.0, 3)),
        oracle(base.clone()),
        "the oracle's rollouts too"
    );
    assert_eq!(oracle(near(0.5, 3)), oracle(base.clone()));
    for steps in [0, 7] {
        let refused = MpcController::new(&s, model.clone(), near(1.0, steps));
        assert!(
            refused.is_err_and(|e| e.to_string().contains("near-goal horizon")),
            "{steps} steps"
        );
    }
}

/// The lean limit: while the payload holds near the goal leaning (as in a steady wind) the
/// soft pendulum limit rises by the lean's angle, averaged step by step; far from the goal or
/// moving it learns nothing, and with nothing learned the plans are the bits of a planner
/// without it; a raised limit changes the plans where the excess cost binds (learned model and
/// oracle).
#[test]
fn the_lean_limit_rises_by_the_payloads_lean_while_it_holds() {
    let mut s = Scenario::embedded_default();
    s.reward.pendulum_excess_weight = 1000.0;
    s.reward.pendulum_limit_deg = 2.0;
    let model = Ensemble::random(45, 12, 3, true, &[24], 3, 11);
    let base = small_icem();
    let leaning = PlannerConfig {
        lean_limit: Some(LeanLimit { gain: 0.5 }),
        ..base.clone()
    };
    // The payload hanging 0.3 m aside of the drones' centroid, at rest: a lean of asin(x / len).
    let mut state = crate::sim::Simulation::new(&s, 3).unwrap().true_state();
    let n = state.drones.len() as f32;
    let centroid = state.drones.iter().map(|d| d.position_m).sum::<Vec3>() / n;
    let p = state.payload.as_mut().unwrap();
    p.position_m = centroid + Vec3::new(0.3, 0.0, -2.1);
    p.velocity_m_s = Vec3::ZERO;
    let down = p.position_m - centroid;
    let sin_lean = (down.x / down.length()) as f64;
    let at_goal = p.position_m;
    let shift = |mpc: &MpcController| mpc.diagnostics()["lean_limit_shift_deg"].as_f64().unwrap();
    let mut mpc = MpcController::new(&s, model.clone(), leaning.clone()).unwrap();
    mpc.plan(&state, at_goal + Vec3::new(5.0, 0.0, 0.0));
    assert_eq!(shift(&mpc), 0.0, "far from the goal: nothing learned");
    let mut moving = state.clone();
    moving.payload.as_mut().unwrap().velocity_m_s = Vec3::new(1.0, 0.0, 0.0);
    mpc.plan(&moving, at_goal);
    assert_eq!(shift(&mpc), 0.0, "moving: nothing learned");
    // After k holding plans the average is (1 − 0.5^k) of the lean's sine.
    for average in [0.5, 0.75] {
        mpc.plan(&state, at_goal);
        let want = (average * sin_lean).asin().to_degrees();
        assert!(
            (shift(&mpc) - want).abs() < 1e-3,
            "{} vs {want}",
            shift(&mpc)
        );
    }
    mpc.reset();
    assert_eq!(shift(&mpc), 0.0, "a new episode starts level");
    // Plans: the same bits as without while nothing is learned, others once the limit rose.
    let plans = |cfg: &PlannerConfig, oracle: bool| -> Vec<u32> {
        let mut mpc = if oracle {
            MpcController::with_simulator(&s, small_oracle(cfg.clone())).unwrap()
        } else {
            MpcController::new(&s, model.clone(), cfg.clone()).unwrap()
        };
        let mut bits = Vec::new();
        for goal in [at_goal + Vec3::new(4.0, 0.0, 0.0), at_goal, at_goal] {
            let a = mpc.plan(&state, goal);
            bits.extend(a.map(f32::to_bits));
            bits.push(mpc.last_best_return().to_bits());
        }
        bits
    };
    for oracle in [false, true] {
        let (with, without) = (plans(&leaning, oracle), plans(&base, oracle));
        assert_eq!(
            with[..5],
            without[..5],
            "oracle {oracle}: nothing learned yet"
        );
        assert_ne!(
            with[5..],
            without[5..],
            "oracle {oracle}: the raised limit plans otherwise"
        );
    }
    let refused = MpcController::new(
        &s,
        model.clone(),
        PlannerConfig {
            lean_limit: Some(LeanLimit { gain: 0.0 }),
            ..base.clone()
        },
    );
    assert!(refused.is_err_and(|e| e.to_string().contains("lean limit")));
}

/// A small iCEM planner for the hold tests: 17 sequences × 3 particles over 6 steps in knots of 2.
fn small_icem() -> PlannerConfig {
    PlannerConfig {
        optimizer: Optimizer::Icem,
        horizon: 6,
        knot_steps: 2,
        sequences: 17,
        particles: 3,
        elites: 4,
        iterations: 2,
        ..PlannerConfig::default()
    }
}

/// `cfg` for the oracle: one calm particle, 6 sequences.
fn small_oracle(cfg: PlannerConfig) -> PlannerConfig {
    PlannerConfig {
        particles: 1,
        sequences: 6,
        elites: 2,
        sample_noise: false,
        ..cfg
    }
}
