//! Behavior-π, the ensemble, determinism, checkpoints, resume and weight broadcasts.

mod common;

use common::{Learner, agent, fill, small_cfg};
use iob_agent::{
    ActorSource, Agent, Behavior, BehaviorPolicy, Mode, ReplayBuffer, SourcePolicy, TransitionRows,
    UpdateMetrics,
};
use iob_config::Algorithm;
use iob_env::{Environment, PointReach};
use rand::{Rng, SeedableRng};
use tch::Device;

fn random_obs(n: usize, seed: u64) -> Vec<Vec<f64>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| (0..4).map(|_| rng.random_range(-1.0..1.0)).collect())
        .collect()
}

fn updates(agent: &mut Agent, replay: &ReplayBuffer, n: usize) -> Vec<UpdateMetrics> {
    (0..n)
        .map(|_| agent.update(replay, replay.inserted()).unwrap())
        .collect()
}

#[test]
fn behavior_uses_the_guidance_at_rate_epsilon() {
    let mut cfg = small_cfg(Algorithm::Iob);
    cfg.random_steps = 0;
    let n = 4000;
    let obs = random_obs(n, 1);
    let mut a = agent(&cfg, 0);
    let acts = a.act_batch(&obs, Mode::Explore, 0).unwrap();
    let guided = acts.iter().filter(|x| x.guided.is_some()).count() as f64 / n as f64;
    let sd = (0.2f64 * 0.8 / n as f64).sqrt();
    assert!(
        (guided - 0.2).abs() < 4.0 * sd,
        "guided at rate {guided}, ε = 0.2 (±{:.4})",
        4.0 * sd
    );
    assert!(
        acts.iter()
            .all(|x| x.action.iter().all(|v| v.abs() <= 1.0) && x.source_mean.len() == 2)
    );

    // The standalone Behavior-π of an actor process, from broadcast weights, does the same.
    let weights = a.weights().unwrap();
    let mut actor =
        BehaviorPolicy::new(&cfg, 4, 2, vec![common::oracle_source()], Device::Cpu, 9).unwrap();
    actor.load_weights(&weights).unwrap();
    let b = actor.act(&obs, Mode::Explore, 10).unwrap();
    let guided_b = b.iter().filter(|x| x.guided.is_some()).count() as f64 / n as f64;
    assert!(
        (guided_b - 0.2).abs() < 4.0 * sd,
        "actor process guided at rate {guided_b}"
    );
    assert_eq!(
        actor.act(&obs[..5], Mode::Deterministic, 10).unwrap(),
        a.act_batch(&obs[..5], Mode::Deterministic, 0).unwrap()
    );

    // CUP never acts from the guidance; nor does IOB before guidance_start.
    cfg.algorithm = Algorithm::Cup;
    let acts = agent(&cfg, 0).act_batch(&obs, Mode::Explore, 0).unwrap();
    assert!(acts.iter().all(|x| x.guided.is_none()));
    cfg.algorithm = Algorithm::Iob;
    cfg.guidance_start = 1_000_000;
    let acts = agent(&cfg, 0).act_batch(&obs, Mode::Explore, 0).unwrap();
    assert!(acts.iter().all(|x| x.guided.is_none()));
}

#[test]
fn random_steps_act_uniformly_and_evaluation_is_deterministic() {
    let cfg = small_cfg(Algorithm::Sac);
    let mut a = agent(&cfg, 0);
    let obs = random_obs(2000, 2);
    let acts = a.act_batch(&obs, Mode::Explore, 0).unwrap();
    let mean_abs: f64 = acts.iter().map(|x| x.action[0].abs()).sum::<f64>() / 2000.0;
    assert!(
        (mean_abs - 0.5).abs() < 0.03,
        "uniform on [-1, 1] has E|a| = 0.5, got {mean_abs}"
    );
    let d1 = a.act_batch(&obs[..10], Mode::Deterministic, 0).unwrap();
    let d2 = a.act_batch(&obs[..10], Mode::Deterministic, 0).unwrap();
    assert_eq!(d1, d2);
    let p = a.policy_at(&obs[..10]).unwrap();
    for (i, d) in d1.iter().enumerate() {
        assert!(
            (d.action[0] - (p.mean[2 * i] as f64).tanh()).abs() < 1e-6,
            "deterministic action is tanh(mean)"
        );
    }
}

#[test]
fn ensemble_members_start_different_and_stay_different() {
    let cfg = small_cfg(Algorithm::Sac);
    let mut a = agent(&cfg, 3);
    let pairs = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)];
    let start: Vec<f64> = pairs
        .iter()
        .map(|&(i, j)| a.critic_member_distance(i, j))
        .collect();
    assert!(
        start.iter().all(|&d| d > 0.01),
        "members start different: {start:?}"
    );
    let mut replay = a.new_replay();
    fill(&mut a, &mut replay, 1000, 3);
    updates(&mut a, &replay, 200);
    let end: Vec<f64> = pairs
        .iter()
        .map(|&(i, j)| a.critic_member_distance(i, j))
        .collect();
    for (s, e) in start.iter().zip(&end) {
        assert!(
            *e > 0.5 * s,
            "members collapsed together: {start:?} -> {end:?}"
        );
    }
}

#[test]
fn same_seed_same_results_other_seed_other_results() {
    let cfg = small_cfg(Algorithm::Iob);
    let run = |seed: u64| {
        let mut a = agent(&cfg, seed);
        let mut replay = a.new_replay();
        fill(&mut a, &mut replay, 600, 5);
        let m = updates(&mut a, &replay, 15);
        let acts = a.act_batch(&random_obs(20, 4), Mode::Explore, replay.inserted());
        (m, acts.unwrap())
    };
    let (m1, acts1) = run(7);
    let (m2, acts2) = run(7);
    assert_eq!(m1, m2);
    assert_eq!(acts1, acts2);
    let (m3, _) = run(8);
    assert_ne!(m1, m3);
    assert!(
        m1.iter()
            .all(|m| m.guidance_fractions.len() == 2 && m.kl.is_some())
    );
}

#[test]
fn checkpoint_round_trip_gives_identical_actions() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = small_cfg(Algorithm::Iob);
    let mut a = agent(&cfg, 1);
    let mut replay = a.new_replay();
    fill(&mut a, &mut replay, 600, 1);
    updates(&mut a, &replay, 10);
    let obs = random_obs(32, 6);
    let ckpt = dir.path().join("agent.safetensors");
    a.save_checkpoint(&ckpt, &replay, false).unwrap();
    let mut b = agent(&cfg, 99);
    let mut b_replay = b.new_replay();
    assert_ne!(
        b.act_batch(&obs, Mode::Deterministic, 0).unwrap(),
        a.act_batch(&obs, Mode::Deterministic, 0).unwrap()
    );
    b.load_checkpoint(&ckpt, &mut b_replay).unwrap();
    assert_eq!(
        b.act_batch(&obs, Mode::Deterministic, 0).unwrap(),
        a.act_batch(&obs, Mode::Deterministic, 0).unwrap()
    );
    assert_eq!(b.updates(), 10);
    // Without its rows, the replay comes back empty but keeps counting env steps.
    assert_eq!((b_replay.len(), b_replay.inserted()), (0, 600));

    // An exported actor, reused as a source policy, outputs exactly the agent's policy.
    let exported = dir.path().join("actor.safetensors");
    a.export_actor(&exported).unwrap();
    let src = ActorSource::load(&exported, 4, 2, Device::Cpu).unwrap();
    let flat: Vec<f32> = obs.iter().flatten().map(|&x| x as f32).collect();
    assert_eq!(src.gaussian(&flat, 32).unwrap(), a.policy_at(&obs).unwrap());
}

#[test]
fn resuming_gives_the_same_next_updates_as_not_stopping() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("resume.safetensors");
    let cfg = small_cfg(Algorithm::Iob);
    let mut a = agent(&cfg, 2);
    let mut a_replay = a.new_replay();
    fill(&mut a, &mut a_replay, 700, 2);
    updates(&mut a, &a_replay, 12);
    a.save_checkpoint(&ckpt, &a_replay, true).unwrap();
    let continue_run = |agent: &mut Learner, replay: &mut ReplayBuffer| {
        // More environment steps (Behavior-π draws from the act stream) and updates.
        fill(agent, replay, 30, 77);
        let m = updates(agent, replay, 12);
        let acts = agent.act_batch(&random_obs(8, 3), Mode::Explore, replay.inserted());
        (m, acts.unwrap())
    };
    let uninterrupted = continue_run(&mut a, &mut a_replay);
    let mut b = agent(&cfg, 12345);
    let mut b_replay = b.new_replay();
    b.load_checkpoint(&ckpt, &mut b_replay).unwrap();
    assert_eq!((b_replay.len(), b_replay.inserted()), (700, 700));
    let resumed = continue_run(&mut b, &mut b_replay);
    assert_eq!(uninterrupted.0, resumed.0, "updates after resume differ");
    assert_eq!(uninterrupted.1, resumed.1, "actions after resume differ");
}

#[test]
fn mismatched_or_corrupt_checkpoints_are_refused_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("a.safetensors");
    let cfg = small_cfg(Algorithm::Iob);
    let mut a = agent(&cfg, 0);
    a.save_checkpoint(&ckpt, &a.new_replay(), false).unwrap();
    // Loading into an agent with its own empty replay; the errors are the agent's.
    let load = |agent: &mut Learner, path: &std::path::Path| {
        let mut replay = agent.new_replay();
        agent.load_checkpoint(path, &mut replay)
    };

    let mut wider = cfg.clone();
    wider.critic_hidden = vec![32, 32];
    let err = load(&mut agent(&wider, 0), &ckpt).unwrap_err().to_string();
    assert!(
        err.contains("critics [64, 64] x 4") && err.contains("[32, 32]"),
        "{err}"
    );

    let err = Behavior::new(&cfg, 3, 2, vec![common::oracle_source()], 0)
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("oracle") && err.contains("size 4"),
        "a source for another task is refused: {err}"
    );
    let err = {
        let src: Vec<Box<dyn SourcePolicy>> = vec![Box::new(iob_agent::RandomSource::new(5, 2))];
        let mut other_task = Learner::new(&cfg, 5, 2, src, 0).unwrap();
        load(&mut other_task, &ckpt).unwrap_err().to_string()
    };
    assert!(
        err.contains("observations of size 4") && err.contains("this task has 5"),
        "{err}"
    );

    let err = load(&mut agent(&small_cfg(Algorithm::Sac), 0), &ckpt)
        .unwrap_err()
        .to_string();
    assert!(err.contains("1 source policies"), "{err}");

    // A behaviour role of other transitions than the agent's is refused, acting or loading.
    let mut sac_behavior = Behavior::new(&small_cfg(Algorithm::Sac), 4, 2, Vec::new(), 0).unwrap();
    let err = sac_behavior
        .act(&a, &random_obs(2, 0), Mode::Explore, 0)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("(4, 2, 1)") && err.contains("(4, 2, 0)"),
        "{err}"
    );
    let mut replay = a.new_replay();
    let err = a
        .agent
        .load_checkpoint(&ckpt, &mut replay, &mut sac_behavior)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("(4, 2, 1)") && err.contains("(4, 2, 0)"),
        "{err}"
    );

    let bytes = std::fs::read(&ckpt).unwrap();
    let broken = dir.path().join("broken.safetensors");
    std::fs::write(&broken, &bytes[..bytes.len() / 2]).unwrap();
    let err = load(&mut agent(&cfg, 0), &broken).unwrap_err().to_string();
    assert!(err.contains("not a valid iob-checkpoint file"), "{err}");

    let actor_only = dir.path().join("actor.safetensors");
    a.export_actor(&actor_only).unwrap();
    let err = load(&mut agent(&cfg, 0), &actor_only)
        .unwrap_err()
        .to_string();
    assert!(err.contains("iob-actor"), "{err}");
    let err = ActorSource::load(&actor_only, 4, 3, Device::Cpu)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("actions of size 2"), "{err}");
}

#[test]
fn weights_carry_the_critics_and_refuse_other_shapes() {
    // Their wire encoding is tested in iob-transport (`weights`).
    let cfg = small_cfg(Algorithm::Iob);
    let mut a = agent(&cfg, 4);
    let mut replay = a.new_replay();
    fill(&mut a, &mut replay, 300, 4);
    let w = a.weights().unwrap();
    assert!(
        w.get("critic.first.w_state").is_some(),
        "IOB actors need the critics"
    );

    let mut small = cfg.clone();
    small.actor_hidden = vec![16];
    let mut other =
        BehaviorPolicy::new(&small, 4, 2, vec![common::oracle_source()], Device::Cpu, 0).unwrap();
    let err = other.load_weights(&w).unwrap_err().to_string();
    assert!(err.contains("shape"), "{err}");
    assert_eq!(other.version(), None);

    // Loading weights into another learner reproduces the policy.
    let mut b = agent(&cfg, 5);
    b.load_weights(&w).unwrap();
    let obs = random_obs(16, 8);
    assert_eq!(b.policy_at(&obs).unwrap(), a.policy_at(&obs).unwrap());
    // SAC broadcasts the actor only.
    let sac = agent(&small_cfg(Algorithm::Sac), 0);
    assert!(sac.weights().unwrap().get("critic.first.w_state").is_none());
}

#[test]
fn updates_from_f32_rows_equal_updates_from_f64_transitions() {
    // The same explored transitions, into one replay one by one as f64 (the trainer) and
    // into another as f32 columns in batches of 50 (the distributed ingest).
    let cfg = small_cfg(Algorithm::Iob);
    let mut explorer = agent(&cfg, 6);
    let mut by_transition = explorer.new_replay();
    let explored = fill(&mut explorer, &mut by_transition, 600, 6);
    let mut by_rows = explorer.new_replay();
    let to32 = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
    for batch in explored.chunks(50) {
        let column = |f: &dyn Fn(&iob_agent::Transition) -> Vec<f32>| -> Vec<f32> {
            batch.iter().flat_map(f).collect()
        };
        let flags = |f: &dyn Fn(&iob_agent::Transition) -> bool| -> Vec<bool> {
            batch.iter().map(f).collect()
        };
        let (obs, actions, next_obs) = (
            column(&|t| to32(&t.obs)),
            column(&|t| to32(&t.action)),
            column(&|t| to32(&t.next_obs)),
        );
        let rewards = column(&|t| vec![t.reward as f32]);
        let (terminated, truncated) = (flags(&|t| t.terminated), flags(&|t| t.truncated));
        let (source_mean, source_log_std) = (
            column(&|t| t.source_mean.clone()),
            column(&|t| t.source_log_std.clone()),
        );
        by_rows
            .push_rows(&TransitionRows {
                obs: &obs,
                actions: &actions,
                rewards: &rewards,
                next_obs: &next_obs,
                terminated: &terminated,
                truncated: &truncated,
                source_mean: &source_mean,
                source_log_std: &source_log_std,
                extra: &[],
            })
            .unwrap();
    }
    assert_eq!(by_rows.inserted(), by_transition.inserted());
    let (mut x, mut y) = (agent(&cfg, 8), agent(&cfg, 8));
    assert_eq!(
        updates(&mut x, &by_transition, 10),
        updates(&mut y, &by_rows, 10)
    );

    // A replay of other transitions is refused.
    let other = ReplayBuffer::new(1000, 5, 2, 1);
    let err = x.update(&other, 0).unwrap_err().to_string();
    assert!(
        err.contains("(5, 2, 1, 0)") && err.contains("(4, 2, 1, 0)"),
        "{err}"
    );
}

#[test]
fn truncation_bootstraps_and_termination_does_not() {
    // Two replay buffers that differ only in the flag of every transition: with all
    // transitions terminal the TD target is the reward alone.
    let mut cfg = small_cfg(Algorithm::Sac);
    cfg.random_steps = 0;
    cfg.batch_size = 64;
    let build = |terminated: bool| {
        let mut a = agent(&cfg, 0);
        let mut replay = a.new_replay();
        let mut env = PointReach::new(0);
        let obs = env.reset().unwrap();
        for _ in 0..64 {
            replay
                .push(&iob_agent::Transition {
                    obs: obs.clone(),
                    action: vec![0.0, 0.0],
                    reward: -1.0,
                    next_obs: obs.clone(),
                    terminated,
                    truncated: !terminated,
                    source_mean: vec![],
                    source_log_std: vec![],
                    extra: vec![],
                })
                .unwrap();
        }
        a.update(&replay, 64).unwrap()
    };
    assert!((build(true).target_mean + 1.0).abs() < 1e-6);
    assert!((build(false).target_mean + 1.0).abs() > 1e-3);
}

#[test]
fn bf16_guidance_scoring_picks_the_fp32_guidance_on_99_percent_of_states() {
    let mut cfg = small_cfg(Algorithm::Iob);
    // Three sources (the oracle and two random ones), as in the paper's source sets.
    cfg.batch_size = 256;
    let sources: Vec<Box<dyn SourcePolicy>> = vec![
        common::oracle_source(),
        Box::new(iob_agent::RandomSource::new(4, 2)),
        Box::new(
            iob_agent::ScriptedSource::new(
                "away",
                4,
                2,
                0.5,
                0.9,
                Box::new(|o: &[f64]| common::oracle(o).iter().map(|x| -x).collect()),
            )
            .unwrap(),
        ),
    ];
    tch::set_num_threads(1);
    let mut a = Learner::new(&cfg, 4, 2, sources, 11).unwrap();
    let mut replay = a.new_replay();
    fill(&mut a, &mut replay, 1500, 11);
    updates(&mut a, &replay, 300);
    let agreement = iob_agent::bench::guidance_agreement(&mut a, &replay, 8);
    assert!(
        agreement >= 0.99,
        "bf16 guidance agrees with fp32 on only {:.2}% of states",
        100.0 * agreement
    );
}

/// `agent.td_target_precision = "bf16"` on replay of a learning run (PointReach, after 300
/// updates, so that the critics' values are no longer near zero): every TD target within
/// 2% of the fp32 one (relative, at least 1 in absolute terms), the bf16 rounding of the
/// critics' matmuls; and an update with it still trains the critics.
#[test]
fn bf16_td_targets_stay_within_two_percent_of_fp32_on_replay() {
    let cfg = small_cfg(Algorithm::Iob);
    tch::set_num_threads(1);
    let mut a = Learner::new(&cfg, 4, 2, common::sources_for(Algorithm::Iob), 13).unwrap();
    let mut replay = a.new_replay();
    fill(&mut a, &mut replay, 1500, 13);
    updates(&mut a, &replay, 300);
    a.set_td_target_precision(iob_agent::Precision::Bf16);
    assert_eq!(a.td_target_precision(), iob_agent::Precision::Bf16);
    let deviation = iob_agent::bench::td_target_deviation(&mut a, &replay, 1024).unwrap();
    assert!(
        deviation > 0.0 && deviation <= 0.02,
        "bf16 TD targets deviate {deviation:.3e} from fp32 (0 would mean bf16 never ran)"
    );
    assert_eq!(
        a.td_target_precision(),
        iob_agent::Precision::Bf16,
        "the check restores the agent's precision"
    );
    let m = updates(&mut a, &replay, 20);
    assert!(m.iter().all(|u| u.critic_loss.is_finite()), "{m:?}");
}

/// `warmup = "sources"`: during the random phase each block of `warmup_block` steps acts
/// with one source in turn, sampled from its Gaussian; SAC-style uniform actions otherwise.
#[test]
fn a_sources_warmup_follows_one_source_per_block() {
    use iob_agent::ScriptedSource;
    let mut cfg = small_cfg(Algorithm::Iob);
    cfg.random_steps = 1000;
    cfg.warmup = iob_config::Warmup::Sources;
    cfg.warmup_block = 500;
    let sigma = 0.3;
    let toward = |o: &[f64]| common::oracle(o);
    let away = |o: &[f64]| common::oracle(o).iter().map(|v| -v).collect();
    let sources: Vec<Box<dyn SourcePolicy>> = vec![
        Box::new(ScriptedSource::new("toward", 4, 2, sigma, 0.9, Box::new(toward)).unwrap()),
        Box::new(ScriptedSource::new("away", 4, 2, sigma, 0.9, Box::new(away)).unwrap()),
    ];
    let mut behavior = BehaviorPolicy::new(&cfg, 4, 2, sources, Device::Cpu, 4).unwrap();
    let obs = random_obs(3000, 7);
    // Standardised pre-tanh noise of each action under source `c`: N(0, 1) if `c` acted.
    let z_stats = |acts: &[iob_agent::Act], c: usize| {
        let z: Vec<f64> = acts
            .iter()
            .flat_map(|x| {
                (0..2).map(move |d| {
                    let u = x.action[d].clamp(-0.999_999, 0.999_999).atanh();
                    (u - x.source_mean[c * 2 + d] as f64) / sigma
                })
            })
            .collect();
        let mean = z.iter().sum::<f64>() / z.len() as f64;
        let var = z.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / z.len() as f64;
        (mean, var.sqrt())
    };
    for (step, source) in [(10, 0), (499, 0), (500, 1), (999, 1)] {
        let acts = behavior.act(&obs, Mode::Explore, step).unwrap();
        let (mean, sd) = z_stats(&acts, source);
        assert!(
            mean.abs() < 0.05 && (sd - 1.0).abs() < 0.05,
            "step {step}: source {source} should act, z mean {mean}, sd {sd}"
        );
        let (_, other_sd) = z_stats(&acts, 1 - source);
        assert!(other_sd > 2.0, "step {step}: the other source acted");
        assert!(acts.iter().all(|x| x.guided.is_none()));
    }
    // After the warm-up the target policy acts: neither source's noise law holds.
    let acts = behavior.act(&obs, Mode::Explore, 1000).unwrap();
    assert!((z_stats(&acts, 0).1 - 1.0).abs() > 0.2);
}

#[test]
fn a_held_guidance_choice_acts_for_k_steps_and_ends_with_its_episode() {
    use iob_agent::{ScriptedSource, Transition};
    let mut cfg = small_cfg(Algorithm::Iob);
    cfg.random_steps = 0;
    cfg.epsilon = 1.0;
    cfg.guidance_hold = 5;
    // Untrained critics: a large α makes eq. 6 prefer the sources, wider than the target
    // policy's initial std e^-1.5, so that held source steps are many.
    cfg.init_alpha = 10.0;
    let sigma = 0.5;
    let two_sources = || -> Vec<Box<dyn SourcePolicy>> {
        // Small actions: near 0 the squashed Gaussians keep their width.
        let toward = |o: &[f64]| common::oracle(o).iter().map(|v| 0.2 * v).collect();
        let away = |o: &[f64]| common::oracle(o).iter().map(|v| -0.2 * v).collect();
        vec![
            Box::new(ScriptedSource::new("toward", 4, 2, sigma, 0.9, Box::new(toward)).unwrap()),
            Box::new(ScriptedSource::new("away", 4, 2, sigma, 0.9, Box::new(away)).unwrap()),
        ]
    };
    let learner = Learner::new(&cfg, 4, 2, two_sources(), 0).unwrap();
    let mut behavior = BehaviorPolicy::new(&cfg, 4, 2, two_sources(), Device::Cpu, 3).unwrap();
    behavior.load_weights(&learner.weights().unwrap()).unwrap();

    // Three environments; environment 1's episodes end every 7 steps, the others' never.
    let (envs, steps) = (3, 600);
    let (mut left, mut held) = (vec![0u64; envs], vec![0usize; envs]);
    let (mut guided, mut after_end, mut guided_after_end) = (0usize, 0usize, 0usize);
    let mut z = Vec::new();
    for t in 0..steps {
        let obs = random_obs(envs, 1000 + t as u64);
        let acts = behavior.act(&obs, Mode::Explore, t as u64).unwrap();
        for (i, act) in acts.iter().enumerate() {
            if left[i] > 0 {
                assert_eq!(
                    act.guided,
                    Some(held[i]),
                    "env {i} step {t}: the held choice lapsed"
                );
                left[i] -= 1;
            } else if let Some(c) = act.guided {
                (left[i], held[i]) = (4, c);
            }
            if i == 1 && t > 0 && (t - 1) % 7 == 6 {
                after_end += 1;
                guided_after_end += usize::from(act.guided.is_some());
            }
            guided += usize::from(act.guided.is_some());
            if let Some(c) = act.guided.filter(|&c| c < 2) {
                // A source acted: its own Gaussian at this state.
                for d in 0..2 {
                    let u = act.action[d].clamp(-0.999_999, 0.999_999).atanh();
                    z.push((u - act.source_mean[c * 2 + d] as f64) / sigma);
                }
            }
            let end = i == 1 && t % 7 == 6;
            let step = Transition {
                obs: obs[i].clone(),
                action: act.action.clone(),
                reward: 0.0,
                next_obs: obs[i].clone(),
                terminated: end,
                truncated: false,
                source_mean: act.source_mean.clone(),
                source_log_std: act.source_log_std.clone(),
                extra: Vec::new(),
            };
            assert_eq!(behavior.record(i, step).unwrap().len(), 1);
            if end {
                left[i] = 0;
            }
        }
    }
    let share = guided as f64 / (envs * steps) as f64;
    // Free steps wait a geometric time (coin ε / k = 0.2, mean 5, the last one picks),
    // then 4 held ones: 5 / 9 of the steps are guided.
    assert!(
        (share - 5.0 / 9.0).abs() < 0.06,
        "guided share {share}, expected about 0.556"
    );
    let mean = z.iter().sum::<f64>() / z.len() as f64;
    let sd = (z.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / z.len() as f64).sqrt();
    assert!(
        z.len() > 400 && mean.abs() < 0.1 && (sd - 1.0).abs() < 0.1,
        "held sources must act with their own Gaussian: {} draws, z mean {mean}, sd {sd}",
        z.len()
    );
    // An episode's end drops the hold: the next step is guided only on a fresh coin (0.2);
    // a hold that outlived its episode would make it guided most of the time.
    let rate = guided_after_end as f64 / after_end as f64;
    assert!(
        after_end > 50 && rate < 0.4,
        "after {after_end} episode ends, {rate} of next steps guided"
    );
}

/// The first update of an agent of `cfg` (seed 3) on 600 filled transitions, with one
/// gradient update a step, so that two configs compared read the same networks, replay
/// and minibatch.
fn first_update(mut cfg: iob_config::AgentConfig) -> UpdateMetrics {
    cfg.updates_per_step = 1.0;
    let mut a = agent(&cfg, 3);
    let mut replay = a.new_replay();
    fill(&mut a, &mut replay, 600, 5);
    updates(&mut a, &replay, 1).remove(0)
}

#[test]
fn the_mean_only_kl_is_the_full_kl_less_its_sigma_terms() {
    // Same seed, same replay, same first minibatch and guidance choice: the two forms see
    // the same π_tar and π_g, and KL = mean term + Σ ½(r² − 1) − ln r with r = σ_tar / σ_g,
    // a sum of terms ≥ 0, so the mean-only value is below the full one wherever σ's differ.
    let with_form = |form: iob_config::KlForm| {
        let mut cfg = small_cfg(Algorithm::Cup);
        cfg.kl_form = form;
        first_update(cfg)
    };
    let full = with_form(iob_config::KlForm::Full);
    let mean = with_form(iob_config::KlForm::Mean);
    assert_eq!(full.sac_actor_loss, mean.sac_actor_loss);
    assert_eq!(full.guidance_fractions, mean.guidance_fractions);
    let (kl_full, kl_mean) = (full.kl.unwrap(), mean.kl.unwrap());
    assert!(
        0.0 <= kl_mean && kl_mean < kl_full,
        "mean-only KL {kl_mean} vs full {kl_full}"
    );
}

#[test]
fn a_margin_no_source_clears_makes_the_target_policy_the_guidance_everywhere() {
    // Same seed, replay and minibatch: with `guidance_margin` 0 (eq. 6) the sources win
    // some states; with a margin of 1e9 · |score(π_tar)| none does, so π_g = π_tar at every
    // state, the KL of eq. 7 is 0, and the actor loss is SAC's.
    let with_margin = |margin: f64| {
        let mut cfg = small_cfg(Algorithm::Cup);
        cfg.beta_mode = iob_config::BetaMode::Constant;
        cfg.guidance_margin = margin;
        first_update(cfg)
    };
    let argmax = with_margin(0.0);
    let strict = with_margin(1e9);
    assert_eq!(argmax.sac_actor_loss, strict.sac_actor_loss);
    let target = |m: &UpdateMetrics| *m.guidance_fractions.last().unwrap();
    assert!(target(&argmax) < 1.0, "{:?}", argmax.guidance_fractions);
    assert_eq!(target(&strict), 1.0, "{:?}", strict.guidance_fractions);
    assert_eq!(strict.kl, Some(0.0));
    assert_eq!(strict.actor_loss, strict.sac_actor_loss);
}
