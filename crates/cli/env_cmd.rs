//! `iob env ...`: Meta-World environment tools. Flag parsing only; the work is in
//! `iob_metaworld::cli`.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Result;
use clap::{Subcommand, ValueEnum};
use iob_metaworld::cli::{self, PolicyKind};

#[derive(Subcommand)]
pub enum EnvCommand {
    /// Print the names of the ported tasks, one per line.
    List,
    /// Replay an episode from JSON {"task", "rand_vec", "actions"}; print JSON lines: the
    /// reset observation, then obs/reward/success/truncated/info per step.
    Replay {
        /// The episode file.
        #[arg(long)]
        input: PathBuf,
    },
    /// Run episodes with random resets and report the success rate and mean return.
    Rollout {
        #[arg(long)]
        task: String,
        #[arg(long, value_enum, default_value_t = Policy::Scripted)]
        policy: Policy,
        /// Run this task's scripted policy on `--task` instead of its own (how good a
        /// candidate source policy is on a target task).
        #[arg(long, value_name = "TASK")]
        policy_task: Option<String>,
        #[arg(long, default_value_t = 10)]
        episodes: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Print one JSON line instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Step one env on one thread with random actions; compare with bare physics.
    Bench {
        #[arg(long)]
        task: String,
        #[arg(long, default_value_t = 20_000)]
        steps: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Print one JSON line instead of text.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Clone, Copy, ValueEnum)]
pub enum Policy {
    /// The task's Meta-World scripted policy.
    Scripted,
    /// Uniform random actions.
    Random,
}

pub fn run(cmd: EnvCommand) -> Result<()> {
    // SAFETY: single-threaded here, before any MuJoCo use.
    unsafe { cli::mujoco_log_to_stderr_only() };
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    match cmd {
        EnvCommand::List => cli::list(&mut out)?,
        EnvCommand::Replay { input } => cli::replay(&input, &mut out)?,
        EnvCommand::Rollout {
            task,
            policy,
            policy_task,
            episodes,
            seed,
            json,
        } => {
            let policy = match policy {
                Policy::Scripted => PolicyKind::Scripted,
                Policy::Random => PolicyKind::Random,
            };
            let summary = cli::rollout(&task, policy, policy_task.as_deref(), episodes, seed)?;
            if json {
                writeln!(out, "{}", serde_json::to_string(&summary)?)?;
            } else {
                writeln!(
                    out,
                    "{} ({} policy): {} episodes, success rate {:.3}, mean return {:.2}",
                    summary.task,
                    summary.policy,
                    summary.episodes,
                    summary.success_rate,
                    summary.mean_return
                )?;
            }
        }
        EnvCommand::Bench {
            task,
            steps,
            seed,
            json,
        } => {
            let summary = cli::bench(&task, steps, seed)?;
            if json {
                writeln!(out, "{}", serde_json::to_string(&summary)?)?;
            } else {
                writeln!(
                    out,
                    "{}: {} steps, {:.0} steps/s; bare physics {:.0} steps/s ({:.2}x)",
                    summary.task,
                    summary.steps,
                    summary.steps_per_sec,
                    summary.physics_steps_per_sec,
                    summary.steps_per_sec / summary.physics_steps_per_sec
                )?;
            }
        }
    }
    out.flush()?;
    Ok(())
}
