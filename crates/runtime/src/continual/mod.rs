//! Continual learning (`iob continual run`): one network learns a sequence of tasks in
//! turn (the paper's continual experiment: Fine-tuning, PackNet and PackNet+IOB,
//! Algorithm 3). A suite file names a base run config, the tasks, the budget per task, the
//! methods and the seeds; each (method, seed) is a chain of `iob train` children, one per
//! task, each in its own run folder,
//! `<out_dir>/<method>/seed-<seed>/<i>-<task>/`, started, resumed or skipped according to
//! what it holds, as `iob experiment run` does for a grid; so a stopped sequence resumes
//! mid-task and mid-sequence.
//!
//! Task `i` starts from task `i - 1`'s final checkpoint: its actor and critics (and
//! PackNet's masks), with fresh optimisers, α (so α is per task), replay and RNG streams.
//! Every observation ends with the task's one-hot id. With PackNet, the last
//! `retrain_steps` of each task retrain after pruning; with PackNet+IOB, the earlier tasks'
//! exported policies (their PackNet views) are the sources of IOB.
//!
//! With `suite.reference`, the suite also trains the reference of forward transfer,
//! single-task SAC on each task of the same budget, in
//! `<out_dir>/reference/<task>/sac/seed-<seed>/` (a folder `iob report` reads).
//!
//! At the end of each task every task of the sequence is evaluated (task `j` with its
//! PackNet view, the weights owned by tasks `≤ j`), into `<i>-<task>/sequence_eval.json`,
//! and the chain's `continual_eval.csv` is rewritten from those.
//!
//! Each task run (and reference) keeps its provenance, `<run>/provenance.json`: which
//! chain and task it is, the checkout's commit, and the commit the binary was built from.

mod status;
mod suite;

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, bail, ensure};
use iob_agent::{Agent, EvalActor, evaluate};
use iob_config::{Algorithm, RunConfig};
use iob_env::{Environment, WithTaskId};
use serde::{Deserialize, Serialize};

pub use status::{SuiteProgress, suite_progress};
pub use suite::ContinualSuite;

use crate::envs::make_env;
use crate::evaluator::eval_seed;
use crate::experiment::{
    Checkout, Provenance, RUNNING_FILE, RunRecord, RunState, claim, config_difference,
    resumed_record, run_state, set_aside, spawn_train, train_command, train_log,
};
use crate::run_dir::write_atomic;
use crate::run_end::LATEST;

/// Each task's evaluation of every task, `<task run>/sequence_eval.json`.
pub const SEQUENCE_EVAL_FILE: &str = "sequence_eval.json";
/// A chain's evaluations through the sequence, `<out_dir>/<method>/seed-<s>/continual_eval.csv`.
pub const CONTINUAL_EVAL_FILE: &str = "continual_eval.csv";

/// A task run's (or reference's) provenance, `<run>/provenance.json`.
pub const PROVENANCE_FILE: &str = "provenance.json";

/// `<run>/provenance.json`: which run of a continual suite a folder is, and what code ran it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ContinualRecord {
    pub suite: String,
    /// `finetune`, `packnet` or `packnet-iob`; `reference` for single-task SAC.
    pub method: String,
    pub seed: u64,
    /// The task's place in the sequence (null for a reference).
    pub task_index: Option<usize>,
    pub task: String,
    /// `commit`, `dirty`, `build_commit`, ..., inline.
    #[serde(flatten)]
    pub provenance: Provenance,
}

impl RunRecord for ContinualRecord {
    fn provenance_mut(&mut self) -> &mut Provenance {
        &mut self.provenance
    }
}

/// How `iob continual run` runs a suite.
#[derive(Debug, Clone)]
pub struct ContinualOptions {
    /// The program whose `train` subcommand runs each task (the running `iob-core`).
    pub exe: PathBuf,
    /// At most this many chains (method, seed) at once.
    pub jobs: usize,
}

/// How a suite went.
#[derive(Debug, Clone, Default)]
pub struct ContinualReport {
    /// Chains whose every task is done.
    pub complete: usize,
    /// Single-task SAC references done.
    pub references: usize,
    /// Task runs trained (started or resumed) by this call.
    pub trained: usize,
    /// Chains and references left alone because another `iob continual run` holds them.
    pub held_elsewhere: usize,
    /// Chains that failed, with the reason.
    pub failed: Vec<(PathBuf, String)>,
    pub interrupted: bool,
}

/// The evaluation of one task of the sequence at the end of a task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskEval {
    pub task_index: usize,
    pub task: String,
    pub success_rate: f64,
    pub mean_return: f64,
}

/// Every task evaluated at the end of task `after_task` (`<task run>/sequence_eval.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SequenceEval {
    pub method: String,
    pub seed: u64,
    pub after_task: usize,
    /// Environment steps of the whole sequence so far.
    pub env_step: u64,
    pub episodes: usize,
    pub tasks: Vec<TaskEval>,
}

/// `iob continual run`: every (method, seed) chain of the suite in turn, at most
/// `options.jobs` chains at once, each task resumed or skipped as its folder says; Ctrl-C /
/// SIGTERM is forwarded to the running tasks, which checkpoint and exit.
pub fn run_continual(
    suite: &ContinualSuite,
    options: &ContinualOptions,
) -> Result<ContinualReport> {
    ensure!(options.jobs >= 1, "--jobs must be at least 1");
    // Resolve every task's config first, so a bad suite fails before anything starts.
    for method in &suite.methods {
        for &seed in &suite.seeds {
            for i in 0..suite.tasks.len() {
                suite.resolve(*method, seed, i)?;
            }
        }
    }
    let references: Vec<(String, u64)> = if suite.reference {
        suite
            .distinct_tasks()
            .into_iter()
            .flat_map(|t| suite.seeds.iter().map(move |s| (t.clone(), *s)))
            .collect()
    } else {
        Vec::new()
    };
    for (task, seed) in &references {
        suite.resolve_reference(task, *seed)?;
    }
    let signals = Arc::new(AtomicUsize::new(0));
    {
        let signals = signals.clone();
        let _ = ctrlc::set_handler(move || {
            signals.fetch_add(1, Ordering::SeqCst);
        });
    }
    let checkout = Checkout::current();
    checkout.warn_if_built_elsewhere(PROVENANCE_FILE);
    let report = Mutex::new(ContinualReport::default());
    let run = Runner {
        suite,
        options,
        signals: &signals,
        report: &report,
        checkout: &checkout,
    };
    let chains: Vec<Job> = suite
        .methods
        .iter()
        .flat_map(|m| suite.seeds.iter().map(move |s| Job::Chain(*m, *s)))
        .chain(references.into_iter().map(|(t, s)| Job::Reference(t, s)))
        .collect();
    let queue = Mutex::new(chains.into_iter());
    std::thread::scope(|scope| {
        for _ in 0..options.jobs {
            scope.spawn(|| {
                loop {
                    if signals.load(Ordering::SeqCst) > 0 {
                        break;
                    }
                    let Some(job) = queue.lock().expect("queue").next() else {
                        break;
                    };
                    let is_reference = matches!(job, Job::Reference(..));
                    let dir = match &job {
                        Job::Chain(method, seed) => suite.chain_dir(*method, *seed),
                        Job::Reference(task, seed) => suite.reference_dir(task, *seed),
                    };
                    // Held while the chain (or reference) trains, so that a second
                    // `iob continual run` of the suite leaves it to this one.
                    let result = match claim(&dir) {
                        Ok(None) => {
                            println!(
                                "skipped {}: another `iob continual run` is training it",
                                dir.display()
                            );
                            report.lock().expect("report").held_elsewhere += 1;
                            continue;
                        }
                        Ok(Some(_lock)) => match job {
                            Job::Chain(method, seed) => run.chain(method, seed),
                            Job::Reference(task, seed) => run.reference(&task, seed),
                        },
                        Err(err) => Err(err),
                    };
                    let mut r = report.lock().expect("report");
                    match result {
                        Ok(true) if is_reference => r.references += 1,
                        Ok(true) => r.complete += 1,
                        Ok(false) => r.interrupted = true,
                        Err(err) => {
                            println!("failed  {}: {err:#}", dir.display());
                            r.failed.push((dir, format!("{err:#}")));
                        }
                    }
                }
            });
        }
    });
    let mut report = report.into_inner().expect("report");
    report.interrupted |= signals.load(Ordering::SeqCst) > 0;
    println!(
        "continual suite {}: {} of {} chains complete, {} references done, {} task runs \
         trained, {} failed{}{}",
        suite.name,
        report.complete,
        suite.methods.len() * suite.seeds.len(),
        report.references,
        report.trained,
        report.failed.len(),
        if report.held_elsewhere > 0 {
            format!(
                ", {} left to another `iob continual run`",
                report.held_elsewhere
            )
        } else {
            String::new()
        },
        if report.interrupted {
            "; interrupted (run again to resume)"
        } else {
            ""
        }
    );
    Ok(report)
}

/// One unit of work of a suite.
enum Job {
    Chain(iob_config::ContinualMethod, u64),
    Reference(String, u64),
}

/// What every job of one `iob continual run` shares.
struct Runner<'a> {
    suite: &'a ContinualSuite,
    options: &'a ContinualOptions,
    signals: &'a AtomicUsize,
    report: &'a Mutex<ContinualReport>,
    /// The checkout the suite was started from.
    checkout: &'a Checkout,
}

impl Runner<'_> {
    /// Trains (or resumes, or skips) the single-task SAC reference on `task`; `Ok(false)`
    /// when stopped by a signal.
    fn reference(&self, task: &str, seed: u64) -> Result<bool> {
        let config = self.suite.resolve_reference(task, seed)?;
        let dir = self.suite.reference_dir(task, seed);
        self.to_budget(&dir, &config, self.record("reference", seed, None, task))
    }

    /// Trains the tasks of one chain in order; `Ok(false)` when stopped by a signal.
    fn chain(&self, method: iob_config::ContinualMethod, seed: u64) -> Result<bool> {
        let suite = self.suite;
        for i in 0..suite.tasks.len() {
            let config = suite.resolve(method, seed, i)?;
            let dir = suite.task_dir(method, seed, i);
            let record = self.record(method.name(), seed, Some(i), &suite.tasks[i]);
            if !self.to_budget(&dir, &config, record)? {
                return Ok(false);
            }
            if !dir.join(SEQUENCE_EVAL_FILE).is_file() {
                let eval = evaluate_sequence(suite, &config, method, seed, i, &dir)?;
                write_atomic(
                    &dir.join(SEQUENCE_EVAL_FILE),
                    &serde_json::to_vec_pretty(&eval)?,
                )?;
                let mean = eval.tasks.iter().map(|t| t.success_rate).sum::<f64>()
                    / eval.tasks.len() as f64;
                println!(
                    "{} seed {seed}: after task {i} ({}), mean success over the {} tasks {mean:.2}",
                    method.name(),
                    suite.tasks[i],
                    eval.tasks.len()
                );
            }
            write_chain_csv(suite, method, seed)?;
        }
        Ok(true)
    }

    /// The provenance a run of this suite starts with now.
    fn record(
        &self,
        method: &str,
        seed: u64,
        task_index: Option<usize>,
        task: &str,
    ) -> ContinualRecord {
        ContinualRecord {
            suite: self.suite.name.clone(),
            method: method.to_owned(),
            seed,
            task_index,
            task: task.to_owned(),
            provenance: Provenance::started(self.checkout),
        }
    }

    /// Brings one run folder to its budget: skipped when done, resumed when partial,
    /// started (a crashed one set aside first) otherwise; `Ok(false)` when stopped by a
    /// signal.
    fn to_budget(&self, dir: &Path, config: &RunConfig, record: ContinualRecord) -> Result<bool> {
        let state = run_state(dir, config.run.total_env_steps);
        match state {
            RunState::Done { .. } => {
                if let Ok(Some(difference)) = config_difference(dir, config) {
                    eprintln!(
                        "warning: {} is done, with a config that differs from what the suite \
                         resolves now ({difference}); kept as it is (move it away to run it again)",
                        dir.display()
                    );
                }
                return Ok(true);
            }
            RunState::Running { pid } => {
                bail!("{} is being trained by process {pid}", dir.display())
            }
            _ => {}
        }
        if self.signals.load(Ordering::SeqCst) > 0 {
            return Ok(false);
        }
        let resume = matches!(state, RunState::Partial { .. });
        let stored_differs = |dir: &Path| {
            config_difference(dir, config)
                .with_context(|| format!("run {} cannot be resumed", dir.display()))
        };
        if resume && let Some(difference) = stored_differs(dir)? {
            bail!(
                "the partial run {} was started with a config ({}) that differs from what the \
                 suite resolves now ({difference}); restore the suite, or move that run folder \
                 away to start it afresh",
                dir.display(),
                dir.join("config.toml").display()
            );
        }
        let missing = suite::missing_inputs(config);
        if !missing.is_empty() {
            let chain = dir.parent().unwrap_or(dir);
            let list: Vec<String> = missing.iter().map(|p| p.display().to_string()).collect();
            bail!(
                "{} cannot start: it reads {} from the chain's earlier tasks, not there \
                 (networks and checkpoints are never committed, so a chain that came with a \
                 clone has its CSVs only); move {} away to train the chain from its first task",
                dir.display(),
                list.join(", "),
                chain.display()
            );
        }
        if matches!(state, RunState::Crashed) {
            set_aside(dir)?;
        }
        let finished = self.train_task(dir, config, resume, record)?;
        self.report.lock().expect("report").trained += 1;
        if !finished {
            return Ok(false);
        }
        ensure!(
            matches!(
                run_state(dir, config.run.total_env_steps),
                RunState::Done { .. }
            ),
            "{} ended without reaching its budget; see {}",
            dir.display(),
            dir.join("logs/train.log").display()
        );
        Ok(true)
    }

    /// Runs one task's `train` child to its end, its provenance written (or its resume
    /// added) first; `Ok(false)` when a signal stopped it.
    fn train_task(
        &self,
        dir: &Path,
        config: &RunConfig,
        resume: bool,
        mut record: ContinualRecord,
    ) -> Result<bool> {
        let record_path = dir.join(PROVENANCE_FILE);
        let command = if resume {
            record = resumed_record(&record_path, || record);
            train_command(&self.options.exe, dir, None)?
        } else {
            train_command(&self.options.exe, dir, Some(config))?
        };
        write_atomic(&record_path, &serde_json::to_vec_pretty(&record)?)?;
        let mut child = spawn_train(command, dir)?;
        println!(
            "{} {} ({}, {} steps)",
            if resume { "resumed" } else { "started" },
            dir.display(),
            config.env.task,
            config.run.total_env_steps
        );
        let mut terminated = false;
        let status = loop {
            if let Some(status) = child.try_wait().context("cannot wait for a task run")? {
                break status;
            }
            if self.signals.load(Ordering::SeqCst) > 0 && !terminated {
                terminated = true;
                crate::launch::terminate(&child);
            }
            std::thread::sleep(Duration::from_millis(100));
        };
        let _ = fs::remove_file(dir.join(RUNNING_FILE));
        ensure!(
            status.success(),
            "{} failed ({status}); log: {}",
            dir.display(),
            train_log(dir).display()
        );
        Ok(!terminated)
    }
}

/// Evaluates every task of the sequence with the final networks of task `after` (task
/// `j` through its PackNet view for PackNet; the network itself for Fine-tuning).
pub fn evaluate_sequence(
    suite: &ContinualSuite,
    config: &RunConfig,
    method: iob_config::ContinualMethod,
    seed: u64,
    after: usize,
    dir: &Path,
) -> Result<SequenceEval> {
    iob_agent::set_threads(config.run.threads);
    let device = iob_agent::parse_device(&config.run.device)?;
    let tasks = suite.tasks.len();
    // The architecture is what matters here: a policy evaluated takes no sources.
    let mut cfg = config.agent.clone();
    cfg.algorithm = Algorithm::Sac;
    let probe = make_env(&suite.tasks[0])?;
    let (obs_dim, act_dim) = (probe.obs_dim() + tasks, probe.action_dim());
    let mut agent = Agent::new(&cfg, obs_dim, act_dim, 0, device, seed)?;
    let checkpoint = dir.join("checkpoints").join(LATEST);
    agent
        .inherit_networks(&checkpoint)
        .with_context(|| format!("cannot read {}", checkpoint.display()))?;
    let mut out = Vec::with_capacity(tasks);
    for (j, task) in suite.tasks.iter().enumerate() {
        let mut actor = EvalActor::new(&cfg, obs_dim, act_dim, Vec::new(), device)?;
        actor.load_weights(&agent.task_actor_weights(j)?)?;
        let mut env = WithTaskId::new(make_env(task)?, j, tasks)?;
        // The same episodes of task j at the end of every task: what changes is the policy.
        env.seed(eval_seed(seed, j as u64));
        let r = evaluate(&mut actor, &mut env, suite.eval_episodes)
            .with_context(|| format!("cannot evaluate {task} after task {after}"))?;
        out.push(TaskEval {
            task_index: j,
            task: task.clone(),
            success_rate: r.success_rate,
            mean_return: r.mean_return,
        });
    }
    Ok(SequenceEval {
        method: method.name().to_owned(),
        seed,
        after_task: after,
        env_step: (after as u64 + 1) * suite.steps_per_task,
        episodes: suite.eval_episodes,
        tasks: out,
    })
}

/// Rewrites a chain's `continual_eval.csv` from its tasks' `sequence_eval.json` files.
fn write_chain_csv(
    suite: &ContinualSuite,
    method: iob_config::ContinualMethod,
    seed: u64,
) -> Result<()> {
    let mut text = String::from(
        "after_task,after_task_name,env_step,task_index,task,success_rate,mean_return\n",
    );
    for i in 0..suite.tasks.len() {
        let path = suite.task_dir(method, seed, i).join(SEQUENCE_EVAL_FILE);
        let Ok(json) = fs::read_to_string(&path) else {
            break;
        };
        let eval: SequenceEval = serde_json::from_str(&json)
            .with_context(|| format!("{} is not a sequence evaluation", path.display()))?;
        for t in &eval.tasks {
            text.push_str(&format!(
                "{},{},{},{},{},{},{}\n",
                eval.after_task,
                suite.tasks[eval.after_task],
                eval.env_step,
                t.task_index,
                t.task,
                t.success_rate,
                t.mean_return
            ));
        }
    }
    write_atomic(
        &suite.chain_dir(method, seed).join(CONTINUAL_EVAL_FILE),
        text.as_bytes(),
    )
}
