//! The `iob env` subcommands (list, replay, rollout, bench), as library functions that write
//! to any `Write` so they can be tested; `crates/cli/env_cmd.rs` only parses flags.

use std::io::Write;
use std::path::Path;
use std::str::FromStr;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use iob_env::Environment;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::policies::{ScriptedPolicy, policy_for};
use crate::sawyer_xyz_env::{ACTION_DIM, FRAME_SKIP, Info, OBS_DIM};
use crate::tasks::{make, task_names};

/// Keeps MuJoCo's warnings on stderr only: by default it also appends them to
/// `MUJOCO_LOG.TXT` in the working directory.
///
/// # Safety
/// No other thread may use MuJoCo during the call (it writes MuJoCo's global log
/// configuration); call it first thing in `main` or a subcommand.
pub unsafe fn mujoco_log_to_stderr_only() {
    let mut config = mujoco_rs::prelude::log_config();
    config.set_logto_file(false);
    // SAFETY: the caller guarantees that no other thread uses MuJoCo now.
    unsafe { mujoco_rs::prelude::set_log_config(config) };
}

/// `iob env list`: the task names, one per line.
pub fn list(out: &mut dyn Write) -> Result<()> {
    for name in task_names() {
        writeln!(out, "{name}")?;
    }
    Ok(())
}

/// The input of `iob env replay`: an episode given by its `rand_vec` and actions.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayInput {
    pub task: String,
    pub rand_vec: Vec<f64>,
    pub actions: Vec<Vec<f64>>,
}

#[derive(Serialize)]
struct ResetLine<'a> {
    obs: &'a [f64],
}

#[derive(Serialize)]
struct StepLine<'a> {
    obs: &'a [f64],
    reward: f64,
    success: bool,
    truncated: bool,
    info: &'a Info,
}

/// `iob env replay --input FILE`: resets `task` with `rand_vec`, applies `actions`, and
/// writes one JSON line for the reset observation, then one per step.
pub fn replay(input: &Path, out: &mut dyn Write) -> Result<()> {
    let text =
        std::fs::read_to_string(input).with_context(|| format!("reading {}", input.display()))?;
    let episode: ReplayInput = serde_json::from_str(&text)
        .with_context(|| format!("parsing {} as a replay episode", input.display()))?;
    replay_episode(&episode, out)
}

/// [`replay`] on an already parsed episode.
pub fn replay_episode(episode: &ReplayInput, out: &mut dyn Write) -> Result<()> {
    let mut env = make(&episode.task)?;
    let obs = env.reset_with_rand_vec(&episode.rand_vec)?;
    serde_json::to_writer(&mut *out, &ResetLine { obs })?;
    writeln!(out)?;
    for (t, action) in episode.actions.iter().enumerate() {
        let step = env
            .step_info(action)
            .with_context(|| format!("step {t} (action {action:?})"))?;
        let line = StepLine {
            obs: env.obs(),
            reward: step.reward,
            success: step.info.success > 0.0,
            truncated: step.truncated,
            info: &step.info,
        };
        serde_json::to_writer(&mut *out, &line)?;
        writeln!(out)?;
    }
    out.flush()?;
    Ok(())
}

/// Who picks the actions in `iob env rollout`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PolicyKind {
    /// The task's Meta-World scripted policy ([`crate::policies`]).
    Scripted,
    /// Uniform actions in [-1, 1]^4 from a seeded RNG.
    Random,
}

impl FromStr for PolicyKind {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "scripted" => Ok(Self::Scripted),
            "random" => Ok(Self::Random),
            _ => bail!("unknown policy `{s}`; valid: scripted, random"),
        }
    }
}

/// The summary line of `iob env rollout --json`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RolloutSummary {
    pub task: String,
    /// `scripted` (the task's own), `scripted:<task>` (another task's) or `random`.
    pub policy: String,
    pub episodes: usize,
    pub success_rate: f64,
    pub mean_return: f64,
}

enum Actor {
    Scripted(Box<dyn ScriptedPolicy>),
    Random(Box<ChaCha8Rng>),
}

impl Actor {
    fn act(&mut self, obs: &[f64; OBS_DIM]) -> [f64; ACTION_DIM] {
        match self {
            Actor::Scripted(policy) => policy.act(obs),
            Actor::Random(rng) => random_action(rng),
        }
    }
}

fn random_action(rng: &mut ChaCha8Rng) -> [f64; ACTION_DIM] {
    std::array::from_fn(|_| rng.random_range(-1.0..=1.0))
}

/// An RNG for actions, independent of the env's reset RNG seeded with the same `seed`.
fn action_rng(seed: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(1);
    rng
}

/// `iob env rollout`: `episodes` episodes with random resets (env seeded with `seed`), each
/// ending at the first success or at truncation, as `metaworld.evaluation` does with
/// `terminate_on_success`. The return is the summed reward up to the end.
///
/// `policy_task` runs another task's scripted policy on `task` instead of its own: how well
/// a candidate source policy does on a target task, before training with it.
pub fn rollout(
    task: &str,
    policy: PolicyKind,
    policy_task: Option<&str>,
    episodes: usize,
    seed: u64,
) -> Result<RolloutSummary> {
    let (mut actor, policy_name) = match (policy, policy_task) {
        (PolicyKind::Scripted, None) => (Actor::Scripted(policy_for(task)?), "scripted".into()),
        (PolicyKind::Scripted, Some(other)) => (
            Actor::Scripted(policy_for(other)?),
            format!("scripted:{other}"),
        ),
        (PolicyKind::Random, None) => (Actor::Random(Box::new(action_rng(seed))), "random".into()),
        (PolicyKind::Random, Some(other)) => {
            bail!("a policy task ({other}) only applies to the scripted policy, not to random")
        }
    };
    rollout_with(task, &policy_name, episodes, seed, &mut |obs| {
        Ok(actor.act(obs).to_vec())
    })
}

/// [`rollout`] with any policy `act` (observation to action), reported as `policy_name`:
/// the same episodes (env seeded with `seed`) and the same success and return rules.
pub fn rollout_with(
    task: &str,
    policy_name: &str,
    episodes: usize,
    seed: u64,
    act: &mut dyn FnMut(&[f64; OBS_DIM]) -> Result<Vec<f64>>,
) -> Result<RolloutSummary> {
    let mut env = make(task)?;
    env.seed(seed);
    let (mut successes, mut total_return) = (0usize, 0.0);
    for _ in 0..episodes {
        env.reset_random()?;
        loop {
            let action = act(env.obs())?;
            let step = env.step_info(&action)?;
            total_return += step.reward;
            if step.info.success > 0.0 {
                successes += 1;
                break;
            }
            if step.truncated {
                break;
            }
        }
    }
    let n = episodes.max(1) as f64;
    Ok(RolloutSummary {
        task: task.to_owned(),
        policy: policy_name.to_owned(),
        episodes,
        success_rate: successes as f64 / n,
        mean_return: total_return / n,
    })
}

/// The result line of `iob env bench --json`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct BenchSummary {
    pub task: String,
    pub steps: usize,
    /// Environment steps per second (time inside `step` only; resets are not counted).
    pub steps_per_sec: f64,
    /// Bare `mj_step` calls per second on the same model, divided by `FRAME_SKIP`: the rate
    /// an environment with no overhead beyond physics would reach.
    pub physics_steps_per_sec: f64,
}

/// `iob env bench`: `steps` random-action steps on one env, one thread, timing only the
/// `step` calls. For the physics-only rate a second env runs the same actions with only
/// their mocap/control writes and the bare `mj_step` calls; the two alternate episode by
/// episode so that both see the same machine load.
pub fn bench(task: &str, steps: usize, seed: u64) -> Result<BenchSummary> {
    let mut env = make(task)?;
    let mut bare = make(task)?;
    env.seed(seed);
    bare.seed(seed);
    let mut rng = action_rng(seed);
    let episode_len = env.spec().max_path_length;
    let (mut env_time, mut bare_time) = (Duration::ZERO, Duration::ZERO);
    let mut done = 0;
    while done < steps {
        let actions: Vec<[f64; ACTION_DIM]> = (0..(steps - done).min(episode_len))
            .map(|_| random_action(&mut rng))
            .collect();
        env.reset_random()?;
        for action in &actions {
            let start = Instant::now();
            let step = env.step(action)?;
            env_time += start.elapsed();
            std::hint::black_box(step);
        }
        bare.reset_random()?;
        for action in &actions {
            bare.set_controls(action);
            let physics = bare.physics_mut();
            let start = Instant::now();
            for _ in 0..FRAME_SKIP {
                physics.step();
            }
            bare_time += start.elapsed();
        }
        done += actions.len();
    }
    Ok(BenchSummary {
        task: task.to_owned(),
        steps,
        steps_per_sec: steps as f64 / env_time.as_secs_f64(),
        physics_steps_per_sec: steps as f64 / bare_time.as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn list_prints_every_registered_task() {
        let mut out = Vec::new();
        list(&mut out).unwrap();
        let text = String::from_utf8(out).unwrap();
        assert_eq!(
            text.lines().collect::<Vec<_>>(),
            task_names().collect::<Vec<_>>()
        );
    }

    #[test]
    fn replay_writes_a_reset_line_then_one_line_per_step() {
        let episode = ReplayInput {
            task: "push-v3".into(),
            rand_vec: vec![0.05, 0.65, 0.02, -0.05, 0.85, 0.015],
            actions: vec![vec![0.5, -0.2, 0.1, 0.3]; 3],
        };
        let mut out = Vec::new();
        replay_episode(&episode, &mut out).unwrap();
        let lines: Vec<serde_json::Value> = String::from_utf8(out)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 4);
        assert_eq!(lines[0]["obs"].as_array().unwrap().len(), OBS_DIM);
        for line in &lines[1..] {
            assert_eq!(line["obs"].as_array().unwrap().len(), OBS_DIM);
            assert!(line["reward"].is_f64());
            assert_eq!(line["truncated"], false);
            assert!(line["info"]["obj_to_target"].is_f64());
        }
    }

    #[test]
    fn replay_reports_the_offending_action() {
        let episode = ReplayInput {
            task: "reach-v3".into(),
            rand_vec: vec![0.0, 0.6, 0.02, 0.0, 0.85, 0.2],
            actions: vec![vec![0.0; 4], vec![0.0, f64::NAN, 0.0, 0.0]],
        };
        let err = replay_episode(&episode, &mut Vec::new()).unwrap_err();
        let message = format!("{err:#}");
        assert!(
            message.contains("step 1") && message.contains("NaN"),
            "{message}"
        );
    }

    #[test]
    fn scripted_push_succeeds_mostly_and_random_rarely() {
        let scripted = rollout("push-v3", PolicyKind::Scripted, None, 5, 3).unwrap();
        assert!(scripted.success_rate >= 0.8, "{scripted:?}");
        let random = rollout("push-v3", PolicyKind::Random, None, 2, 3).unwrap();
        assert!(random.success_rate < scripted.success_rate, "{random:?}");
    }

    #[test]
    fn another_tasks_scripted_policy_runs_on_the_target_task() {
        // Pick-Place's script lifts the puck to its goal; on push-back-v3 that still carries
        // the puck to the goal behind it (10 of 10 in Python Meta-World).
        let cross = rollout(
            "push-back-v3",
            PolicyKind::Scripted,
            Some("pick-place-v3"),
            3,
            0,
        )
        .unwrap();
        assert_eq!(cross.policy, "scripted:pick-place-v3");
        assert!(cross.success_rate >= 2.0 / 3.0, "{cross:?}");
        // Reach's script only moves the hand to the goal: the puck stays put.
        let reach = rollout("push-back-v3", PolicyKind::Scripted, Some("reach-v3"), 3, 0).unwrap();
        assert_eq!(reach.success_rate, 0.0, "{reach:?}");
        let err = rollout("push-v3", PolicyKind::Random, Some("reach-v3"), 1, 0).unwrap_err();
        assert!(
            err.to_string().contains("only applies to the scripted"),
            "{err}"
        );
        let err = rollout("push-v3", PolicyKind::Scripted, Some("fly-v3"), 1, 0).unwrap_err();
        assert!(err.to_string().contains("fly-v3"), "{err}");
    }

    #[test]
    fn policy_kind_parses_and_rejects() {
        assert_eq!("random".parse::<PolicyKind>().unwrap(), PolicyKind::Random);
        assert!(
            "greedy"
                .parse::<PolicyKind>()
                .unwrap_err()
                .to_string()
                .contains("scripted, random")
        );
    }
}
