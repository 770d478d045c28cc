//! `iob bench learner`: full IOB updates on random data, timed.

use std::time::Instant;

use iob_config::{AgentConfig, Algorithm};
use serde::Serialize;
use tch::Device;

use crate::error::Result;
use crate::guidance::{self, Precision};
use crate::learner::Agent;
use crate::phases::PhaseSeconds;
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
    pub td_target_precision: Precision,
    /// With bf16: the largest deviation of a TD target from fp32's on replay transitions
    /// ([`td_target_deviation`]).
    pub td_target_deviation: Option<f64>,
    /// Arithmetic of one update counted from the sizes ([`UpdateFlops`]), in GFLOP.
    pub gflop_per_update: f64,
    /// Its split by phase, in GFLOP.
    pub gflop_by_phase: UpdateFlops,
    /// `gflop_per_update` × updates/s: the arithmetic rate the update achieves.
    pub achieved_gflops: f64,
    /// This process's fp32 and bf16 GEMM rates on the same device and threads (square
    /// matrices of 1024), measured right after the updates: the ceilings to compare with.
    /// `None` where the run did not measure them ([`LearnerBench::gemm_rates`]).
    pub fp32_gemm_gflops: Option<f64>,
    pub bf16_gemm_gflops: Option<f64>,
    /// `achieved_gflops / fp32_gemm_gflops`.
    pub fraction_of_fp32_gemm: Option<f64>,
    /// Wall time of one update by phase, in ms (mean over the timed iterations; the phases
    /// sum to about the mean update time, the metrics read-out excluded).
    pub ms_by_phase: PhaseSeconds,
}

/// Floating-point operations of one update (eqs. 3-7, Algorithm 2 lines 13-19), counted
/// from the layer sizes: a dense layer costs 2·rows·in·out forward, twice that backward
/// (input and weight gradients); elementwise work is left out (it is a few percent at
/// these widths). The critics' first layer is split into a state part, computed once per
/// state, and an action part per action, as the ensemble computes it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct UpdateFlops {
    /// TD target (no grad): π(·|s') on K·B next states, the K target critics on them.
    pub td_target: f64,
    /// Each critic's forward and backward on its own B transitions.
    pub critics: f64,
    /// The actor's SAC loss: π on B states, the K frozen critics forward and back to the
    /// action (no weight gradients), the actor's backward.
    pub actor: f64,
    /// Eq. 6 (no grad): the K critics on (n + 1)·M sampled actions at each of B states.
    pub guidance: f64,
}

impl UpdateFlops {
    /// The count for an update with these sizes; `guidance` false for SAC and for updates
    /// before guidance starts.
    #[allow(clippy::too_many_arguments)]
    pub fn count(
        obs_dim: usize,
        act_dim: usize,
        actor_hidden: &[usize],
        critic_hidden: &[usize],
        critics: usize,
        batch: usize,
        sources: usize,
        samples: usize,
        guidance: bool,
    ) -> Self {
        let (d, a, k, b) = (obs_dim as f64, act_dim as f64, critics as f64, batch as f64);
        // Σ in·out over a net's layers.
        let macs = |input: f64, hidden: &[usize], output: f64| {
            let mut widths = vec![input];
            widths.extend(hidden.iter().map(|&h| h as f64));
            widths.push(output);
            widths.windows(2).map(|w| w[0] * w[1]).sum::<f64>()
        };
        let actor = macs(d, actor_hidden, 2.0 * a);
        let h1 = critic_hidden.first().copied().unwrap_or(1) as f64;
        let critic_state = d * h1;
        let critic_rest = macs(d + a, critic_hidden, 1.0) - critic_state;
        // All K members forward on `states` states and `rows` (state, action) rows.
        let critic_fwd =
            |states: f64, rows: f64| 2.0 * k * (states * critic_state + rows * critic_rest);
        let actor_fwd = |rows: f64| 2.0 * rows * actor;
        let td_target = actor_fwd(k * b) + critic_fwd(k * b, k * b);
        // Member k on its own B rows: K·B rows in all, forward + backward = 3× forward.
        let critics_step = 3.0 * critic_fwd(b, b);
        // Frozen critics: forward, and the input gradient (about one forward) to the action.
        let actor_step = 3.0 * actor_fwd(b) + 2.0 * critic_fwd(b, b);
        let c = (sources + 1) as f64;
        let guidance_scoring = if guidance && sources > 0 {
            critic_fwd(b, c * samples as f64 * b)
        } else {
            0.0
        };
        Self {
            td_target,
            critics: critics_step,
            actor: actor_step,
            guidance: guidance_scoring,
        }
    }

    pub fn total(&self) -> f64 {
        self.td_target + self.critics + self.actor + self.guidance
    }

    fn scaled(&self, by: f64) -> Self {
        Self {
            td_target: self.td_target * by,
            critics: self.critics * by,
            actor: self.actor * by,
            guidance: self.guidance * by,
        }
    }
}

/// GFLOP/s of `n`×`n` by `n`×`n` matrix products in `kind` on `device` (median of 5
/// rounds after one warm-up), with the process's current intra-op threads.
pub fn gemm_gflops(n: i64, kind: tch::Kind, device: Device) -> f64 {
    let x = tch::Tensor::randn([n, n], (kind, device));
    let y = tch::Tensor::randn([n, n], (kind, device));
    let sync = || {
        if let Device::Cuda(i) = device {
            tch::Cuda::synchronize(i as i64);
        }
    };
    let _ = x.mm(&y);
    sync();
    let mut rates: Vec<f64> = (0..5)
        .map(|_| {
            let start = Instant::now();
            let reps = 4;
            for _ in 0..reps {
                let _ = x.mm(&y);
            }
            sync();
            2.0 * (n * n * n) as f64 * reps as f64 / start.elapsed().as_secs_f64() / 1e9
        })
        .collect();
    rates.sort_by(f64::total_cmp);
    rates[rates.len() / 2]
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
            agent.config().guidance_margin,
        );
        let low = guidance::select(
            agent.critic_nets(),
            &batch.obs,
            &cands,
            &noise,
            alpha,
            Precision::Bf16,
            agent.config().guidance_margin,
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

/// The largest deviation of the TD target in the agent's TD-target precision from the
/// fp32 one, `|y − y_fp32| / max(1, |y_fp32|)`, over `rows` transitions of `replay` with
/// the same a′ noise.
pub fn td_target_deviation(agent: &mut Agent, replay: &ReplayBuffer, rows: usize) -> Result<f64> {
    let batch = replay.sample(rows, &mut rng_for(3, 0), Device::Cpu);
    let to_rows = |t: &tch::Tensor| -> Result<Vec<Vec<f32>>> {
        let flat: Vec<f32> = Vec::try_from(t.to_kind(tch::Kind::Float).reshape([-1]))?;
        let d = t.size()[1] as usize;
        Ok(flat.chunks(d).map(<[f32]>::to_vec).collect())
    };
    let reward: Vec<f32> = Vec::try_from(batch.reward.to_kind(tch::Kind::Float).reshape([-1]))?;
    let terminated: Vec<bool> =
        Vec::<f32>::try_from(batch.terminated.to_kind(tch::Kind::Float).reshape([-1]))?
            .into_iter()
            .map(|t| t > 0.5)
            .collect();
    let next = to_rows(&batch.next_obs)?;
    let chosen = agent.td_target_precision();
    let low = agent.critic_target(&reward, &next, &terminated, 5)?;
    agent.set_td_target_precision(Precision::Fp32);
    let exact = agent.critic_target(&reward, &next, &terminated, 5);
    agent.set_td_target_precision(chosen);
    let exact = exact?;
    Ok(low
        .target
        .iter()
        .zip(&exact.target)
        .map(|(&y, &x)| ((y - x).abs() / x.abs().max(1.0)) as f64)
        .fold(0.0, f64::max))
}

/// The shape and arithmetic of an `iob bench learner` run.
#[derive(Debug, Clone)]
pub struct LearnerBench {
    pub batch: usize,
    /// Width of the actor's and the critics' 3 hidden layers.
    pub hidden: usize,
    pub critics: usize,
    /// Sources (0: SAC, no guidance).
    pub sources: usize,
    /// Actions sampled per candidate in eq. 6.
    pub samples: usize,
    pub device: Device,
    pub iters: usize,
    pub guidance_precision: Precision,
    pub td_target_precision: Precision,
    /// Whether to measure the fp32 and bf16 GEMM rates after the updates (1024² products:
    /// tens of seconds where bf16 is emulated).
    pub gemm_rates: bool,
}

/// Times `spec.iters` IOB updates (after 2 warm-up updates) with guidance on: actor and
/// critics of 3 hidden layers of `spec.hidden`, Meta-World's obs 39 / action 4.
pub fn bench_learner(spec: &LearnerBench) -> Result<BenchReport> {
    let LearnerBench {
        batch,
        hidden,
        critics,
        sources,
        samples,
        device,
        iters,
        guidance_precision: precision,
        td_target_precision: td_precision,
        gemm_rates,
    } = *spec;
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
    agent.set_td_target_precision(td_precision);
    let td_precision = agent.td_target_precision();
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
            extra: Vec::new(),
        };
        replay.push(&t)?;
    }
    for _ in 0..2 {
        agent.update(&replay, replay.inserted())?;
    }
    let mut times = Vec::with_capacity(iters);
    agent.time_phases(true);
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
    // Seconds summed over the timed updates, divided by (updates / 1000): ms per update.
    let ms_by_phase = agent
        .phase_seconds()
        .expect("phase timing is on")
        .per(times.len() as f64 * 1e-3);
    agent.time_phases(false);
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    let flops = UpdateFlops::count(
        obs_dim,
        act_dim,
        &cfg.actor_hidden,
        &cfg.critic_hidden,
        critics,
        batch,
        sources,
        samples,
        true,
    );
    let gflop = flops.total() / 1e9;
    let fp32_gemm = gemm_rates.then(|| gemm_gflops(1024, tch::Kind::Float, device));
    let bf16_gemm = gemm_rates.then(|| gemm_gflops(1024, tch::Kind::BFloat16, device));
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
        td_target_precision: td_precision,
        td_target_deviation: if td_precision == Precision::Bf16 {
            Some(td_target_deviation(&mut agent, &replay, batch)?)
        } else {
            None
        },
        gflop_per_update: gflop,
        gflop_by_phase: flops.scaled(1e-9),
        achieved_gflops: gflop / median,
        fp32_gemm_gflops: fp32_gemm,
        bf16_gemm_gflops: bf16_gemm,
        fraction_of_fp32_gemm: fp32_gemm.map(|g| gflop / median / g),
        ms_by_phase,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn update_flops_by_hand_on_a_tiny_shape() {
        // obs 3, action 1, one hidden layer of 2 in both nets, K = 2, B = 4, n = 1, M = 2.
        let f = UpdateFlops::count(3, 1, &[2], &[2], 2, 4, 1, 2, true);
        // Actor Σ in·out = 3·2 + 2·2 = 10; critic state part 3·2 = 6, rest 1·2 + 2·1 = 4.
        let actor_fwd = |rows: f64| 2.0 * rows * 10.0;
        let critic_fwd = |states: f64, rows: f64| 2.0 * 2.0 * (states * 6.0 + rows * 4.0);
        assert_eq!(f.td_target, actor_fwd(8.0) + critic_fwd(8.0, 8.0));
        assert_eq!(f.critics, 3.0 * critic_fwd(4.0, 4.0));
        assert_eq!(f.actor, 3.0 * actor_fwd(4.0) + 2.0 * critic_fwd(4.0, 4.0));
        // (n + 1)·M = 4 actions at each of the 4 states.
        assert_eq!(f.guidance, critic_fwd(4.0, 16.0));
        assert_eq!(f.total(), f.td_target + f.critics + f.actor + f.guidance);
        let sac = UpdateFlops::count(3, 1, &[2], &[2], 2, 4, 0, 2, true);
        assert_eq!(sac.guidance, 0.0);
        assert_eq!(
            UpdateFlops::count(3, 1, &[2], &[2], 2, 4, 1, 2, false).guidance,
            0.0
        );
    }

    #[test]
    fn the_paper_size_update_is_about_a_hundred_gflop() {
        // Table 1: batch 1280, 3×400, K = 4, n = 3 sources, M = 5 (the issue's ≈105 GFLOP).
        let f = UpdateFlops::count(39, 4, &[400; 3], &[400; 3], 4, 1280, 3, 5, true);
        let gflop = f.total() / 1e9;
        assert!((80.0..130.0).contains(&gflop), "{gflop} GFLOP, {f:?}");
        // Eq. 6 scores 20 actions per state with 4 critics: the largest phase.
        assert!(f.guidance > f.td_target && f.guidance > f.critics, "{f:?}");
    }

    #[test]
    fn gemm_rates_are_positive_and_finite() {
        let r = gemm_gflops(64, tch::Kind::Float, Device::Cpu);
        assert!(r.is_finite() && r > 0.0, "{r}");
    }
}
