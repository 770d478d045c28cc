//! `iob sources ...`: make and measure source policies. Flag parsing only; the work is in
//! `iob_runtime::sources_zoo` and `iob_runtime::guidance_probe`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Subcommand;
use iob_config::RunConfig;
use iob_metaworld::policies::DEFAULT_ATANH_CLIP;
use iob_runtime::guidance_probe::{self, ProbeRequest};
use iob_runtime::sources_zoo::{
    DEFAULT_TRAIN_CONFIG, DistillRequest, TrainRequest, distill_source, eval_source, train_source,
};

#[derive(Subcommand)]
pub enum SourcesCommand {
    /// Behaviour-clone TASK's scripted policy into an actor with a learned σ (a cheap
    /// stand-in for a SAC-trained source); writes the weights and a .json record beside them.
    Distill {
        #[arg(long)]
        task: String,
        /// Weights to write (default: sources/<TASK>.safetensors).
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
        /// Episodes of the noisy script to collect (500 steps each).
        #[arg(long, default_value_t = 100)]
        episodes: usize,
        /// σ of the Gaussian noise added to the script's actions while collecting.
        #[arg(long, default_value_t = 0.1)]
        noise: f64,
        /// Passes over the collected data.
        #[arg(long, default_value_t = 50)]
        epochs: usize,
        /// Hidden layer widths of the actor.
        #[arg(long, value_delimiter = ',', default_value = "256,256")]
        hidden: Vec<usize>,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value_t = 256)]
        batch_size: usize,
        #[arg(long, default_value_t = 1e-3)]
        learning_rate: f64,
        /// Targets are clipped to ±CLIP before atanh (default: the scripted sources' clip,
        /// so the distilled mean is the mean a `kind = "scripted"` source has).
        #[arg(long, default_value_t = DEFAULT_ATANH_CLIP)]
        clip: f64,
        /// Floor of the learned pre-tanh σ.
        #[arg(long, default_value_t = 0.05)]
        min_sigma: f64,
        /// Evaluation episodes (deterministic tanh(mean), seeded --seed).
        #[arg(long, default_value_t = 20)]
        eval_episodes: usize,
    },
    /// Train a source with SAC from scratch on TASK until an evaluation reaches the target
    /// success; writes the actor and a .json record beside it.
    Train {
        #[arg(long)]
        task: String,
        /// Weights to write (default: sources/<TASK>.safetensors).
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
        /// Base run config (default: configs/curve-push-back-sac.toml, built in); its task,
        /// algorithm, sources and stop are replaced.
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        #[arg(long, default_value_t = 0.9)]
        target_success: f64,
        /// Environment-step budget.
        #[arg(long, default_value_t = 100_000)]
        max_steps: u64,
        /// Override run.seed.
        #[arg(long)]
        seed: Option<u64>,
        /// Episodes per evaluation.
        #[arg(long, default_value_t = 20)]
        eval_episodes: usize,
        /// Do not draw a progress bar.
        #[arg(long)]
        no_progress: bool,
    },
    /// Run a source deterministically on a task: tanh of its mean (or the script's action).
    Eval {
        /// An actor file written by iob, or scripted:TASK.
        #[arg(long, value_name = "FILE|scripted:TASK")]
        source: String,
        #[arg(long)]
        task: String,
        #[arg(long, default_value_t = 20)]
        episodes: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Scripted sources only: act with the script's action clipped to ±CLIP, the
        /// deterministic action of a `kind = "scripted"` source with `clip = CLIP`
        /// (without it, the script as Meta-World runs it, clipped to ±1).
        #[arg(long)]
        clip: Option<f64>,
        /// Print one JSON object {task, source, episodes, success_rate, mean_return}.
        #[arg(long)]
        json: bool,
    },
    /// Which policy eq. 6 picks where each candidate acts: loads an IOB or CUP run's latest
    /// checkpoint, lets every source and the target policy act on the run's task, and
    /// scores all candidates at every state visited with the run's critics.
    Probe {
        /// The run folder (config.toml and checkpoints/latest.safetensors).
        #[arg(long, value_name = "DIR")]
        run: PathBuf,
        /// Episodes each candidate acts.
        #[arg(long, default_value_t = 10)]
        episodes: usize,
        /// Seeds the episodes (every candidate sees the same goals) and eq. 6's samples.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// States of each successful source episode, and of each of the target policy's
        /// episodes, at which the critics' view of a source's action is checked against
        /// Monte-Carlo returns (0: no check).
        #[arg(long, default_value_t = 3)]
        one_step_states: usize,
        /// Score with the target critics (Polyak averages) instead of the critics the
        /// update's eq. 6 uses.
        #[arg(long)]
        target_critics: bool,
        /// Print one JSON object {run_dir, task, algorithm, env_step, alpha, target_critics,
        /// candidates, rollouts: [{policy, episodes, success_rate, mean_return, wins,
        /// wins_until_success, advantage_over_target, q_over_target, mean_q_over_target,
        /// one_step, one_step_by_source}]}.
        #[arg(long)]
        json: bool,
    },
}

fn default_out(task: &str, out: Option<PathBuf>) -> PathBuf {
    out.unwrap_or_else(|| PathBuf::from("sources").join(format!("{task}.safetensors")))
}

pub fn run(cmd: SourcesCommand) -> Result<()> {
    // SAFETY: single-threaded here, before any MuJoCo use.
    unsafe { iob_metaworld::cli::mujoco_log_to_stderr_only() };
    match cmd {
        SourcesCommand::Distill {
            task,
            out,
            episodes,
            noise,
            epochs,
            hidden,
            seed,
            batch_size,
            learning_rate,
            clip,
            min_sigma,
            eval_episodes,
        } => {
            let out = default_out(&task, out);
            let r = distill_source(&DistillRequest {
                task,
                out: out.clone(),
                episodes,
                noise,
                epochs,
                hidden,
                seed,
                batch_size,
                learning_rate,
                clip,
                min_sigma,
                eval_episodes,
            })?;
            println!(
                "distilled {} from {} steps in {:.0} s: success {:.2} over {} episodes, mean σ {:.3}; wrote {}",
                r.task,
                r.steps_collected,
                r.wall_seconds,
                r.success_rate,
                r.eval_episodes,
                r.mean_sigma,
                out.display()
            );
        }
        SourcesCommand::Train {
            task,
            out,
            config,
            target_success,
            max_steps,
            seed,
            eval_episodes,
            no_progress,
        } => {
            let mut base = match &config {
                Some(path) => RunConfig::load(path)?,
                None => RunConfig::parse(
                    DEFAULT_TRAIN_CONFIG,
                    std::path::Path::new("configs/curve-push-back-sac.toml (built in)"),
                )?,
            };
            if let Some(seed) = seed {
                base.run.seed = seed;
            }
            let out = default_out(&task, out);
            let r = train_source(&TrainRequest {
                task,
                out: out.clone(),
                base,
                target_success,
                max_steps,
                eval_episodes,
                progress: !no_progress,
            })?;
            println!(
                "trained {} with SAC for {} env steps in {:.0} s: success {:.2}; wrote {}",
                r.task,
                r.steps,
                r.wall_seconds,
                r.success_rate.unwrap_or(0.0),
                out.display()
            );
        }
        SourcesCommand::Eval {
            source,
            task,
            episodes,
            seed,
            clip,
            json,
        } => {
            let r = eval_source(&source, &task, episodes, seed, clip)
                .with_context(|| format!("evaluating {source} on {task} failed"))?;
            if json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                println!(
                    "{} on {}: {} episodes, success rate {:.3}, mean return {:.2}",
                    r.source, r.task, r.episodes, r.success_rate, r.mean_return
                );
            }
        }
        SourcesCommand::Probe {
            run,
            episodes,
            seed,
            one_step_states,
            target_critics,
            json,
        } => {
            let probe = guidance_probe::probe(&ProbeRequest {
                run_dir: run.clone(),
                episodes,
                seed,
                one_step_states,
                target_critics,
            })
            .with_context(|| format!("probing the guidance of {} failed", run.display()))?;
            if json {
                println!("{}", serde_json::to_string(&probe)?);
            } else {
                print!("{}", guidance_probe::render(&probe));
            }
        }
    }
    Ok(())
}
