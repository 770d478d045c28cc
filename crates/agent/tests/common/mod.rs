//! Shared helpers for the agent's integration tests: small networks on PointReach.

use iob_agent::{Agent, ReplayBuffer, ScriptedSource, SourcePolicy, Transition};
use iob_config::{AgentConfig, Algorithm};
use iob_env::{Environment, PointReach};
use tch::Device;

/// 2x64 networks, batch 128, K = 4: a few milliseconds per update on one core.
pub fn small_cfg(algorithm: Algorithm) -> AgentConfig {
    AgentConfig {
        algorithm,
        actor_hidden: vec![64, 64],
        critic_hidden: vec![64, 64],
        critics: 4,
        batch_size: 128,
        guidance_start: 0,
        random_steps: 500,
        replay_capacity: 50_000,
        // Faster than the paper's 3e-4 / 1.0 / one update per step, so that small nets learn
        // in about a thousand environment steps; log-std in [-5, 2] starts the policy at
        // std e^-1.5 rather than e^-9.
        learning_rate: 1e-3,
        init_alpha: 0.1,
        updates_per_step: 4.0,
        log_std_min: -5.0,
        ..AgentConfig::default()
    }
}

/// Moves straight to the goal at full speed, slowing near it: solves PointReach.
pub fn oracle(obs: &[f64]) -> Vec<f64> {
    (0..2)
        .map(|i| ((obs[2 + i] - obs[i]) / PointReach::STEP_SCALE).clamp(-1.0, 1.0))
        .collect()
}

pub fn oracle_source() -> Box<dyn SourcePolicy> {
    Box::new(ScriptedSource::new("oracle", 4, 2, 0.3, 0.9, Box::new(oracle)).unwrap())
}

pub fn sources_for(algorithm: Algorithm) -> Vec<Box<dyn SourcePolicy>> {
    match algorithm {
        Algorithm::Sac => Vec::new(),
        _ => vec![oracle_source()],
    }
}

pub fn agent(cfg: &AgentConfig, seed: u64) -> Agent {
    // One intra-op thread per test: tests run in parallel on 2 cores.
    tch::set_num_threads(1);
    Agent::new(cfg, 4, 2, sources_for(cfg.algorithm), Device::Cpu, seed).unwrap()
}

/// Collects `steps` PointReach transitions explored by `agent` into `replay`; returns them.
pub fn fill(
    agent: &mut Agent,
    replay: &mut ReplayBuffer,
    steps: usize,
    seed: u64,
) -> Vec<Transition> {
    let mut stored = Vec::with_capacity(steps);
    let mut env = PointReach::new(seed);
    let mut obs = env.reset().unwrap();
    for _ in 0..steps {
        let act = agent
            .act(&obs, iob_agent::Mode::Explore, replay.inserted())
            .unwrap();
        let step = env.step(&act.action).unwrap();
        let ended = step.truncated || step.terminated;
        let t = Transition {
            obs: obs.clone(),
            action: act.action,
            reward: step.reward,
            next_obs: step.obs.clone(),
            terminated: step.terminated,
            truncated: step.truncated,
            source_mean: act.source_mean,
            source_log_std: act.source_log_std,
        };
        replay.push(&t).unwrap();
        stored.push(t);
        obs = if ended {
            env.reset().unwrap()
        } else {
            step.obs
        };
    }
    stored
}
