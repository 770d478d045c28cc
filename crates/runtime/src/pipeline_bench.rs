//! The pipeline-overhead benchmark of `iob bench transport`: what shipping transitions
//! costs the actors of a real run.
//!
//! Each arm starts this same binary as one learner and N actor processes, as `iob launch`
//! does, stepping the config's Meta-World task with Behavior-π (source outputs included)
//! from the first step (`agent.random_steps` and `agent.guidance_start` are set to 0, so
//! every arm acts alike whatever the learner's step count):
//!
//! * **baseline**: the actors pack their batches and drop them (`--discard-batches`);
//!   nothing is shipped. They still register, poll the status and take the initial
//!   weights, as the other arms do.
//! * **iceoryx2** and **grpc**: the batches go over that transport to a learner that
//!   takes them into replay but never updates (`--ingest-only`), so its rate limiter never
//!   holds the actors back and what remains is the pipeline's own cost.
//!
//! The actors write their step counts with wall-clock stamps to progress files; after a
//! warm-up the benchmark reads them twice, `seconds` apart, and sums the actors' steps per
//! second. Arms run in turn, `repeats` times over, each round starting one arm further on
//! (so that a change in the machine's load, or a position in the round, favours none of
//! them), and each arm's figure is the median of its repeats. Every
//! arm gets its own run folder, run name and ephemeral port, so its iceoryx2 services and
//! port clash with no other run on the machine.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use iob_config::{RunConfig, Transport};
use serde::Serialize;

use crate::actor::ActorProgress;
use crate::learner::ADDR_FILE;
use crate::status;

/// The share of the baseline's env steps/s the actors must keep over iceoryx2.
pub const TARGET_RATIO: f64 = 0.9;
/// How long the learner may take to start serving, and the actors to ship a first batch.
const START_LIMIT: Duration = Duration::from_secs(180);
/// How long a process gets to exit after SIGTERM before it is killed.
const STOP_LIMIT: Duration = Duration::from_secs(30);

/// What to measure.
#[derive(Debug, Clone)]
pub struct PipelineBenchOptions {
    /// The `iob` program to start as learner and actors.
    pub exe: PathBuf,
    pub actors: usize,
    /// Stepping before the timed window of each arm.
    pub warmup: Duration,
    /// The timed window of each arm.
    pub window: Duration,
    /// Times each arm is measured; its figure is the median.
    pub repeats: usize,
    /// Folder for the arms' run folders and logs (default: a new folder under the
    /// system's temporary folder, removed when the benchmark succeeds).
    pub work_dir: Option<PathBuf>,
}

/// One of the three ways the actors run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Arm {
    /// Batches packed and dropped.
    Baseline,
    Iceoryx2,
    Grpc,
}

impl Arm {
    fn name(self) -> &'static str {
        match self {
            Arm::Baseline => "baseline",
            Arm::Iceoryx2 => "iceoryx2",
            Arm::Grpc => "grpc",
        }
    }
}

/// One timed window of one arm.
#[derive(Debug, Clone, Serialize)]
pub struct ArmRun {
    pub arm: Arm,
    pub repeat: usize,
    /// All actors together.
    pub env_steps_per_sec: f64,
    /// Each actor's share.
    pub actor_env_steps_per_sec: Vec<f64>,
    /// Transitions the learner took in per second over the same window (0 for the
    /// baseline, which ships nothing).
    pub learner_transitions_per_sec: f64,
}

/// The benchmark's result.
#[derive(Debug, Clone, Serialize)]
pub struct PipelineReport {
    pub actors: usize,
    pub task: String,
    pub envs_per_actor: usize,
    pub batch_transitions: usize,
    pub warmup_seconds: f64,
    pub seconds: f64,
    pub repeats: usize,
    /// Medians over the repeats, all actors together.
    pub baseline_env_steps_per_sec: f64,
    pub iceoryx2_env_steps_per_sec: f64,
    pub grpc_env_steps_per_sec: f64,
    /// Each transport's env steps/s over the baseline's.
    pub iceoryx2_ratio: f64,
    pub grpc_ratio: f64,
    pub target_ratio: f64,
    /// Whether `iceoryx2_ratio` reaches `target_ratio`.
    pub iceoryx2_pass: bool,
    pub runs: Vec<ArmRun>,
}

/// Runs the three arms `options.repeats` times each with `config`'s task, sources,
/// networks and batch size.
pub fn bench_pipeline(
    config: &RunConfig,
    options: &PipelineBenchOptions,
) -> Result<PipelineReport> {
    anyhow::ensure!(options.actors >= 1, "--actors must be at least 1");
    anyhow::ensure!(options.repeats >= 1, "--repeats must be at least 1");
    // The iceoryx2 services' publisher limit, as the learner opens them.
    let shape = iob_transport::Shape {
        obs_dim: 1,
        action_dim: 1,
        num_sources: 0,
    };
    let room = iob_transport::iceoryx::IceoryxConfig::new("", shape, 1).max_actors;
    anyhow::ensure!(
        options.actors <= room,
        "--actors {}: the iceoryx2 transport has room for {room} actors",
        options.actors
    );
    anyhow::ensure!(!options.window.is_zero(), "--seconds must be positive");
    let (work_dir, temporary) = match &options.work_dir {
        Some(dir) => (dir.clone(), false),
        None => (
            std::env::temp_dir().join(format!(
                "iob-bench-pipeline-{}-{}",
                std::process::id(),
                unix_nanos()
            )),
            true,
        ),
    };
    std::fs::create_dir_all(&work_dir)
        .with_context(|| format!("cannot create {}", work_dir.display()))?;
    let arms = [Arm::Baseline, Arm::Iceoryx2, Arm::Grpc];
    let mut runs = Vec::new();
    for repeat in 0..options.repeats {
        for k in 0..arms.len() {
            let arm = arms[(repeat + k) % arms.len()];
            let dir = work_dir.join(format!("{}-{repeat}", arm.name()));
            let run = run_arm(config, options, arm, repeat, &dir).with_context(|| {
                format!(
                    "pipeline benchmark, {} arm (logs in {})",
                    arm.name(),
                    dir.display()
                )
            })?;
            tracing::info!(
                arm = arm.name(),
                repeat,
                env_steps_per_sec = format!("{:.0}", run.env_steps_per_sec),
                "arm measured"
            );
            runs.push(run);
        }
    }
    if temporary {
        // Best effort: a leftover folder in the temporary folder harms nothing.
        let _ = std::fs::remove_dir_all(&work_dir);
    }
    let median_of = |arm: Arm| {
        median(
            runs.iter()
                .filter(|r| r.arm == arm)
                .map(|r| r.env_steps_per_sec)
                .collect(),
        )
    };
    let (baseline, ice, grpc) = (
        median_of(Arm::Baseline),
        median_of(Arm::Iceoryx2),
        median_of(Arm::Grpc),
    );
    let ratio = |x: f64| if baseline > 0.0 { x / baseline } else { 0.0 };
    Ok(PipelineReport {
        actors: options.actors,
        task: config.env.task.clone(),
        envs_per_actor: config.env.envs_per_actor,
        batch_transitions: config.distributed.batch_transitions,
        warmup_seconds: options.warmup.as_secs_f64(),
        seconds: options.window.as_secs_f64(),
        repeats: options.repeats,
        baseline_env_steps_per_sec: baseline,
        iceoryx2_env_steps_per_sec: ice,
        grpc_env_steps_per_sec: grpc,
        iceoryx2_ratio: ratio(ice),
        grpc_ratio: ratio(grpc),
        target_ratio: TARGET_RATIO,
        iceoryx2_pass: ratio(ice) >= TARGET_RATIO,
        runs,
    })
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

fn unix_nanos() -> u128 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos())
}

/// The arm's run config: the user's, acting with Behavior-π from the first step, never
/// ending, evaluating or checkpointing by itself, on loopback without TLS.
fn arm_config(base: &RunConfig, arm: Arm, repeat: usize, actors: usize) -> RunConfig {
    let mut c = base.clone();
    c.run.name = format!(
        "bench-pipeline-{}-{}-{repeat}",
        std::process::id(),
        arm.name()
    );
    c.run.total_env_steps = 1_000_000_000_000_000;
    c.run.eval_every = 0;
    c.run.checkpoint_every = 0;
    c.run.checkpoint_replay = false;
    c.agent.random_steps = 0;
    c.agent.guidance_start = 0;
    c.distributed.actors = actors;
    c.distributed.transport = match arm {
        // The baseline ships nothing; over gRPC it does not ask for the status before
        // each batch either, as the iceoryx2 actors do.
        Arm::Baseline | Arm::Grpc => Transport::Grpc,
        Arm::Iceoryx2 => Transport::Iceoryx2,
    };
    c.distributed.tls_cert = None;
    c.distributed.tls_key = None;
    c.distributed.tls_ca = None;
    c
}

/// The processes of one arm, stopped (and, failing that, killed) when dropped.
struct Processes {
    learner: Option<Child>,
    actors: Vec<Child>,
}

impl Processes {
    fn stop(&mut self) {
        // Actors first, so that none is left sending to a learner that is gone.
        for child in &mut self.actors {
            terminate(child);
        }
        for child in &mut self.actors {
            wait_or_kill(child, STOP_LIMIT);
        }
        self.actors.clear();
        if let Some(mut learner) = self.learner.take() {
            terminate(&learner);
            wait_or_kill(&mut learner, STOP_LIMIT);
        }
    }

    /// Fails if a process has exited.
    fn check_alive(&mut self, dir: &Path) -> Result<()> {
        let learner = self.learner.iter_mut().map(|c| ("learner".to_owned(), c));
        let actors = self
            .actors
            .iter_mut()
            .enumerate()
            .map(|(i, c)| (format!("actor-{i}"), c));
        for (name, child) in learner.chain(actors) {
            if let Ok(Some(status)) = child.try_wait() {
                let log = dir.join(format!("{name}.log"));
                bail!(
                    "the {name} exited ({status}); its log {} ends with:\n{}",
                    log.display(),
                    tail(&log, 15)
                );
            }
        }
        Ok(())
    }
}

impl Drop for Processes {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Sends SIGTERM, which every role handles by stopping cleanly.
fn terminate(child: &Child) {
    // SAFETY: kill(2) on a child we spawned and have not reaped, so its pid cannot name
    // another process; no memory is involved.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
    }
}

fn wait_or_kill(child: &mut Child, limit: Duration) {
    let start = Instant::now();
    while start.elapsed() < limit {
        if let Ok(Some(_)) = child.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = child.kill();
    let _ = child.wait();
}

fn tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

fn spawn(exe: &Path, args: &[&std::ffi::OsStr], log: &Path) -> Result<Child> {
    let out = File::create(log).with_context(|| format!("cannot create {}", log.display()))?;
    let err = out
        .try_clone()
        .with_context(|| format!("cannot share {}", log.display()))?;
    Command::new(exe)
        .args(args)
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .spawn()
        .with_context(|| format!("cannot start {}", exe.display()))
}

fn read_progress(path: &Path) -> Option<ActorProgress> {
    serde_json::from_slice(&std::fs::read(path).ok()?).ok()
}

/// Waits until `ready` holds, failing if a process exits or [`START_LIMIT`] passes.
fn wait_until<T>(
    procs: &mut Processes,
    dir: &Path,
    what: &str,
    mut ready: impl FnMut() -> Option<T>,
) -> Result<T> {
    let start = Instant::now();
    loop {
        if let Some(value) = ready() {
            return Ok(value);
        }
        procs.check_alive(dir)?;
        if start.elapsed() > START_LIMIT {
            bail!("{what} within {START_LIMIT:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn run_arm(
    base: &RunConfig,
    options: &PipelineBenchOptions,
    arm: Arm,
    repeat: usize,
    dir: &Path,
) -> Result<ArmRun> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let config = arm_config(base, arm, repeat, options.actors);
    let config_path = dir.join("config.toml");
    std::fs::write(&config_path, config.to_toml())
        .with_context(|| format!("cannot write {}", config_path.display()))?;
    let run_dir = dir.join("run");
    let learner = spawn(
        &options.exe,
        &[
            "learner".as_ref(),
            "--config".as_ref(),
            config_path.as_os_str(),
            "--out".as_ref(),
            run_dir.as_os_str(),
            "--listen".as_ref(),
            "127.0.0.1:0".as_ref(),
            "--ingest-only".as_ref(),
        ],
        &dir.join("learner.log"),
    )?;
    let mut procs = Processes {
        learner: Some(learner),
        actors: Vec::new(),
    };
    let addr_path = run_dir.join(ADDR_FILE);
    let addr = wait_until(&mut procs, dir, "the learner did not serve", || {
        std::fs::read_to_string(&addr_path)
            .ok()
            .map(|a| a.trim().to_owned())
    })?;
    let progress: Vec<PathBuf> = (0..options.actors)
        .map(|i| dir.join(format!("actor-{i}.progress")))
        .collect();
    for (i, path) in progress.iter().enumerate() {
        let id = format!("bench-actor-{i}");
        let mut args: Vec<&std::ffi::OsStr> = vec![
            "actor".as_ref(),
            "--config".as_ref(),
            config_path.as_os_str(),
            "--learner".as_ref(),
            addr.as_ref(),
            "--id".as_ref(),
            id.as_ref(),
            "--give-up-after".as_ref(),
            "30".as_ref(),
            "--progress-file".as_ref(),
            path.as_os_str(),
        ];
        if arm == Arm::Baseline {
            args.push("--discard-batches".as_ref());
        }
        let child = spawn(&options.exe, &args, &dir.join(format!("actor-{i}.log")))?;
        procs.actors.push(child);
    }
    // Every actor stepping and through its first batch.
    wait_until(&mut procs, dir, "the actors did not ship a batch", || {
        progress
            .iter()
            .all(|p| read_progress(p).is_some_and(|p| p.batches >= 1))
            .then_some(())
    })?;
    std::thread::sleep(options.warmup);
    let token = (!config.distributed.token.is_empty()).then_some(config.distributed.token.as_str());
    let learner_steps = |procs: &mut Processes| -> Result<(u64, Instant)> {
        procs.check_alive(dir)?;
        let s = status::query(&addr, token)?;
        Ok((s.env_steps, Instant::now()))
    };
    let read_all = || -> Result<Vec<ActorProgress>> {
        progress
            .iter()
            .map(|p| read_progress(p).with_context(|| format!("cannot read {}", p.display())))
            .collect()
    };
    let (l0, p0) = (learner_steps(&mut procs)?, read_all()?);
    std::thread::sleep(options.window);
    let (l1, p1) = (learner_steps(&mut procs)?, read_all()?);
    procs.stop();

    // Each actor's own stamps: its steps over the time between its two writes.
    let actor_env_steps_per_sec: Vec<f64> = p0
        .iter()
        .zip(&p1)
        .map(|(a, b)| {
            let secs = b.unix_nanos.saturating_sub(a.unix_nanos) as f64 * 1e-9;
            if secs > 0.0 {
                (b.env_steps - a.env_steps) as f64 / secs
            } else {
                0.0
            }
        })
        .collect();
    let learner_secs = l1.1.duration_since(l0.1).as_secs_f64();
    Ok(ArmRun {
        arm,
        repeat,
        env_steps_per_sec: actor_env_steps_per_sec.iter().sum(),
        actor_env_steps_per_sec,
        learner_transitions_per_sec: (l1.0 - l0.0) as f64 / learner_secs.max(1e-9),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_and_even_counts() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![4.0, 1.0, 2.0, 3.0]), 2.5);
        assert_eq!(median(Vec::new()), 0.0);
    }

    #[test]
    fn arms_act_alike_and_never_end_by_themselves() {
        let base = RunConfig::load(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../configs/bench-transport.toml"
        ))
        .unwrap();
        for arm in [Arm::Baseline, Arm::Iceoryx2, Arm::Grpc] {
            let c = arm_config(&base, arm, 0, 3);
            assert_eq!((c.agent.random_steps, c.agent.guidance_start), (0, 0));
            assert_eq!(c.distributed.actors, 3);
            assert_eq!((c.run.eval_every, c.run.checkpoint_every), (0, 0));
            // What the spawned processes read back is what was meant.
            let back = RunConfig::parse(&c.to_toml(), Path::new("arm.toml")).unwrap();
            assert_eq!(back, c);
        }
        assert_eq!(
            arm_config(&base, Arm::Iceoryx2, 0, 1).distributed.transport,
            Transport::Iceoryx2
        );
    }
}
