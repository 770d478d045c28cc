//! Evaluations, checkpoints and the end of a run, one way for `iob train` and `iob learner`:
//! a [`RunEnd`] owns the evaluation environment and remembers what this process last
//! evaluated and checkpointed, and [`RunEnd::finish`] ends a run (the final evaluation, the
//! final checkpoint, `actor.safetensors`) and returns the [`TrainSummary`] for
//! `summary.json`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use iob_agent::{Agent, EvalResult, ReplayBuffer};
use iob_config::RunConfig;
use iob_env::Environment;
use serde::{Deserialize, Serialize};

use crate::metrics::EvalRecord;
use crate::run_dir::{CsvLog, RunDir, write_checkpoint};

/// Name of the newest full checkpoint inside `<run>/checkpoints/`.
pub const LATEST: &str = "latest.safetensors";

/// A run folder that can be continued: its resolved config and its latest checkpoint.
pub struct Resumable {
    pub run: RunDir,
    pub config: RunConfig,
    pub checkpoint: PathBuf,
}

impl Resumable {
    /// Opens `run_dir` for resume by either role; fails, naming the missing file, when it
    /// is not a run folder or has no checkpoint yet.
    pub fn open(run_dir: &Path) -> Result<Self> {
        let run = RunDir::open(run_dir)?;
        let config = RunConfig::load(run.root().join("config.toml"))?;
        let checkpoint = run.checkpoints().join(LATEST);
        if !checkpoint.is_file() {
            bail!(
                "{} has no checkpoint to resume from ({} is missing)",
                run_dir.display(),
                checkpoint.display()
            );
        }
        Ok(Self {
            run,
            config,
            checkpoint,
        })
    }
}

/// The summary written to `summary.json` and returned to the caller.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainSummary {
    pub run_dir: PathBuf,
    pub task: String,
    pub algorithm: String,
    pub env_steps: u64,
    pub updates: u64,
    pub episodes: u64,
    pub wall_seconds: f64,
    pub env_steps_per_sec: f64,
    /// The first evaluation (env step) with a success rate above zero.
    pub first_success_step: Option<u64>,
    pub best_success_rate: Option<f64>,
    /// The evaluation at the end of training.
    pub final_success_rate: Option<f64>,
    pub final_mean_return: Option<f64>,
    /// Whether the run stopped early (Ctrl-C / SIGTERM) after a final checkpoint.
    pub interrupted: bool,
    /// Whether an evaluation reached `run.stop_at_success` before the budget was spent.
    #[serde(default)]
    pub stopped_at_success: bool,
}

/// A role's counters, saved beside each checkpoint; they hold the evaluation record.
pub trait Counters: Serialize {
    fn eval_record(&mut self) -> &mut EvalRecord;
}

/// How a run came to its end, and what it did, for [`RunEnd::finish`].
pub struct Outcome {
    /// When this process started training, and at which env step.
    pub started: Instant,
    pub start_steps: u64,
    pub episodes: u64,
    /// Stopped by Ctrl-C / SIGTERM: no final evaluation.
    pub interrupted: bool,
    pub stopped_at_success: bool,
    /// The evaluation at this step is done already: report this process's last one rather
    /// than evaluate again.
    pub evaluated_now: bool,
}

/// The evaluation environment and the checkpoint files of a run, with what this process
/// last evaluated and checkpointed.
pub struct RunEnd {
    eval_env: Box<dyn Environment>,
    root: PathBuf,
    checkpoints: PathBuf,
    /// The role's counters file beside [`LATEST`].
    state_file: &'static str,
    seed: u64,
    eval_episodes: usize,
    checkpoint_replay: bool,
    task: String,
    algorithm: String,
    /// `(env step, updates)` of this process's newest evaluation, and its result.
    evaluated: Option<((u64, u64), EvalResult)>,
    /// `(env step, updates)` of this process's newest checkpoint.
    checkpointed_at: Option<(u64, u64)>,
}

impl RunEnd {
    pub fn new(
        config: &RunConfig,
        run: &RunDir,
        eval_env: Box<dyn Environment>,
        state_file: &'static str,
    ) -> Self {
        Self {
            eval_env,
            root: run.root().to_owned(),
            checkpoints: run.checkpoints(),
            state_file,
            seed: config.run.seed,
            eval_episodes: config.run.eval_episodes,
            checkpoint_replay: config.run.checkpoint_replay,
            task: config.env.task.clone(),
            algorithm: format!("{:?}", config.agent.algorithm).to_lowercase(),
            evaluated: None,
            checkpointed_at: None,
        }
    }

    /// `(env step, updates)` of this process's newest evaluation.
    pub fn evaluated_at(&self) -> Option<(u64, u64)> {
        self.evaluated.map(|(at, _)| at)
    }

    /// Evaluates `agent` at env step `t` ([`EvalRecord::evaluate`]: `run.eval_episodes`
    /// episodes seeded from `(run.seed, t)`), records it in `record` and appends it to `log`.
    pub fn evaluate(
        &mut self,
        agent: &mut Agent,
        record: &mut EvalRecord,
        t: u64,
        log: &mut CsvLog,
    ) -> Result<EvalResult> {
        let r = record.evaluate(
            agent,
            &mut self.eval_env,
            self.seed,
            t,
            self.eval_episodes,
            log,
        )?;
        self.evaluated = Some(((t, agent.updates()), r));
        Ok(r)
    }

    /// Writes the checkpoint of the agent and its replay (the rows with
    /// `run.checkpoint_replay`), and the role's counters, crash-safe (see
    /// [`write_checkpoint`]): a process stopped at any point leaves a pair that a resume
    /// can use.
    pub fn checkpoint(
        &mut self,
        agent: &Agent,
        replay: &ReplayBuffer,
        state: &impl Serialize,
    ) -> Result<()> {
        let with_rows = self.checkpoint_replay;
        let path = write_checkpoint(
            &self.checkpoints,
            LATEST,
            self.state_file,
            |p| Ok(agent.save_checkpoint(p, replay, with_rows)?),
            state,
        )?;
        let at = (replay.inserted(), agent.updates());
        self.checkpointed_at = Some(at);
        tracing::info!(env_step = at.0, updates = at.1, path = %path.display(), "checkpoint");
        Ok(())
    }

    /// Ends the run where `agent` and `replay` stand (the env step is the transitions
    /// `replay` has taken in): the final evaluation (none when interrupted or when
    /// `run.eval_episodes` is 0), a final checkpoint unless this process has just written
    /// one, and the trained actor as `actor.safetensors`. Returns the summary; the caller
    /// writes it.
    pub fn finish<S: Counters>(
        &mut self,
        agent: &mut Agent,
        replay: &ReplayBuffer,
        state: &mut S,
        eval_log: &mut CsvLog,
        outcome: &Outcome,
    ) -> Result<TrainSummary> {
        let t = replay.inserted();
        let final_eval = if outcome.interrupted || self.eval_episodes == 0 {
            None
        } else if outcome.evaluated_now {
            self.evaluated.map(|(_, r)| r)
        } else {
            Some(self.evaluate(agent, state.eval_record(), t, eval_log)?)
        };
        if self.checkpointed_at != Some((t, agent.updates())) {
            self.checkpoint(agent, replay, state)?;
        }
        agent
            .export_actor(&self.root.join("actor.safetensors"))
            .context("cannot export the trained actor")?;
        let wall = outcome.started.elapsed().as_secs_f64();
        let record = state.eval_record();
        Ok(TrainSummary {
            run_dir: self.root.clone(),
            task: self.task.clone(),
            algorithm: self.algorithm.clone(),
            env_steps: t,
            updates: agent.updates(),
            episodes: outcome.episodes,
            wall_seconds: wall,
            env_steps_per_sec: (t - outcome.start_steps) as f64 / wall.max(1e-9),
            first_success_step: record.first_success_step,
            best_success_rate: record.best_success,
            final_success_rate: final_eval.map(|r| r.success_rate),
            final_mean_return: final_eval.map(|r| r.mean_return),
            interrupted: outcome.interrupted,
            stopped_at_success: outcome.stopped_at_success,
        })
    }
}
