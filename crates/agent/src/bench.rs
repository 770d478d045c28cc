//! `iob bench learner`: full IOB updates on random data, timed.

use std::time::Instant;

use iob_config::{AgentConfig, Algorithm};
use serde::Serialize;
use tch::Device;

use crate::error::Result;
use crate::guidance::{self, Precision};
use crate::learner::Agent;
use crate::replay::{ReplayBuffer, Transition};
use crate::rng::rng_for;

/// The benchmark's shape and its result.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// Median over the timed iterations.
    pub updates_per_sec: f64,
    pub median_ms: f64,
    pub min_ms: f64,
    pub max_ms: f64,
    pub batch: usize,
    pub hidden: usize,
    pub critics: usize,
    pub sources: usize,
    pub samples: usize,
    pub iters: usize,
    pub threads: i32,
    pub device: String,
    pub guidance_precision: Precision,
    /// With bf16: fraction of states where bf16 scoring picks the same guidance as fp32.
    pub guidance_agreement: Option<f64>,
}

/// Fraction of the states of `replay` (`batches` actor minibatches) at which eq. 6 scored
/// in bf16 picks the same candidate as in fp32, with the same sampled actions.
pub fn guidance_agreement(agent: &mut Agent, replay: &ReplayBuffer, batches: usize) -> f64 {
    let (b, a) = (agent.config().batch_size, agent.act_dim() as i64);
    let c = agent.source_count() as i64 + 1;
    let m = agent.config().guidance_samples as i64;
    let alpha = agent.alpha();
    let (mut same, mut total) = (0i64, 0i64);
    for _ in 0..batches {
        let batch = agent.sample_update_batch(replay, b);
        let pi = tch::no_grad(|| agent.actor_net().forward(&batch.obs));
        let cands = guidance::candidate_set(&batch.source_mean, &batch.source_log_std, &pi);
        let noise = agent.update_noise(&[c, m, b as i64, a]);
        let full = guidance::select(
            agent.critic_nets(),
            &batch.obs,
            &cands,
            &noise,
            alpha,
            Precision::Fp32,
        );
        let low = guidance::select(
            agent.critic_nets(),
            &batch.obs,
            &cands,
            &noise,
            alpha,
            Precision::Bf16,
        );
        same += full
            .choice
            .eq_tensor(&low.choice)
            .sum(tch::Kind::Int64)
            .int64_value(&[]);
        total += b as i64;
    }
    same as f64 / total.max(1) as f64
}

/// Times `iters` IOB updates (after 2 warm-up updates) with guidance on, at the given size:
/// actor and critics of 3 hidden layers of `hidden`, Meta-World's obs 39 / action 4.
#[allow(clippy::too_many_arguments)]
pub fn bench_learner(
    batch: usize,
    hidden: usize,
    critics: usize,
    sources: usize,
    samples: usize,
    device: Device,
    iters: usize,
    precision: Precision,
) -> Result<BenchReport> {
    let (obs_dim, act_dim) = (39, 4);
    let cfg = AgentConfig {
        algorithm: if sources == 0 {
            Algorithm::Sac
        } else {
            Algorithm::Iob
        },
        actor_hidden: vec![hidden; 3],
        critic_hidden: vec![hidden; 3],
        critics,
        batch_size: batch,
        guidance_samples: samples,
        guidance_start: 0,
        random_steps: 0,
        replay_capacity: 4 * batch * critics.max(1),
        ..AgentConfig::default()
    };
    // The update reads the sources' outputs cached in replay (random here), not the sources.
    let mut agent = Agent::new(&cfg, obs_dim, act_dim, sources, device, 0)?;
    agent.set_guidance_precision(precision);
    let precision = agent.guidance_precision();
    let mut replay = agent.new_replay();
    let mut rng = rng_for(1, 0);
    use rand::Rng;
    let vec = |n: usize, rng: &mut rand_chacha::ChaCha8Rng| {
        (0..n)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect::<Vec<f64>>()
    };
    for _ in 0..cfg.replay_capacity {
        let t = Transition {
            obs: vec(obs_dim, &mut rng),
            action: vec(act_dim, &mut rng),
            reward: rng.random_range(-1.0..0.0),
            next_obs: vec(obs_dim, &mut rng),
            terminated: false,
            truncated: false,
            source_mean: vec(sources * act_dim, &mut rng)
                .iter()
                .map(|&x| x as f32)
                .collect(),
            source_log_std: vec(sources * act_dim, &mut rng)
                .iter()
                .map(|&x| (x - 1.0) as f32)
                .collect(),
        };
        replay.push(&t)?;
    }
    for _ in 0..2 {
        agent.update(&replay, replay.inserted())?;
    }
    let mut times = Vec::with_capacity(iters);
    for _ in 0..iters.max(1) {
        let start = Instant::now();
        agent.update(&replay, replay.inserted())?;
        if let Device::Cuda(_) = device {
            tch::Cuda::synchronize(match device {
                Device::Cuda(i) => i as i64,
                _ => 0,
            });
        }
        times.push(start.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    Ok(BenchReport {
        updates_per_sec: 1.0 / median,
        median_ms: median * 1e3,
        min_ms: times[0] * 1e3,
        max_ms: times[times.len() - 1] * 1e3,
        batch,
        hidden,
        critics,
        sources,
        samples,
        iters: times.len(),
        threads: tch::get_num_threads(),
        device: format!("{device:?}"),
        guidance_precision: precision,
        guidance_agreement: (precision == Precision::Bf16)
            .then(|| guidance_agreement(&mut agent, &replay, 4)),
    })
}
