//! The single-process trainer behind `iob train`: environments, replay and learner in one
//! process (Algorithm 2), with periodic evaluation, CSV metrics, checkpoints and a summary
//! in a run folder. It is the reference the distributed runtime is compared against.
//!
//! The trainer wires the three roles in one process: the [`Behavior`] acts on the
//! [`Agent`]'s current networks at every step, each step's f64 transitions go into the
//! [`ReplayBuffer`] (converted to f32 there, once), and every update samples from it.
//! Evaluations go to the evaluator ([`crate::evaluator`], on its own thread by default),
//! and their results are recorded as they come back; a checkpoint waits for those asked for
//! before it, and with `run.stop_at_success` every evaluation is waited for.
//!
//! Resume is exact: checkpoints are taken only when every environment is at the start of an
//! episode, and at each such boundary the environments are reseeded from `(seed, step)`, so
//! a run resumed from a checkpoint draws the same episodes as one that never stopped.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, Result};
use iob_agent::{Agent, Behavior, Mode, Phase, ReplayBuffer, Rollouts, Transition};
use iob_config::{ContinualSection, RunConfig};
use iob_env::{Environment, VecEnv};
use serde::{Deserialize, Serialize};

use crate::envs::{make_run_env, make_sources};
use crate::metrics::{
    EvalRecord, MetricsWindow, behavior_columns, boundary_seed, candidate_columns, next_multiple,
    option_columns, progress_bar,
};
use crate::run_dir::{CsvLog, RunDir, read_checkpoint_state};
use crate::run_end::Resumable;
use crate::run_end::{Counters, Outcome, RunEnd};
pub use crate::run_end::{LATEST, TrainSummary};
/// The trainer's own counters, saved beside each checkpoint.
const TRAINER_STATE: &str = "trainer.json";

/// What `iob train` was asked to do.
#[derive(Debug, Clone, Default)]
pub struct TrainOptions {
    /// Run folder to create (default: `<run.out_dir>/<run.name>-<time>`).
    pub out: Option<PathBuf>,
    /// Show a progress bar on stderr (it hides itself when stderr is not a terminal).
    pub progress: bool,
}

/// The trainer's counters, part of a checkpoint.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
struct TrainerState {
    env_steps: u64,
    episodes: u64,
    /// Fractional updates owed when `updates_per_step` is not an integer.
    update_credit: f64,
    #[serde(flatten)]
    eval: EvalRecord,
}

impl Counters for TrainerState {
    fn eval_record(&mut self) -> &mut EvalRecord {
        &mut self.eval
    }
}

/// Trains from scratch into a new run folder.
pub fn train(config: &RunConfig, options: &TrainOptions) -> Result<TrainSummary> {
    let run = RunDir::create(config, options.out.as_deref())?;
    Trainer::new(config.clone(), run, None)?.run(options)
}

/// Continues the run in `run_dir` from its latest checkpoint.
pub fn resume(run_dir: &Path, options: &TrainOptions) -> Result<TrainSummary> {
    let Resumable {
        run,
        config,
        checkpoint,
    } = Resumable::open(run_dir)?;
    Trainer::new(config, run, Some(checkpoint))?.run(options)
}

/// The counters that belong to the agent checkpoint just loaded from `dir`, which was
/// taken at env step `env_steps`.
fn read_state(dir: &Path, env_steps: u64) -> Result<TrainerState> {
    read_checkpoint_state(dir, TRAINER_STATE, |state: &TrainerState| {
        anyhow::ensure!(
            state.env_steps == env_steps,
            "step {} there, but step {env_steps} in the checkpoint",
            state.env_steps,
        );
        Ok(())
    })
}

struct Trainer {
    config: RunConfig,
    run: RunDir,
    agent: Agent,
    /// The sources and the act stream; acts with the agent's networks as they stand.
    behavior: Behavior,
    /// The transitions the agent learns from; its insert count is the env step.
    replay: ReplayBuffer,
    envs: VecEnv<Box<dyn Environment>>,
    /// Evaluation, checkpoints and the end of the run.
    end: RunEnd,
    state: TrainerState,
    /// Steps taken by each environment in its current episode.
    episode_steps: Vec<usize>,
    episode_return: Vec<f64>,
    episode_success: Vec<bool>,
    /// CSV column per guidance candidate (Figure 5); empty for SAC.
    candidate_names: Vec<String>,
    /// The share of env steps Behavior-π took from each candidate (empty for SAC).
    behavior_names: Vec<String>,
    /// HAAR's high-level columns of `updates.csv` (empty for the other algorithms).
    option_names: Vec<String>,
    /// MAMBA's roll-in/roll-out episodes (`None` for the other algorithms): the sources act
    /// in the roll-outs, and their Monte-Carlo returns go to the agent's V^k.
    rollouts: Option<Rollouts>,
    /// Every task of a continual sequence, evaluated at each evaluation.
    curve: Option<SequenceCurve>,
}

impl Trainer {
    fn new(config: RunConfig, run: RunDir, checkpoint: Option<PathBuf>) -> Result<Self> {
        iob_agent::set_threads(config.run.threads);
        let device = iob_agent::parse_device(&config.run.device)?;
        let n = config.env.envs_per_actor;
        let envs: Vec<Box<dyn Environment>> = (0..n)
            .map(|_| make_run_env(&config))
            .collect::<Result<_>>()?;
        let (obs_dim, act_dim) = (envs[0].obs_dim(), envs[0].action_dim());
        let horizon = envs[0].max_episode_steps();
        let sources = make_sources(&config, obs_dim, act_dim)?;
        let (cfg, seed) = (&config.agent, config.run.seed);
        let mut behavior = Behavior::new(cfg, obs_dim, act_dim, sources, seed)
            .context("cannot build the behaviour policy")?;
        let mut agent = Agent::new(cfg, obs_dim, act_dim, behavior.source_count(), device, seed)
            .context("cannot build the agent")?;
        if cfg.algorithm.acts_through_sources() {
            // MULTIPOLAR's learner acts at next states too, and MULTIPOLAR and HAAR evaluate
            // inline through their sources: the learner's own instances of them.
            agent
                .attach_sources(make_sources(&config, obs_dim, act_dim)?)
                .context("cannot give the learner its source policies")?;
        }
        let mut replay = agent.new_replay();
        let mut state = TrainerState::default();
        if let (Some(c), None) = (&config.continual, &checkpoint) {
            start_task(&mut agent, c)?;
        }
        if let Some(path) = &checkpoint {
            agent
                .load_checkpoint(path, &mut replay, &mut behavior)
                .with_context(|| format!("cannot resume from {}", path.display()))?;
            state = read_state(&run.checkpoints(), replay.inserted())?;
            // Rows logged after the checkpoint are logged again by this run.
            run.rewind_metrics(state.env_steps)?;
        }
        let at = boundary_seed(config.run.seed, state.env_steps);
        let envs = VecEnv::new(envs, at)?;
        // Reseeded with the environments, at every boundary: a resumed run plans alike.
        let rollouts = cfg
            .algorithm
            .rolls_out_sources()
            .then(|| Rollouts::new(cfg, n, behavior.source_count(), horizon, at))
            .transpose()
            .context("cannot plan MAMBA's roll-outs")?;
        let end = RunEnd::new(&config, &run, make_run_env(&config)?, TRAINER_STATE)?;
        let candidate_names = candidate_columns(&behavior, cfg.algorithm);
        let option_names = option_columns(&behavior, cfg.algorithm);
        let behavior_names = behavior_columns(&behavior, cfg.algorithm);
        let curve = match &config.continual {
            Some(c) if c.curve_episodes > 0 => Some(SequenceCurve::new(&config, c, &run)?),
            _ => None,
        };
        Ok(Self {
            curve,
            episode_steps: vec![0; n],
            episode_return: vec![0.0; n],
            episode_success: vec![false; n],
            config,
            run,
            agent,
            behavior,
            replay,
            envs,
            end,
            state,
            candidate_names,
            behavior_names,
            option_names,
            rollouts,
        })
    }

    fn run(mut self, options: &TrainOptions) -> Result<TrainSummary> {
        let stop = Arc::new(AtomicBool::new(false));
        {
            let stop = stop.clone();
            // A second handler in one process (tests) is refused; the first one still works.
            let _ = ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst));
        }
        let cfg = self.config.clone();
        let total = cfg.run.total_env_steps;
        let progress = progress_bar(options.progress, total, self.state.env_steps);
        let mut update_log = self.run.metrics_log("updates")?;
        let mut episode_log = self.run.metrics_log("episodes")?;
        let mut window = MetricsWindow::new(cfg.agent.algorithm);
        let started = Instant::now();
        let start_steps = self.state.env_steps;
        let mut next_checkpoint = next_multiple(self.state.env_steps, cfg.run.checkpoint_every);
        let (mut interrupted, mut stopped_at_success) = (false, false);
        tracing::info!(
            run = %self.run.root().display(), task = %cfg.env.task, algorithm = ?cfg.agent.algorithm,
            from_step = self.state.env_steps, "training"
        );

        while self.state.env_steps < total {
            self.step_all(&mut episode_log, &mut window)?;
            let t = self.state.env_steps;
            self.maybe_prune(total.saturating_sub(self.retrain_steps()))?;
            progress.set_position(t.min(total));

            if cfg.run.eval_every > 0
                && t / cfg.run.eval_every > (t - self.envs.len() as u64) / cfg.run.eval_every
            {
                self.end.evaluate(&mut self.agent, t)?;
                if let Some(curve) = &mut self.curve {
                    curve.evaluate(&self.agent, t)?;
                }
            }
            // With `run.stop_at_success` each evaluation is waited for, so that where the run
            // stops does not depend on how fast the evaluator is.
            let wait = cfg.run.stop_at_success.is_some();
            if let Some((_, r)) = self.end.record_evaluations(&mut self.state.eval, wait)? {
                progress.set_message(format!("success {:.2}", r.success_rate));
                // Stops at once (the evaluated actor is the one exported), so the final
                // checkpoint may fall mid-episode, as one at the end of the budget may.
                if cfg.run.stop_at_success.is_some_and(|s| r.success_rate >= s) && t < total {
                    stopped_at_success = true;
                    tracing::info!(
                        env_step = t,
                        success = r.success_rate,
                        "reached run.stop_at_success"
                    );
                    break;
                }
            }
            if t / cfg.run.log_every > (t - self.envs.len() as u64) / cfg.run.log_every {
                let elapsed = started.elapsed().as_secs_f64().max(1e-9);
                update_log.write(&window.row(
                    t,
                    self.agent.updates(),
                    (t - start_steps) as f64 / elapsed,
                    &self.candidate_names,
                    &self.option_names,
                    Some(&self.behavior_names),
                ))?;
                window = MetricsWindow::new(cfg.agent.algorithm);
            }
            let at_boundary = self.episode_steps.iter().all(|&s| s == 0);
            if at_boundary && next_checkpoint.is_some_and(|c| t >= c) {
                // Crash-safe: a crash at any point leaves a pair `resume` can use.
                self.end
                    .checkpoint(&self.agent, &self.replay, &self.behavior, &mut self.state)?;
                next_checkpoint = next_multiple(t, cfg.run.checkpoint_every);
            }
            if stop.load(Ordering::SeqCst) && at_boundary {
                interrupted = true;
                tracing::warn!(env_step = t, "interrupted: writing a final checkpoint");
                break;
            }
        }
        progress.finish_and_clear();
        // HAAR holds the steps of open option blocks back until they close: a run that ends
        // mid-episode closes them where they stand, so that every step taken is stored.
        for t in self.behavior.flush_blocks() {
            self.replay.push(&t)?;
        }
        if !interrupted {
            // A task of a PackNet sequence ends pruned, however it ends.
            self.maybe_prune(0)?;
        }

        let outcome = Outcome {
            started,
            start_steps,
            episodes: self.state.episodes,
            interrupted,
            stopped_at_success,
        };
        let summary = self.end.finish(
            &mut self.agent,
            &self.replay,
            &self.behavior,
            &mut self.state,
            &outcome,
        )?;
        self.run.write_summary(&summary)?;
        Ok(summary)
    }

    /// PackNet's retraining steps at the end of a continual task (0 otherwise).
    fn retrain_steps(&self) -> u64 {
        self.config
            .continual
            .as_ref()
            .filter(|c| c.method.packs())
            .map_or(0, |c| c.retrain_steps)
    }

    /// Prunes the task's actor weights (PackNet) once the env step reaches `at`, unless
    /// already pruned (a resumed run after the prune has it in its checkpoint).
    fn maybe_prune(&mut self, at: u64) -> Result<()> {
        let due = self
            .agent
            .packnet()
            .is_some_and(|p| p.phase() == Phase::Train)
            && self.state.env_steps >= at;
        if !due {
            return Ok(());
        }
        let released = self
            .agent
            .packnet_prune()
            .context("cannot prune (PackNet)")?;
        let (free, gone) = released
            .iter()
            .fold((0, 0), |(f, g), r| (f + r.free, g + r.released));
        tracing::info!(
            env_step = self.state.env_steps,
            free_weights = free,
            released = gone,
            "PackNet: pruned the task's weights; retraining the kept ones"
        );
        Ok(())
    }

    /// One step of every environment (Algorithm 2 lines 6-11), then the owed updates
    /// (lines 12-21).
    fn step_all(&mut self, episode_log: &mut CsvLog, window: &mut MetricsWindow) -> Result<()> {
        let obs = self.envs.observations().to_vec();
        let mut acts =
            self.behavior
                .act(&self.agent, &obs, Mode::Explore, self.replay.inserted())?;
        if let Some(rollouts) = self.rollouts.as_mut() {
            // MAMBA's roll-outs: after its switch time, a source acts (counted as guided).
            rollouts.act(&obs, &mut acts)?;
        }
        let actions: Vec<Vec<f64>> = acts.iter().map(|a| a.action.clone()).collect();
        let steps = self.envs.step(&actions)?;
        for (i, ((act, step), obs)) in acts.into_iter().zip(steps).zip(obs).enumerate() {
            window.record_step(act.guided);
            let s = step.step;
            self.episode_steps[i] += 1;
            self.episode_return[i] += s.reward;
            self.episode_success[i] |= s.success;
            let ended = s.terminated || s.truncated;
            if let Some(rollouts) = self.rollouts.as_mut() {
                let samples = rollouts.observe(i, s.reward, ended);
                self.agent.add_value_samples(&samples)?;
            }
            let t = Transition {
                obs,
                action: act.action,
                reward: s.reward,
                next_obs: s.obs,
                terminated: s.terminated,
                truncated: s.truncated,
                source_mean: act.source_mean,
                source_log_std: act.source_log_std,
                extra: Vec::new(),
            };
            // The step itself, or for HAAR the steps of an option block it closed.
            for t in self.behavior.record(i, t)? {
                self.replay.push(&t)?;
            }
            self.state.env_steps += 1;
            if ended {
                self.state.episodes += 1;
                episode_log.write(&[
                    ("env_step", self.state.env_steps as f64),
                    ("return", self.episode_return[i]),
                    ("success", f64::from(u8::from(self.episode_success[i]))),
                    ("length", self.episode_steps[i] as f64),
                ])?;
                self.episode_steps[i] = 0;
                self.episode_return[i] = 0.0;
                self.episode_success[i] = false;
            }
        }
        if self.episode_steps.iter().all(|&s| s == 0) {
            // An episode boundary for every environment: reseed (see the module comment).
            let at = boundary_seed(self.config.run.seed, self.state.env_steps);
            self.envs.reseed(at)?;
            if let Some(rollouts) = self.rollouts.as_mut() {
                rollouts.reseed(at);
            }
        }
        if self.agent.ready_to_update(&self.replay) {
            self.state.update_credit += self.config.agent.updates_per_step * self.envs.len() as f64;
            while self.state.update_credit >= 1.0 {
                let m = self.agent.update(&self.replay, self.replay.inserted())?;
                window.add(&m);
                self.state.update_credit -= 1.0;
            }
        }
        Ok(())
    }
}

/// Every task of a continual sequence evaluated at each evaluation of a task's run, into
/// `sequence.csv` (`env_step`, `task_index`, `success_rate`, `mean_return`): task `j` with
/// its PackNet view, on the same episodes at every evaluation (seeded from `(seed, j)`).
/// It runs inline and touches neither the agent nor the training environments, so a run
/// learns the same with it or without.
struct SequenceCurve {
    envs: Vec<Box<dyn Environment>>,
    cfg: iob_config::AgentConfig,
    episodes: usize,
    seed: u64,
    log: CsvLog,
}

impl SequenceCurve {
    fn new(config: &RunConfig, c: &ContinualSection, run: &RunDir) -> Result<Self> {
        let envs = c
            .sequence
            .iter()
            .enumerate()
            .map(|(j, task)| -> Result<Box<dyn Environment>> {
                Ok(Box::new(iob_env::WithTaskId::new(
                    crate::envs::make_env(task)?,
                    j,
                    c.tasks,
                )?))
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            envs,
            cfg: config.agent.clone(),
            episodes: c.curve_episodes,
            seed: config.run.seed,
            log: run.metrics_log("sequence")?,
        })
    }

    fn evaluate(&mut self, agent: &Agent, t: u64) -> Result<()> {
        let (obs_dim, act_dim) = (agent.obs_dim(), agent.act_dim());
        for (j, env) in self.envs.iter_mut().enumerate() {
            let mut actor =
                iob_agent::EvalActor::new(&self.cfg, obs_dim, act_dim, Vec::new(), agent.device())?;
            actor.load_weights(&agent.task_actor_weights(j)?)?;
            env.seed(crate::evaluator::eval_seed(self.seed, j as u64));
            let r = iob_agent::evaluate(&mut actor, env, self.episodes)
                .with_context(|| format!("cannot evaluate task {j} of the sequence"))?;
            self.log.write(&[
                ("env_step", t as f64),
                ("task_index", j as f64),
                ("success_rate", r.success_rate),
                ("mean_return", r.mean_return),
            ])?;
        }
        Ok(())
    }
}

/// Starts a fresh agent on task `c.task_index` of a continual sequence: from the networks
/// (and PackNet masks) of the task before, with fresh optimisers, α, replay and RNG
/// streams (the agent is new); with PackNet, the task before is frozen and this one trains
/// the weights it released.
fn start_task(agent: &mut Agent, c: &ContinualSection) -> Result<()> {
    if let Some(path) = &c.inherit {
        agent
            .inherit_networks(path)
            .with_context(|| format!("cannot start from the task before ({})", path.display()))?;
    }
    match (
        c.method.packs(),
        agent.packnet().map(|p| (p.state(), p.tasks())),
    ) {
        (false, None) => Ok(()),
        (false, Some(_)) => anyhow::bail!(
            "continual.method {} cannot continue a PackNet checkpoint",
            c.method.name()
        ),
        (true, None) if c.task_index == 0 => Ok(agent.enable_packnet(c.tasks)?),
        (true, None) => anyhow::bail!(
            "the checkpoint of the task before has no PackNet masks (continual.method {})",
            c.method.name()
        ),
        (true, Some((state, tasks))) => {
            anyhow::ensure!(
                tasks == c.tasks && state.task + 1 == c.task_index,
                "the checkpoint of the task before is PackNet at task {} of {tasks}; this run \
                 is task {} of {}",
                state.task,
                c.task_index,
                c.tasks
            );
            Ok(agent.packnet_next_task()?)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_checkpoint_cut_short_between_its_two_files_still_resumes() {
        // The pair read back belongs to an agent checkpoint taken at step 0.
        let state = |env_steps| TrainerState {
            env_steps,
            ..TrainerState::default()
        };
        let dir = tempfile::tempdir().unwrap();
        let write = |name: &str, s: &TrainerState| {
            std::fs::write(dir.path().join(name), serde_json::to_vec(s).unwrap()).unwrap()
        };
        // The old pair's counters beside the new agent checkpoint: refused.
        write(TRAINER_STATE, &state(500));
        let err = read_state(dir.path(), 0).unwrap_err();
        assert!(format!("{err:#}").contains("does not belong"), "{err:#}");
        // With the new counters not yet moved into place: those.
        write("trainer.next.json", &state(0));
        assert_eq!(read_state(dir.path(), 0).unwrap(), state(0));
    }
}
