//! `iob launch`: one learner and N actor processes on this machine, supervised.
//!
//! The supervisor spawns this same binary as `learner` and `actor` (so one build is the
//! whole system), sends each process's output to `<run>/logs/<role>.log`, restarts an actor
//! that dies (up to a limit per actor), restarts a learner that dies from its latest
//! checkpoint on the same address (with backoff, up to the same limit; the actors reconnect
//! by themselves), prints a status line now and then, and on Ctrl-C / SIGTERM stops the
//! learner with SIGTERM (it writes a final checkpoint) and then the actors.
//! `<run>/processes.json` names the processes' ids, for operators and tests; the restarts
//! are added to `<run>/summary.json`.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use iob_config::{RunConfig, Transport};
use serde::Serialize;

use crate::learner::{ADDR_FILE, LEARNER_STATE, LearnerSummary};
use crate::run_dir::{RunDir, write_atomic};
use crate::status;
use crate::trainer::LATEST;

/// How long the learner may take to start serving (building sources, binding).
const LEARNER_START: Duration = Duration::from_secs(120);
/// How long the learner may take for its final checkpoint after SIGTERM.
const LEARNER_STOP: Duration = Duration::from_secs(120);
/// How long actors get to exit by themselves once the learner has finished.
const ACTOR_STOP: Duration = Duration::from_secs(10);
/// Most actors an iceoryx2 run has room for (the services' publisher limit).
const MAX_ICEORYX_ACTORS: usize = 16;

/// What `iob launch` was asked to do.
#[derive(Debug, Clone)]
pub struct LaunchOptions {
    pub actors: usize,
    /// Run folder to create (default: `<run.out_dir>/<run.name>-<time>`).
    pub out: Option<PathBuf>,
    /// The `iob` program to spawn as learner and actors.
    pub exe: PathBuf,
    /// Print a status line this often (None: never).
    pub status_every: Option<Duration>,
    /// Restarts allowed per actor, and for the learner, before it is left down.
    pub max_restarts: u32,
}

/// How a launched run ended.
#[derive(Debug, Clone, Serialize)]
pub struct LaunchReport {
    pub run_dir: PathBuf,
    /// The learner's summary (absent if it died without one).
    pub summary: Option<LearnerSummary>,
    pub actor_restarts: u32,
    /// Times the learner died and was restarted from its checkpoint.
    pub learner_restarts: u32,
    pub interrupted: bool,
}

#[derive(Serialize)]
struct Processes {
    launcher: u32,
    /// Absent while a dead learner waits for its restart.
    learner: Option<u32>,
    actors: BTreeMap<String, u32>,
}

struct ActorProc {
    name: String,
    child: Option<Child>,
    restarts: u32,
}

/// Sends SIGTERM, the signal every role handles by stopping cleanly.
pub(crate) fn terminate(child: &Child) {
    // SAFETY: kill(2) with a pid we spawned and still own (not yet reaped), so it cannot
    // name an unrelated process; it has no memory effects.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
    }
}

/// Waits up to `limit` for `child`, then kills it.
fn wait_or_kill(child: &mut Child, limit: Duration) -> Option<ExitStatus> {
    let start = Instant::now();
    while start.elapsed() < limit {
        if let Ok(Some(status)) = child.try_wait() {
            return Some(status);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = child.kill();
    child.wait().ok()
}

pub(crate) fn log_file(path: &Path) -> Result<(Stdio, Stdio)> {
    let file: File = OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("cannot open log file {}", path.display()))?;
    let err = file
        .try_clone()
        .with_context(|| format!("cannot share log file {}", path.display()))?;
    Ok((Stdio::from(file), Stdio::from(err)))
}

/// Pause before the learner's `n`-th restart: 1 s, doubling up to 16 s, so a learner that
/// keeps dying does not spin, and one killed once is back quickly.
fn learner_backoff(n: u32) -> Duration {
    Duration::from_secs(1 << n.saturating_sub(1).min(4))
}

/// The last lines of a log, to show why a process died.
fn tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

struct Supervisor {
    run: RunDir,
    exe: PathBuf,
    config_path: PathBuf,
    addr: String,
    /// `None` between a learner's death and its restart.
    learner: Option<Child>,
    actors: Vec<ActorProc>,
}

/// Starts a learner into `run`: a new one, or (`resume`) one that continues from the run's
/// latest checkpoint. `listen`: the address to bind instead of the config's (a restarted
/// learner must keep the address, and so the iceoryx2 services, its actors know).
fn spawn_learner(
    exe: &Path,
    run: &RunDir,
    config_path: &Path,
    resume: bool,
    listen: Option<&str>,
) -> Result<Child> {
    let log = run.logs().join("learner.log");
    let (out, err) = log_file(&log)?;
    let mut cmd = Command::new(exe);
    cmd.arg("learner");
    if resume {
        cmd.arg("--resume").arg(run.root());
    } else {
        cmd.arg("--config")
            .arg(config_path)
            .arg("--out")
            .arg(run.root());
    }
    if let Some(addr) = listen {
        cmd.arg("--listen").arg(addr);
    }
    cmd.stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .spawn()
        .with_context(|| format!("cannot start the learner ({})", exe.display()))
}

impl Supervisor {
    /// Starts the learner again on the same address: from the latest checkpoint, or anew
    /// into the same run folder if it died before writing one.
    fn restart_learner(&mut self) -> Result<()> {
        let dir = self.run.checkpoints();
        let resume = dir.join(LATEST).is_file() && dir.join(LEARNER_STATE).is_file();
        if !resume {
            tracing::warn!("the learner left no checkpoint; starting it from step 0");
        }
        let child = spawn_learner(
            &self.exe,
            &self.run,
            &self.config_path,
            resume,
            Some(&self.addr),
        )?;
        tracing::info!(pid = child.id(), resume, addr = %self.addr, "learner restarted");
        self.learner = Some(child);
        self.write_processes()
    }

    /// Starts actor `index` (named `name`), restarted `incarnation` times before.
    fn spawn_actor(&self, index: usize, name: &str, incarnation: u32) -> Result<Child> {
        let log = self.run.logs().join(format!("{name}.log"));
        let (out, err) = log_file(&log)?;
        Command::new(&self.exe)
            .arg("actor")
            .arg("--config")
            .arg(&self.config_path)
            .arg("--learner")
            .arg(&self.addr)
            .arg("--id")
            .arg(name)
            // Seeds from the launch's numbering, not the order actors register in.
            .arg("--index")
            .arg(index.to_string())
            .arg("--incarnation")
            .arg(incarnation.to_string())
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .with_context(|| format!("cannot start {name} ({})", self.exe.display()))
    }

    fn write_processes(&self) -> Result<()> {
        let p = Processes {
            launcher: std::process::id(),
            learner: self.learner.as_ref().map(Child::id),
            actors: self
                .actors
                .iter()
                .filter_map(|a| Some((a.name.clone(), a.child.as_ref()?.id())))
                .collect(),
        };
        write_atomic(
            &self.run.root().join("processes.json"),
            &serde_json::to_vec_pretty(&p)?,
        )
    }

    /// Restarts actors that died with an error; one that exited cleanly saw the run end.
    fn supervise_actors(&mut self, max_restarts: u32) -> Result<u32> {
        let mut restarted = 0;
        for i in 0..self.actors.len() {
            let Some(child) = self.actors[i].child.as_mut() else {
                continue;
            };
            let Ok(Some(status)) = child.try_wait() else {
                continue;
            };
            let name = self.actors[i].name.clone();
            self.actors[i].child = None;
            if status.success() {
                tracing::info!(actor = %name, "actor finished");
                continue;
            }
            if self.actors[i].restarts >= max_restarts {
                tracing::error!(actor = %name, %status, limit = max_restarts, log = %self.run.logs().join(format!("{name}.log")).display(), "actor died too often; leaving it down");
                continue;
            }
            self.actors[i].restarts += 1;
            tracing::warn!(actor = %name, %status, restart = self.actors[i].restarts, limit = max_restarts, "actor died; restarting it");
            self.actors[i].child = Some(self.spawn_actor(i, &name, self.actors[i].restarts)?);
            restarted += 1;
        }
        if restarted > 0 {
            self.write_processes()?;
        }
        Ok(restarted)
    }

    fn stop_actors(&mut self, politely_for: Duration) {
        let start = Instant::now();
        while start.elapsed() < politely_for
            && self.actors.iter_mut().any(|a| {
                a.child
                    .as_mut()
                    .is_some_and(|c| matches!(c.try_wait(), Ok(None)))
            })
        {
            std::thread::sleep(Duration::from_millis(50));
        }
        for a in &mut self.actors {
            if let Some(child) = a.child.as_mut() {
                if matches!(child.try_wait(), Ok(None)) {
                    terminate(child);
                }
                wait_or_kill(child, Duration::from_secs(5));
            }
        }
    }
}

/// Runs a learner and `options.actors` actors until the run ends or Ctrl-C.
pub fn launch(config: &RunConfig, options: &LaunchOptions) -> Result<LaunchReport> {
    anyhow::ensure!(options.actors >= 1, "--actors must be at least 1");
    if config.distributed.transport == Transport::Iceoryx2 && options.actors > MAX_ICEORYX_ACTORS {
        bail!(
            "--actors {}: the iceoryx2 transport has room for {MAX_ICEORYX_ACTORS} actors; use distributed.transport = \"grpc\" for more",
            options.actors
        );
    }
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        let _ = ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst));
    }
    let run = RunDir::create(config, options.out.as_deref())?;
    let config_path = run.root().join("config.toml");
    let learner_log = run.logs().join("learner.log");
    let mut learner = spawn_learner(&options.exe, &run, &config_path, false, None)?;

    // The learner writes its bound address once it serves.
    let addr_path = run.root().join(ADDR_FILE);
    let start = Instant::now();
    let addr = loop {
        if let Ok(addr) = std::fs::read_to_string(&addr_path) {
            break addr.trim().to_owned();
        }
        if let Ok(Some(status)) = learner.try_wait() {
            bail!(
                "the learner exited ({status}) before serving; its log {} ends with:\n{}",
                learner_log.display(),
                tail(&learner_log, 15)
            );
        }
        if stop.load(Ordering::SeqCst) || start.elapsed() > LEARNER_START {
            terminate(&learner);
            wait_or_kill(&mut learner, Duration::from_secs(10));
            bail!(
                "the learner did not start serving within {LEARNER_START:?} (or interrupted); see {}",
                learner_log.display()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    tracing::info!(run = %run.root().display(), learner = %addr, actors = options.actors, "launching");

    let mut sup = Supervisor {
        run,
        exe: options.exe.clone(),
        config_path,
        addr,
        learner: Some(learner),
        actors: Vec::new(),
    };
    for i in 0..options.actors {
        let name = format!("actor-{i}");
        let child = sup.spawn_actor(i, &name, 0)?;
        sup.actors.push(ActorProc {
            name,
            child: Some(child),
            restarts: 0,
        });
    }
    sup.write_processes()?;

    let total = config.run.total_env_steps;
    let token = (!config.distributed.token.is_empty()).then_some(config.distributed.token.as_str());
    let mut last_status = Instant::now();
    let mut restarts = 0;
    let mut learner_restarts = 0;
    // While the learner is down: when to restart it, and how it ended.
    let mut restart_at: Option<(Instant, ExitStatus)> = None;
    let mut interrupted = false;
    let learner_status = loop {
        if stop.load(Ordering::SeqCst) {
            interrupted = true;
            tracing::warn!("interrupted: stopping the learner (final checkpoint) and the actors");
            match sup.learner.as_mut() {
                Some(learner) => {
                    terminate(learner);
                    break wait_or_kill(learner, LEARNER_STOP);
                }
                // Down and not back yet: its last checkpoint is what the run keeps.
                None => break restart_at.map(|(_, status)| status),
            }
        }
        if let Some(learner) = sup.learner.as_mut()
            && let Ok(Some(status)) = learner.try_wait()
        {
            // A clean exit is the end of the run; anything else is a death (not shutdown:
            // that is handled above and never reaches here).
            if status.success() || learner_restarts >= options.max_restarts {
                if !status.success() {
                    tracing::error!(%status, limit = options.max_restarts, log = %learner_log.display(), "the learner died too often; giving up");
                }
                break Some(status);
            }
            learner_restarts += 1;
            let delay = learner_backoff(learner_restarts);
            tracing::warn!(%status, restart = learner_restarts, limit = options.max_restarts, in_secs = delay.as_secs(), log = %learner_log.display(), "the learner died; restarting it from its latest checkpoint");
            sup.learner = None;
            sup.write_processes()?;
            restart_at = Some((Instant::now() + delay, status));
        }
        if let Some((at, _)) = restart_at
            && Instant::now() >= at
        {
            restart_at = None;
            sup.restart_learner()?;
        }
        restarts += sup.supervise_actors(options.max_restarts)?;
        if let Some(every) = options.status_every
            && last_status.elapsed() >= every
        {
            last_status = Instant::now();
            match status::query(&sup.addr, token) {
                Ok(s) => println!("{}", status::to_line(&s, total)),
                Err(e) => tracing::debug!(error = %e, "no status"),
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    sup.stop_actors(if interrupted {
        Duration::ZERO
    } else {
        ACTOR_STOP
    });

    let run_dir = sup.run.root().to_owned();
    record_restarts(&run_dir, restarts, learner_restarts);
    let summary: Option<LearnerSummary> = std::fs::read(run_dir.join("summary.json"))
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok());
    match learner_status {
        Some(s) if s.success() => {}
        other => {
            let log = run_dir.join("logs/learner.log");
            let how = other.map_or("did not stop".to_owned(), |s| s.to_string());
            bail!(
                "the learner failed ({how}); its log {} ends with:\n{}",
                log.display(),
                tail(&log, 15)
            );
        }
    }
    Ok(LaunchReport {
        run_dir,
        summary,
        actor_restarts: restarts,
        learner_restarts,
        interrupted,
    })
}

/// Adds the supervisor's restart counts to the learner's `summary.json` (if it wrote one),
/// so that the run folder tells how bumpy the run was.
fn record_restarts(run_dir: &Path, actor_restarts: u32, learner_restarts: u32) {
    let path = run_dir.join("summary.json");
    let Some(serde_json::Value::Object(mut summary)) = std::fs::read(&path)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
    else {
        return;
    };
    summary.insert("actor_restarts".into(), actor_restarts.into());
    summary.insert("learner_restarts".into(), learner_restarts.into());
    let written = serde_json::to_vec_pretty(&summary)
        .map_err(anyhow::Error::from)
        .and_then(|b| write_atomic(&path, &b));
    if let Err(e) = written {
        tracing::warn!(error = %e, path = %path.display(), "cannot add the restarts to the summary");
    }
}
