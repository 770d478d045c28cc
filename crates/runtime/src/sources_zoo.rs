//! Source policies made for transfer (`iob sources`): distil a Meta-World scripted expert
//! into an actor with a learned σ, train one with SAC until it succeeds, and evaluate any
//! source on a target task. Distil and train write beside the weights a JSON record of how
//! the file was made.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use iob_agent::{ActorSource, Demonstrations, DistillOptions, SourcePolicy, distill};
use iob_config::{Algorithm, RunConfig};
use iob_env::Environment;
use iob_metaworld::cli::{RolloutSummary, rollout_with};
use iob_metaworld::{ACTION_DIM, OBS_DIM};
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};
use tch::Device;

use crate::trainer::{TrainOptions, train};

/// The base of `iob sources train` when no config is given: the SAC arm of `make curve`.
pub const DEFAULT_TRAIN_CONFIG: &str = include_str!("../../../configs/curve-push-back-sac.toml");

/// Collection episodes are seeded `seed + COLLECT_SEED_OFFSET`, so that the evaluation
/// (seeded `seed`, like `iob sources eval --seed`) sees goals the data did not.
pub const COLLECT_SEED_OFFSET: u64 = 1_000_000;

/// What `iob sources distill` was asked to do.
#[derive(Debug, Clone)]
pub struct DistillRequest {
    pub task: String,
    pub out: PathBuf,
    /// Episodes of the noisy scripted policy to collect (each runs to truncation).
    pub episodes: usize,
    /// σ of the Gaussian noise added to the scripted actions (then clipped to [-1, 1]).
    pub noise: f64,
    pub epochs: usize,
    pub hidden: Vec<usize>,
    pub seed: u64,
    pub batch_size: usize,
    pub learning_rate: f64,
    /// Targets are clipped to ±clip before atanh.
    pub clip: f64,
    /// Floor of the learned σ (see [`DistillOptions::min_sigma`]).
    pub min_sigma: f64,
    pub eval_episodes: usize,
}

/// `<T>.json` of a distilled source.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DistillRecord {
    pub task: String,
    /// Always `"distilled"`.
    pub kind: String,
    pub episodes: usize,
    pub noise: f64,
    pub steps_collected: usize,
    pub epochs: usize,
    pub wall_seconds: f64,
    /// Deterministic `tanh(mean)` on `eval_episodes` episodes of the task, seeded `seed`.
    pub success_rate: f64,
    pub mean_return: f64,
    /// Mean of `exp(log_std)` (pre-tanh) at the states the evaluation visited.
    pub mean_sigma: f64,
    /// The same per action dimension (x, y, z, gripper).
    pub mean_sigma_per_dim: Vec<f64>,
    pub eval_episodes: usize,
    pub seed: u64,
    pub hidden: Vec<usize>,
    pub clip: f64,
    pub min_sigma: f64,
    /// Mean log π(a|s) of the collected actions before and after fitting.
    pub log_likelihood_before: f64,
    pub log_likelihood_after: f64,
}

/// `iob sources distill`: collect, fit, export, evaluate, and write `<out>.json`.
pub fn distill_source(req: &DistillRequest) -> Result<DistillRecord> {
    // One intra-op thread: the net is small, and libtorch's pool competing with other jobs
    // for a few cores makes it many times slower.
    iob_agent::set_threads(1);
    let started = Instant::now();
    let data = collect(&req.task, req.episodes, req.noise, req.seed)?;
    tracing::info!(task = %req.task, pairs = data.len(), "collected; fitting");
    let opts = DistillOptions {
        hidden: req.hidden.clone(),
        epochs: req.epochs,
        batch_size: req.batch_size,
        learning_rate: req.learning_rate,
        clip: req.clip,
        min_sigma: req.min_sigma,
        seed: req.seed,
        device: Device::Cpu,
    };
    let fit = distill(&data, &opts).context("fitting the actor failed")?;
    fit.export(OBS_DIM, &req.out)
        .with_context(|| format!("cannot write {}", req.out.display()))?;
    // Evaluate the file as written, the way a `kind = "checkpoint"` source is loaded.
    let source = load_source(&req.out)?;
    let (mut sigma_sums, mut states) = ([0.0; ACTION_DIM], 0usize);
    let eval = rollout_with(
        &req.task,
        "distilled",
        req.eval_episodes,
        req.seed,
        &mut |obs| {
            let (action, log_std) = deterministic_action(&source, obs)?;
            for (sum, l) in sigma_sums.iter_mut().zip(&log_std) {
                *sum += f64::from(l.exp());
            }
            states += 1;
            Ok(action)
        },
    )?;
    let record = DistillRecord {
        task: req.task.clone(),
        kind: "distilled".into(),
        episodes: req.episodes,
        noise: req.noise,
        steps_collected: data.len(),
        epochs: req.epochs,
        wall_seconds: started.elapsed().as_secs_f64(),
        success_rate: eval.success_rate,
        mean_return: eval.mean_return,
        mean_sigma: sigma_sums.iter().sum::<f64>() / (ACTION_DIM * states.max(1)) as f64,
        mean_sigma_per_dim: sigma_sums.map(|s| s / states.max(1) as f64).to_vec(),
        eval_episodes: req.eval_episodes,
        seed: req.seed,
        hidden: req.hidden.clone(),
        clip: req.clip,
        min_sigma: req.min_sigma,
        log_likelihood_before: fit.initial_log_likelihood,
        log_likelihood_after: fit.final_log_likelihood,
    };
    write_record(&req.out, &record)?;
    Ok(record)
}

/// `episodes` full episodes (to truncation, so the data also covers holding the goal) of
/// `task`'s scripted policy with N(0, noise²) added to each action and clipped to [-1, 1];
/// the pairs are the observations and the executed actions.
pub fn collect(task: &str, episodes: usize, noise: f64, seed: u64) -> Result<Demonstrations> {
    let mut env = iob_metaworld::make(task)?;
    env.seed(seed + COLLECT_SEED_OFFSET);
    let policy = iob_metaworld::policies::policy_for(task)?;
    let normal =
        Normal::new(0.0, noise).with_context(|| format!("--noise must be >= 0, got {noise}"))?;
    let mut rng = iob_agent::rng::rng_for(seed, 3);
    let mut data = Demonstrations::new(OBS_DIM, ACTION_DIM);
    for _ in 0..episodes {
        env.reset_random()?;
        loop {
            let obs = *env.obs();
            let action: Vec<f64> = policy
                .act(&obs)
                .iter()
                .map(|a| (a + normal.sample(&mut rng)).clamp(-1.0, 1.0))
                .collect();
            data.push(&obs, &action);
            if env.step_info(&action)?.truncated {
                break;
            }
        }
    }
    Ok(data)
}

fn load_source(path: &Path) -> Result<ActorSource> {
    ActorSource::load(path, OBS_DIM, ACTION_DIM, Device::Cpu)
        .with_context(|| format!("cannot load the source policy {}", path.display()))
}

/// `tanh(mean)` of the source at `obs`, and its log-std there.
fn deterministic_action(source: &ActorSource, obs: &[f64]) -> Result<(Vec<f64>, Vec<f32>)> {
    let x: Vec<f32> = obs.iter().map(|&v| v as f32).collect();
    let out = source.gaussian(&x, 1)?;
    let action = out.mean.iter().map(|&m| f64::from(m).tanh()).collect();
    Ok((action, out.log_std))
}

fn write_record(weights: &Path, record: &impl Serialize) -> Result<PathBuf> {
    let path = weights.with_extension("json");
    let text = serde_json::to_string_pretty(record)?;
    std::fs::write(&path, text + "\n")
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path)
}

/// `iob sources eval --json`: exactly these keys.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SourceEval {
    pub task: String,
    pub source: String,
    pub episodes: usize,
    pub success_rate: f64,
    pub mean_return: f64,
}

/// `iob sources eval`: runs `source` (a file written by `iob`, or `scripted:TASK`)
/// deterministically on `task` for `episodes` episodes seeded `seed`.
///
/// `clip` (scripted sources only) acts with the script's action clipped to ±clip: the
/// deterministic action tanh(atanh(clip(a, ±c))) of a `kind = "scripted"` source with
/// `clip = c`. Without it the script acts as Meta-World's does (clipped to ±1).
pub fn eval_source(
    source: &str,
    task: &str,
    episodes: usize,
    seed: u64,
    clip: Option<f64>,
) -> Result<SourceEval> {
    // One state at a time: a libtorch thread pool only adds contention.
    iob_agent::set_threads(1);
    if let Some(c) = clip {
        if !source.starts_with("scripted:") {
            bail!(
                "--clip {c} applies to scripted sources only (an actor file acts with tanh of its mean); drop it or pass scripted:TASK"
            );
        }
        if !(c > 0.0 && c <= 1.0) {
            bail!("--clip {c} must be in (0, 1], as a scripted source's `clip` is");
        }
    }
    let summary: RolloutSummary = if let Some(script_task) = source.strip_prefix("scripted:") {
        // ±1 is the environment's own clip (`ScriptedPolicy::act`).
        let c = clip.unwrap_or(1.0);
        let policy = iob_metaworld::policies::policy_for(script_task)?;
        rollout_with(task, source, episodes, seed, &mut |obs| {
            Ok(policy.raw_action(obs).map(|a| a.clamp(-c, c)).to_vec())
        })?
    } else {
        let actor = load_source(Path::new(source))?;
        rollout_with(task, source, episodes, seed, &mut |obs| {
            Ok(deterministic_action(&actor, obs)?.0)
        })?
    };
    Ok(SourceEval {
        task: summary.task,
        source: source.to_owned(),
        episodes: summary.episodes,
        success_rate: summary.success_rate,
        mean_return: summary.mean_return,
    })
}

/// What `iob sources train` was asked to do.
#[derive(Debug, Clone)]
pub struct TrainRequest {
    pub task: String,
    pub out: PathBuf,
    /// The config the SAC run starts from (sizes, budgets); task, algorithm, sources, the
    /// stop and the evaluation size are set here.
    pub base: RunConfig,
    pub target_success: f64,
    pub max_steps: u64,
    pub eval_episodes: usize,
    pub progress: bool,
}

/// `<T>.json` of a SAC-trained source.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainRecord {
    pub task: String,
    /// Always `"sac"`.
    pub kind: String,
    pub steps: u64,
    pub updates: u64,
    pub wall_seconds: f64,
    pub target_success: f64,
    pub reached_target: bool,
    /// The last evaluation's success rate (`eval_episodes` episodes).
    pub success_rate: Option<f64>,
    pub eval_episodes: usize,
    pub seed: u64,
    /// The run folder of the training run (config, metrics, checkpoint).
    pub run_dir: PathBuf,
}

/// `iob sources train`: SAC from scratch on `task` until an evaluation reaches the target
/// (the trainer's `run.stop_at_success`) or `max_steps`, then the actor goes to `out`.
pub fn train_source(req: &TrainRequest) -> Result<TrainRecord> {
    let mut config = req.base.clone();
    config.env.task = req.task.clone();
    config.agent.algorithm = Algorithm::Sac;
    config.sources.clear();
    config.run.name = format!("source-{}", req.task);
    config.run.total_env_steps = req.max_steps;
    config.run.eval_episodes = req.eval_episodes;
    config.run.stop_at_success = Some(req.target_success);
    // Validate the changed config the way a file is validated.
    let config = RunConfig::parse(&config.to_toml(), Path::new("<iob sources train>"))?;
    let summary = train(
        &config,
        &TrainOptions {
            out: None,
            progress: req.progress,
        },
    )
    .with_context(|| format!("SAC training on {} failed", req.task))?;
    if let Some(dir) = req.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let actor = summary.run_dir.join("actor.safetensors");
    std::fs::copy(&actor, &req.out)
        .with_context(|| format!("cannot copy {} to {}", actor.display(), req.out.display()))?;
    let reached = summary
        .final_success_rate
        .is_some_and(|s| s >= req.target_success);
    let record = TrainRecord {
        task: req.task.clone(),
        kind: "sac".into(),
        steps: summary.env_steps,
        updates: summary.updates,
        wall_seconds: summary.wall_seconds,
        target_success: req.target_success,
        reached_target: reached,
        success_rate: summary.final_success_rate,
        eval_episodes: req.eval_episodes,
        seed: config.run.seed,
        run_dir: summary.run_dir,
    };
    write_record(&req.out, &record)?;
    if !reached {
        bail!(
            "SAC on {} did not reach success {} in {} env steps (last evaluation {:?}); the actor was written to {} anyway",
            req.task,
            req.target_success,
            record.steps,
            record.success_rate,
            req.out.display()
        );
    }
    Ok(record)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_train_config_is_sac_without_sources() {
        let c = RunConfig::parse(DEFAULT_TRAIN_CONFIG, Path::new("default.toml")).unwrap();
        assert_eq!(c.agent.algorithm, Algorithm::Sac);
        assert!(c.sources.is_empty());
    }

    #[test]
    fn collection_executes_the_noisy_script_to_truncation() {
        let clean = collect("push-v3", 1, 0.0, 3).unwrap();
        let noisy = collect("push-v3", 1, 0.1, 3).unwrap();
        assert_eq!(clean.len(), 500);
        assert_eq!(noisy.len(), 500);
        assert!(noisy.actions.iter().all(|a| (-1.0..=1.0).contains(a)));
        // Same reset (same seed), so the first observation agrees and the first action
        // differs by the noise alone.
        assert_eq!(clean.obs[..OBS_DIM], noisy.obs[..OBS_DIM]);
        let diff: f32 = (0..ACTION_DIM)
            .map(|i| (clean.actions[i] - noisy.actions[i]).abs())
            .sum();
        assert!(diff > 0.0 && diff < 1.0, "{diff}");
    }

    #[test]
    fn unknown_sources_and_tasks_are_named() {
        let err = eval_source("no/such.safetensors", "push-v3", 1, 0, None).unwrap_err();
        assert!(
            format!("{err:#}").contains("no/such.safetensors"),
            "{err:#}"
        );
        let err = eval_source("scripted:fly-v3", "push-v3", 1, 0, None).unwrap_err();
        assert!(format!("{err:#}").contains("fly-v3"), "{err:#}");
        let err = eval_source("scripted:fly-v3", "push-v3", 1, 0, Some(0.6)).unwrap_err();
        assert!(format!("{err:#}").contains("fly-v3"), "{err:#}");
    }

    #[test]
    fn a_clip_of_one_is_the_script_as_it_acts_and_a_tighter_one_acts_less() {
        let plain = eval_source("scripted:reach-v3", "reach-v3", 2, 3, None).unwrap();
        let at_one = eval_source("scripted:reach-v3", "reach-v3", 2, 3, Some(1.0)).unwrap();
        // Meta-World's own rollout of the script (its `act`, clipped to ±1).
        let reference = iob_metaworld::cli::rollout(
            "reach-v3",
            iob_metaworld::cli::PolicyKind::Scripted,
            Some("reach-v3"),
            2,
            3,
        )
        .unwrap();
        for r in [&plain, &at_one] {
            assert_eq!(r.success_rate, reference.success_rate);
            assert_eq!(r.mean_return, reference.mean_return);
        }
        // Reach's proportional controller saturates far from the goal, so at ±0.05 the hand
        // moves a twentieth as fast and misses goals it reaches within 500 steps at ±1.
        let tight = eval_source("scripted:reach-v3", "reach-v3", 2, 3, Some(0.05)).unwrap();
        assert!(
            tight.success_rate < plain.success_rate,
            "{tight:?} {plain:?}"
        );
    }

    #[test]
    fn a_clip_is_refused_for_actor_files_and_outside_zero_to_one() {
        let err =
            eval_source("sources/push-v3.safetensors", "push-v3", 1, 0, Some(0.6)).unwrap_err();
        assert!(
            format!("{err:#}").contains("scripted sources only"),
            "{err:#}"
        );
        for c in [0.0, 1.5, f64::NAN] {
            let err = eval_source("scripted:push-v3", "push-v3", 1, 0, Some(c)).unwrap_err();
            assert!(format!("{err:#}").contains("(0, 1]"), "{c}: {err:#}");
        }
    }
}
