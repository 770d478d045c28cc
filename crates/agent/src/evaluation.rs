//! Evaluation of the trained policy: deterministic episodes (the tanh of the actor's mean,
//! no exploration, no guidance), scored by the task's success signal and by return. The
//! trainer and the learner of `iob-runtime` both evaluate through [`evaluate`].

use iob_env::Environment;

use crate::behavior::Mode;
use crate::error::Result;
use crate::learner::Agent;

/// Deterministic-policy evaluation: success = the task's success signal at any step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalResult {
    pub success_rate: f64,
    pub mean_return: f64,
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
            // The env step gates exploration only: any will do for the deterministic policy.
            let act = agent.act(&obs, Mode::Deterministic, 0)?;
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
