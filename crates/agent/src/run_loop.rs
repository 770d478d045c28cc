//! A minimal single-process loop (Algorithm 2 lines 5-22): act with Behavior-π, store the
//! transition, take `updates_per_step` gradient steps, evaluate now and then. The fuller
//! trainer (`iob train`) is built on the same [`Agent`] calls.

use iob_env::Environment;

use crate::behavior::Mode;
use crate::error::Result;
use crate::learner::{Agent, UpdateMetrics};
use crate::replay::Transition;

/// Deterministic-policy evaluation: success = the task's success signal at any step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalResult {
    pub success_rate: f64,
    pub mean_return: f64,
}

#[derive(Debug, Clone)]
pub struct LoopOptions {
    pub env_steps: u64,
    /// Evaluate every this many environment steps (0: never).
    pub eval_every: u64,
    pub eval_episodes: usize,
    /// Stop at the first evaluation whose success rate reaches this.
    pub stop_at_success: Option<f64>,
}

#[derive(Debug, Clone)]
pub struct LoopReport {
    pub env_steps: u64,
    pub updates: u64,
    /// `(env_step, result)` per evaluation.
    pub evals: Vec<(u64, EvalResult)>,
    /// The first evaluation step that reached `stop_at_success`.
    pub solved_at: Option<u64>,
    pub last_metrics: Option<UpdateMetrics>,
    /// Environment steps at which Behavior-π acted from the guidance policy.
    pub guided_steps: u64,
}

/// Runs `episodes` deterministic episodes on `env`.
pub fn evaluate<E: Environment>(
    agent: &mut Agent,
    env: &mut E,
    episodes: usize,
) -> Result<EvalResult> {
    let (mut successes, mut total) = (0usize, 0.0);
    for _ in 0..episodes {
        let mut obs = env.reset()?;
        let mut success = false;
        loop {
            let act = agent.act(&obs, Mode::Deterministic)?;
            let step = env.step(&act.action)?;
            total += step.reward;
            success |= step.success;
            obs = step.obs;
            if step.terminated || step.truncated {
                break;
            }
        }
        successes += success as usize;
    }
    let n = episodes.max(1) as f64;
    Ok(EvalResult {
        success_rate: successes as f64 / n,
        mean_return: total / n,
    })
}

/// Trains `agent` on `env`, evaluating on `eval_env`.
pub fn run_loop<E: Environment, F: Environment>(
    agent: &mut Agent,
    env: &mut E,
    eval_env: &mut F,
    opts: &LoopOptions,
) -> Result<LoopReport> {
    let mut report = LoopReport {
        env_steps: 0,
        updates: 0,
        evals: Vec::new(),
        solved_at: None,
        last_metrics: None,
        guided_steps: 0,
    };
    let mut obs = env.reset()?;
    let mut credit = 0.0;
    for _ in 0..opts.env_steps {
        let act = agent.act(&obs, Mode::Explore)?;
        report.guided_steps += act.guided.is_some() as u64;
        let step = env.step(&act.action)?;
        let ended = step.terminated || step.truncated;
        agent.observe(&Transition {
            obs: std::mem::take(&mut obs),
            action: act.action,
            reward: step.reward,
            next_obs: step.obs.clone(),
            terminated: step.terminated,
            truncated: step.truncated,
            source_mean: act.source_mean,
            source_log_std: act.source_log_std,
        })?;
        obs = if ended { env.reset()? } else { step.obs };
        if agent.ready_to_update() {
            credit += agent.config().updates_per_step;
            while credit >= 1.0 {
                report.last_metrics = Some(agent.update(agent.env_steps())?);
                report.updates += 1;
                credit -= 1.0;
            }
        }
        let t = agent.env_steps();
        report.env_steps += 1;
        if opts.eval_every > 0 && t.is_multiple_of(opts.eval_every) {
            let r = evaluate(agent, eval_env, opts.eval_episodes)?;
            report.evals.push((t, r));
            if opts.stop_at_success.is_some_and(|s| r.success_rate >= s) {
                report.solved_at = Some(t);
                break;
            }
        }
    }
    Ok(report)
}
