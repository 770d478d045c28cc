//! `iob experiment run`: every run a supervised `train` child, at most `--jobs` at once.

use std::collections::VecDeque;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Child;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, ensure};

use super::plan::{
    Action, GridFilter, PlannedRun, RUNNING_FILE, RunState, decide, missing_sources, plan,
};
use super::record::{Checkout, EXPERIMENT_FILE, new_record, resumed_record};
use super::status::{count_states, plan_table};
use super::suite::Suite;
use super::train_child::{set_aside, spawn_train, train_command, train_log};
use crate::run_dir::write_atomic;

/// How `iob experiment run` runs its grid.
#[derive(Debug, Clone)]
pub struct ExperimentOptions {
    /// The program whose `train` subcommand runs each cell (the running `iob-core`).
    pub exe: PathBuf,
    /// At most this many runs at once.
    pub jobs: usize,
    pub filter: GridFilter,
    /// Resolve, validate and print the plan; start nothing.
    pub dry_run: bool,
}

/// How a grid went.
#[derive(Debug, Clone, Default)]
pub struct ExperimentReport {
    pub planned: usize,
    pub skipped: usize,
    pub started: usize,
    pub resumed: usize,
    pub finished: usize,
    /// Runs stopped by Ctrl-C / SIGTERM after a final checkpoint.
    pub stopped: usize,
    /// Runs that failed, with their logs.
    pub failed: Vec<(PathBuf, PathBuf)>,
    /// Whether the grid was stopped by a signal.
    pub interrupted: bool,
}

/// `iob experiment run`: starts, resumes or skips every selected run, at most
/// `options.jobs` at once, until all are done, one fails (the others go on), or Ctrl-C /
/// SIGTERM stops them (forwarded to the children, which checkpoint and exit).
pub fn run_experiment(suite: &Suite, options: &ExperimentOptions) -> Result<ExperimentReport> {
    ensure!(options.jobs >= 1, "--jobs must be at least 1");
    let plans = plan(suite, &options.filter)?;
    let missing = missing_sources(&plans);
    let mut report = ExperimentReport {
        planned: plans.len(),
        skipped: plans.iter().filter(|p| p.2 == Action::Skip).count(),
        ..Default::default()
    };
    if options.dry_run {
        print!("{}", plan_table(&plans, true));
        for m in &missing {
            eprintln!("warning: source checkpoint {m} does not exist yet");
        }
        println!(
            "dry run of suite {}: all {} resolve and validate; nothing started",
            suite.name,
            count_states(&plans)
        );
        return Ok(report);
    }
    ensure!(
        missing.is_empty(),
        "source checkpoints needed by suite {} are missing: {}; produce them first",
        suite.path.display(),
        missing.join(", ")
    );

    let signals = Arc::new(AtomicUsize::new(0));
    {
        let signals = signals.clone();
        // Refused only if this process already has a handler; the grid then cannot forward.
        let _ = ctrlc::set_handler(move || {
            signals.fetch_add(1, Ordering::SeqCst);
        });
    }
    let checkout = Checkout::current();
    checkout.warn_if_built_elsewhere(EXPERIMENT_FILE);
    let held_elsewhere = plans
        .iter()
        .filter(|(_, state, _)| matches!(state, RunState::Running { .. }))
        .count();
    let mut queue: VecDeque<(PlannedRun, Action)> = plans
        .into_iter()
        .filter(|(_, _, a)| *a != Action::Skip)
        .map(|(run, _, action)| (run, action))
        .collect();
    if report.skipped > 0 {
        println!(
            "{} of {} runs skipped: {} already done, {held_elsewhere} being trained by another grid",
            report.skipped,
            report.planned,
            report.skipped - held_elsewhere
        );
    }
    // Each running child with the lock that claims its run folder (released when dropped).
    let mut running: Vec<(PlannedRun, Child, Instant, fs::File)> = Vec::new();
    let mut terminated = false;
    let mut killed = false;
    loop {
        let signalled = signals.load(Ordering::SeqCst);
        if signalled > 0 && !terminated {
            terminated = true;
            report.interrupted = true;
            eprintln!(
                "stopping: asking {} running run(s) to checkpoint and exit (again to kill them)",
                running.len()
            );
            for (_, child, _, _) in &running {
                crate::launch::terminate(child);
            }
        }
        if signalled > 1 && !killed {
            killed = true;
            for (_, child, _, _) in &mut running {
                let _ = child.kill();
            }
        }
        while !terminated && running.len() < options.jobs {
            let Some((run, planned)) = queue.pop_front() else {
                break;
            };
            match begin_run(suite, &run, planned, options, &checkout) {
                Ok(Some((child, action, lock))) => {
                    if action == Action::Resume {
                        report.resumed += 1;
                    } else {
                        report.started += 1;
                    }
                    running.push((run, child, Instant::now(), lock));
                }
                Ok(None) => report.skipped += 1,
                Err(err) => {
                    println!("failed  {}: {err:#}", run.dir.display());
                    let log = train_log(&run.dir);
                    report.failed.push((run.dir, log));
                }
            }
        }
        let mut i = 0;
        while i < running.len() {
            match running[i].1.try_wait() {
                Ok(None) => i += 1,
                result => {
                    let (run, _, began, _lock) = running.swap_remove(i);
                    finish_run(&run, result.ok().flatten(), began, &mut report);
                }
            }
        }
        if running.is_empty() && (terminated || queue.is_empty()) {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    println!(
        "suite {}: {} runs; {} skipped (done before), {} started, {} resumed; {} finished, \
         {} stopped, {} failed{}",
        suite.name,
        report.planned,
        report.skipped,
        report.started,
        report.resumed,
        report.finished,
        report.stopped,
        report.failed.len(),
        if report.interrupted {
            format!("; interrupted, {} not started", queue.len())
        } else {
            String::new()
        }
    );
    Ok(report)
}

/// Claims `run`, looks at its folder again (the plan may be stale: another grid may have
/// started or finished the run since it was made) and starts its child: the child, what
/// was done, and the lock to hold while it runs; `None` if there is nothing to do now.
fn begin_run(
    suite: &Suite,
    run: &PlannedRun,
    planned: Action,
    options: &ExperimentOptions,
    checkout: &Checkout,
) -> Result<Option<(Child, Action, fs::File)>> {
    let Some(lock) = claim(&run.dir)? else {
        println!("skipped {}: another grid is running it", run.dir.display());
        return Ok(None);
    };
    let (_, action) = decide(suite, run)?;
    if action == Action::Skip {
        return Ok(None);
    }
    if action != planned {
        println!(
            "{}: {} now, not {} as planned",
            run.dir.display(),
            action.describe(),
            planned.describe()
        );
    }
    let child = start_run(suite, run, action, &options.exe, checkout)?;
    Ok(Some((child, action, lock)))
}

/// Takes the lock file beside a run folder (`seed-1.lock` next to `seed-1/`), so that two
/// grids (or two continual runs) on one suite never train the same run: `None` if another
/// process holds it. The kernel releases the lock when its holder exits, however it exits.
pub(crate) fn claim(run_dir: &Path) -> Result<Option<fs::File>> {
    let mut path = run_dir.as_os_str().to_owned();
    path.push(".lock");
    let path = PathBuf::from(path);
    if let Some(parent) = path.parent() {
        fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    let file = fs::File::options()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .with_context(|| format!("cannot open the run lock {}", path.display()))?;
    match file.try_lock() {
        Ok(()) => Ok(Some(file)),
        Err(fs::TryLockError::WouldBlock) => Ok(None),
        Err(fs::TryLockError::Error(err)) => {
            Err(err).with_context(|| format!("cannot lock {}", path.display()))
        }
    }
}

/// Prepares a run's folder and starts its `train` child.
fn start_run(
    suite: &Suite,
    run: &PlannedRun,
    action: Action,
    exe: &Path,
    checkout: &Checkout,
) -> Result<Child> {
    let record_path = run.dir.join(EXPERIMENT_FILE);
    let (command, record) = if action == Action::Resume {
        let record = resumed_record(&record_path, || new_record(suite, run, checkout));
        (train_command(exe, &run.dir, None)?, record)
    } else {
        if action == Action::Restart {
            set_aside(&run.dir)?;
        }
        let command = train_command(exe, &run.dir, Some(&run.config))?;
        (command, new_record(suite, run, checkout))
    };
    write_atomic(&record_path, &serde_json::to_vec_pretty(&record)?)?;
    let child = spawn_train(command, &run.dir)?;
    let verb = if action == Action::Resume {
        "resumed"
    } else {
        "started"
    };
    println!(
        "{verb} {} ({} on {}, seed {})",
        run.dir.display(),
        run.method,
        run.target,
        run.seed
    );
    Ok(child)
}

/// Reports a child that exited (`status` None: it could not be waited for).
fn finish_run(
    run: &PlannedRun,
    status: Option<std::process::ExitStatus>,
    began: Instant,
    report: &mut ExperimentReport,
) {
    let _ = fs::remove_file(run.dir.join(RUNNING_FILE));
    let log = train_log(&run.dir);
    let took = human_duration(began.elapsed());
    let summary = fs::read_to_string(run.dir.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
    match (status, summary) {
        (Some(s), Some(summary)) if s.success() => {
            let steps = summary["env_steps"].as_u64().unwrap_or(0);
            if summary["interrupted"].as_bool().unwrap_or(false) {
                report.stopped += 1;
                println!(
                    "stopped {} at step {steps} of {} after {took} (run again to resume)",
                    run.dir.display(),
                    run.config.run.total_env_steps
                );
            } else {
                report.finished += 1;
                let success = summary["final_success_rate"]
                    .as_f64()
                    .map_or("-".into(), |v| format!("{v:.2}"));
                println!(
                    "finished {} in {took}: {steps} env steps, final success {success}",
                    run.dir.display()
                );
            }
        }
        (status, _) => {
            let why = status.map_or("could not be waited for".into(), |s| s.to_string());
            println!(
                "failed  {} ({why}); log: {}",
                run.dir.display(),
                log.display()
            );
            report.failed.push((run.dir.clone(), log));
        }
    }
}

/// `42 s`, `3.5 min` or `2.1 h`.
fn human_duration(d: Duration) -> String {
    let s = d.as_secs_f64();
    if s < 60.0 {
        format!("{s:.0} s")
    } else if s < 3600.0 {
        format!("{:.1} min", s / 60.0)
    } else {
        format!("{:.1} h", s / 3600.0)
    }
}
