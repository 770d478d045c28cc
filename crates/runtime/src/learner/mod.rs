//! The learner process (`iob learner`): the replay role (a [`ReplayBuffer`] that the
//! actors' batches go into) and the learner role (the [`Agent`]: networks, optimisers,
//! updates sampled from that replay) side by side, serving the actors.
//!
//! * Transitions arrive as validated [`TransitionBatch`]es, over iceoryx2 shared memory or
//!   gRPC (`distributed.transport`); registration and status always go over gRPC. A batch
//!   enters replay whole or not at all, in the f32 the wire carries.
//! * The [`RateLimiter`] keeps updates per env step at `agent.updates_per_step` (the ratio
//!   `iob train` keeps):
//!   the learner waits for data when ahead, and stops draining the transport when behind,
//!   so that actors block through the transport's backpressure.
//! * The [`WeightsBroadcaster`] publishes actor (and, for ε > 0, critic) weights every
//!   `distributed.weights_every` updates.
//! * Like `iob train` it evaluates on its own environment (on the evaluator thread with
//!   `run.evaluator = "thread"`: updates go on meanwhile), writes the metrics CSVs,
//!   checkpoints (with its counters, so `--resume` continues from them) and a summary.
//! * Ctrl-C / SIGTERM stop it with a final checkpoint; it stops by itself after
//!   `run.total_env_steps` (batches enter whole, so the count may end up to one batch
//!   past it) and the updates those steps are owed, after telling the actors (status
//!   `env_steps` at the total) for a short grace period.
//!
//! Weights version `v` is the learner's update count plus one, so that the initial weights
//! (no updates yet) can be broadcast too: version 0 means "none" on the wire.

mod broadcast;
mod counters;
mod exactly_once;
mod rates;
mod registry;

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use iob_agent::{Agent, Behavior, ReplayBuffer, TransitionRows, ValueSample};
use iob_config::RunConfig;
use iob_env::Environment;
use iob_proto::v1;
use iob_transport::grpc::{GrpcLearnerServer, GrpcServerConfig, Readiness, ServerTls};
use iob_transport::select::learner_channels;
use iob_transport::{ActorRegistry, RejectCounters, Shape, TransitionBatch, TransitionReceiver};
use serde::{Deserialize, Serialize};

pub use self::broadcast::WeightsBroadcaster;
pub use self::counters::LEARNER_STATE;
use self::counters::{LearnerCounters, read_counters};
use self::exactly_once::Delivered;
use self::rates::Rates;
use self::registry::LearnerShared;
use crate::envs::{make_env, make_sources};
use crate::metrics::{
    EvalRecord, MetricsWindow, candidate_columns, crossed, option_columns, progress_bar,
};
use crate::rate_limiter::RateLimiter;
use crate::run_dir::{CsvLog, RunDir, write_atomic};
use crate::run_end::{Outcome, Resumable, RunEnd, TrainSummary};
pub use crate::wiring::{QUEUED_BATCHES, data_path, iceoryx_config};

/// File in the run folder holding the address the learner's gRPC service is bound to
/// (useful with port 0; `iob launch` reads it to start the actors).
pub const ADDR_FILE: &str = "learner.addr";

/// Batches taken from the transport before the learner updates again (at least what the
/// transport can have queued).
const MAX_DRAIN: usize = 8;
/// Updates in a row before the learner looks at the transport, the clock and Ctrl-C again.
const UPDATE_CHUNK: usize = 32;
/// How long the learner waits for a batch when it owes no update.
const DATA_WAIT: Duration = Duration::from_millis(20);
/// After the run, how long the learner keeps answering (run over) before it exits.
const END_GRACE: Duration = Duration::from_secs(5);

/// What `iob learner` was asked to do.
#[derive(Debug, Clone, Default)]
pub struct LearnerOptions {
    /// Run folder to create (default: `<run.out_dir>/<run.name>-<time>`).
    pub out: Option<PathBuf>,
    /// Address to listen on instead of `distributed.listen` (port 0: any free port).
    pub listen: Option<String>,
    pub progress: bool,
    /// Take batches into replay but never update (`iob bench transport`: what the
    /// pipeline costs the actors, without the learning). The rate limiter then never
    /// holds the actors back.
    pub ingest_only: bool,
    /// The shared secret actors must present, instead of `distributed.token` (`--token` /
    /// `IOB_TOKEN`, e.g. from a Kubernetes Secret). Not written into the run folder.
    pub token: Option<String>,
}

/// `summary.json` of a distributed run: the trainer's summary plus the deployment.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LearnerSummary {
    #[serde(flatten)]
    pub run: TrainSummary,
    pub transport: String,
    /// Updates per env step counted by the rate limiter (the target is `agent.updates_per_step`).
    pub updates_per_env_step: f64,
    pub actors_registered: usize,
    pub rejected_batches: BTreeMap<String, u64>,
    /// Env step of the checkpoint this process resumed from.
    pub resumed_from_step: Option<u64>,
    /// Batches acked but not stored because replay had them already (over the run).
    #[serde(default)]
    pub duplicates_dropped: u64,
}

/// Starts a new distributed run and serves it to the end.
pub fn run_learner(config: &RunConfig, options: &LearnerOptions) -> Result<LearnerSummary> {
    let run = RunDir::create(config, options.out.as_deref())?;
    Learner::new(config.clone(), run, None, options)?.run(options)
}

/// Continues the run in `run_dir` from its latest checkpoint.
pub fn resume_learner(run_dir: &Path, options: &LearnerOptions) -> Result<LearnerSummary> {
    let Resumable {
        run,
        config,
        checkpoint,
    } = Resumable::open(run_dir)?;
    Learner::new(config, run, Some(checkpoint), options)?.run(options)
}

/// The learner's metrics files and the update metrics since the last row.
struct Logs {
    updates: CsvLog,
    episodes: CsvLog,
    window: MetricsWindow,
    progress: indicatif::ProgressBar,
}

struct Learner {
    config: RunConfig,
    run: RunDir,
    agent: Agent,
    /// The sources (checked against the task here, named in the status and the CSVs) and
    /// the act stream a checkpoint carries. This process does not act: its actors run
    /// their own [`iob_agent::BehaviorPolicy`].
    behavior: Behavior,
    /// What the actors' batches go into and the updates sample from; its insert count is
    /// the env step.
    replay: ReplayBuffer,
    /// Evaluation, checkpoints and the end of the run.
    end: RunEnd,
    counters: LearnerCounters,
    shared: Arc<LearnerShared>,
    server: Option<GrpcLearnerServer>,
    transitions: Box<dyn TransitionReceiver>,
    broadcaster: WeightsBroadcaster,
    rejects: Arc<RejectCounters>,
    candidate_names: Vec<String>,
    /// HAAR's high-level columns of `updates.csv` (empty for the other algorithms).
    option_names: Vec<String>,
    guidance: Vec<f64>,
    resumed_from: Option<u64>,
    /// [`LearnerOptions::ingest_only`].
    ingest_only: bool,
    /// Newest weights version this process has broadcast (a restarted learner publishes
    /// its checkpoint's weights again).
    published: u64,
}

impl Learner {
    fn new(
        config: RunConfig,
        run: RunDir,
        checkpoint: Option<PathBuf>,
        options: &LearnerOptions,
    ) -> Result<Self> {
        anyhow::ensure!(
            config.continual.is_none(),
            "a task of a continual sequence (`[continual]`) trains with `iob train` \
             (`iob continual run`), not with the distributed learner"
        );
        iob_agent::set_threads(config.run.threads);
        let device = iob_agent::parse_device(&config.run.device)?;
        let eval_env = make_env(&config.env.task)?;
        let (obs_dim, act_dim) = (eval_env.obs_dim(), eval_env.action_dim());
        let sources = make_sources(&config, obs_dim, act_dim)?;
        let shape = Shape {
            obs_dim,
            action_dim: act_dim,
            num_sources: sources.len(),
        };
        let (cfg, seed) = (&config.agent, config.run.seed);
        let mut behavior = Behavior::new(cfg, obs_dim, act_dim, sources, seed)
            .context("cannot build the behaviour policy")?;
        let mut agent = Agent::new(cfg, obs_dim, act_dim, shape.num_sources, device, seed)
            .context("cannot build the agent")?;
        if cfg.algorithm.acts_through_sources() {
            // MULTIPOLAR's learner acts at next states too, and MULTIPOLAR and HAAR evaluate
            // inline through their sources: the learner's own instances of them.
            agent
                .attach_sources(make_sources(&config, obs_dim, act_dim)?)
                .context("cannot give the learner its source policies")?;
        }
        let mut replay = agent.new_replay();
        let d = &config.distributed;
        let mut counters = LearnerCounters {
            env_steps: 0,
            updates: 0,
            episodes: 0,
            weights_version: 0,
            limiter: RateLimiter::for_run(&config),
            eval: EvalRecord::default(),
            delivered: Delivered::default(),
            duplicates_dropped: 0,
        };
        let listen_text = options.listen.as_deref().unwrap_or(&d.listen);
        let listen: SocketAddr = listen_text
            .parse()
            .with_context(|| format!("--listen / distributed.listen: {listen_text:?} is not an address like 127.0.0.1:50051"))?;
        let session_id = format!(
            "{:x}-{:x}",
            std::process::id(),
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|t| t.as_nanos())
                .unwrap_or(0)
        );
        let shared = Arc::new(LearnerShared::new(session_id));
        let mut server_config = GrpcServerConfig::new(listen, shape);
        server_config.token = options
            .token
            .clone()
            .filter(|t| !t.is_empty())
            .or_else(|| (!d.token.is_empty()).then(|| d.token.clone()));
        server_config.shutdown_grace = Duration::from_secs(2);
        // Listening while the checkpoint loads, so that schedulers see the learner start
        // (health NOT_SERVING) and actors wait (Register / Status answer UNAVAILABLE).
        server_config.initial_readiness = Readiness::Loading;
        // Batches queued beyond what the rate limiter allows only make actors act on staler
        // weights; a small queue keeps backpressure prompt.
        server_config.channel_capacity = QUEUED_BATCHES.max(d.actors);
        server_config.tls = match (&d.tls_cert, &d.tls_key) {
            (Some(cert), Some(key)) => Some(ServerTls::from_files(cert, key, None).with_context(|| {
                "distributed.tls_cert / distributed.tls_key: cannot read the learner's TLS files".to_owned()
            })?),
            _ => None,
        };
        let endpoints = GrpcLearnerServer::serve_blocking(server_config, shared.clone())
            .with_context(|| {
                format!(
                    "cannot start the learner service on {listen} (distributed.listen / --listen)"
                )
            })?;
        let local = endpoints.server.local_addr();
        let mut resumed_from = None;
        if let Some(path) = &checkpoint {
            agent
                .load_checkpoint(path, &mut replay, &mut behavior)
                .with_context(|| format!("cannot resume from {}", path.display()))?;
            counters = read_counters(&run.checkpoints(), replay.inserted(), agent.updates())?;
            counters.limiter = counters.limiter.clone().with_settings_of(&config);
            resumed_from = Some(counters.env_steps);
            // Rows logged after the checkpoint would otherwise appear twice.
            run.rewind_metrics(counters.env_steps)?;
            tracing::info!(
                env_step = counters.env_steps,
                updates = counters.updates,
                "resuming from checkpoint"
            );
        }

        // Status answers from `Ready` on (below, in `run`): with the resumed counters.
        *shared.snapshot.lock().unwrap_or_else(|p| p.into_inner()) = v1::StatusReply {
            env_steps: counters.env_steps,
            updates: agent.updates(),
            replay_size: replay.len() as u64,
            weights_version: counters.weights_version,
            episodes: counters.episodes,
            duplicates_dropped: counters.duplicates_dropped,
            ..Default::default()
        };
        let rejects = endpoints.counters.clone();
        let ice = iceoryx_config(&config, shape, local.port());
        let registry: Arc<dyn ActorRegistry> = shared.clone();
        let (server, channels) = learner_channels(data_path(&config), endpoints, &ice, registry)
            .with_context(|| {
                format!(
                    "cannot open the learner's {:?} channels (distributed.transport)",
                    d.transport
                )
            })?;
        write_atomic(&run.root().join(ADDR_FILE), local.to_string().as_bytes())?;
        let candidate_names = candidate_columns(&behavior, config.agent.algorithm);
        let option_names = option_columns(&behavior, config.agent.algorithm);
        let end = RunEnd::new(&config, &run, eval_env, LEARNER_STATE)?;
        Ok(Self {
            config,
            run,
            agent,
            behavior,
            replay,
            end,
            counters,
            shared,
            server: Some(server),
            transitions: channels.transitions,
            broadcaster: WeightsBroadcaster {
                publisher: channels.weights,
            },
            rejects,
            candidate_names,
            option_names,
            guidance: Vec::new(),
            resumed_from,
            ingest_only: options.ingest_only,
            published: 0,
        })
    }

    /// Whether the rate limiter allows an update and replay can serve one (a learner
    /// resumed without its replay refills it first); never when ingesting only.
    fn may_update(&self) -> bool {
        !self.ingest_only
            && self.counters.limiter.can_update()
            && self.agent.ready_to_update(&self.replay)
    }

    /// Whether the rate limiter lets `n` more env steps in; always while replay cannot
    /// serve an update yet, or a learner resumed behind its ratio would wait forever;
    /// always when ingesting only.
    fn may_insert(&self, n: usize) -> bool {
        self.ingest_only
            || !self.agent.ready_to_update(&self.replay)
            || self.counters.limiter.can_insert(n)
    }

    /// The next validated batch, waiting up to `wait`.
    fn recv(&mut self, wait: Duration) -> Result<Option<TransitionBatch>> {
        self.transitions
            .recv_timeout(wait)
            .context("the transition channel failed")
    }

    /// The adder's counterpart: a batch into replay, whole, unless replay has it already
    /// (the transport acked it, so the actor will not send it again).
    fn ingest(&mut self, batch: &TransitionBatch, episode_log: &mut CsvLog) -> Result<()> {
        if batch.extra_dim != self.replay.extra_dim() {
            // Only an actor run with another `agent.algorithm` sends these (HAAR's blocks
            // to another learner, or none to HAAR's): dropped, not fatal to the learner.
            tracing::warn!(actor = %batch.actor_id, got = batch.extra_dim, want = self.replay.extra_dim(),
                "dropped a batch whose per-transition extra values do not fit this run's algorithm (an actor with another config?)");
            return Ok(());
        }
        if !self.counters.delivered.first_time(batch) {
            self.counters.duplicates_dropped += 1;
            tracing::debug!(actor = %batch.actor_id, instance = batch.instance, seq = batch.seq, "dropped a batch sent again");
            return Ok(());
        }
        let before = (self.replay.len(), self.replay.inserted());
        self.replay.push_rows(&TransitionRows {
            obs: &batch.obs,
            actions: &batch.actions,
            rewards: &batch.rewards,
            next_obs: &batch.next_obs,
            terminated: &batch.terminated,
            truncated: &batch.truncated,
            source_mean: &batch.source_mean,
            source_log_std: &batch.source_log_std,
            extra: &batch.extra,
        })?;
        if batch.value_count() > 0 {
            // MAMBA's Monte-Carlo samples of the sources' values, from the actors' roll-outs.
            if self.agent.source_values().is_some() {
                let d = batch.shape.obs_dim;
                let samples: Vec<ValueSample> = (0..batch.value_count())
                    .map(|j| ValueSample {
                        obs: batch.value_obs[j * d..(j + 1) * d].to_vec(),
                        source: batch.value_sources[j] as usize,
                        ret: batch.value_returns[j],
                    })
                    .collect();
                self.agent.add_value_samples(&samples)?;
            } else {
                tracing::warn!(actor = %batch.actor_id, values = batch.value_count(), "dropped value samples: only MAMBA learns from them");
            }
        }
        let credit = update_credit(&self.agent, &self.replay, before, batch.count);
        self.counters.limiter.inserted(credit);
        self.counters.env_steps = self.replay.inserted();
        let index = self
            .shared
            .actors()
            .get(&batch.actor_id)
            .map_or(-1.0, |a| f64::from(a.index));
        for e in &batch.episodes {
            self.counters.episodes += 1;
            episode_log.write(&[
                ("env_step", self.counters.env_steps as f64),
                ("return", f64::from(e.episode_return)),
                ("success", f64::from(u8::from(e.success))),
                ("length", f64::from(e.length)),
                ("actor", index),
            ])?;
        }
        self.shared.note_batch(batch);
        Ok(())
    }

    fn broadcast(&mut self) -> Result<()> {
        let version = self.agent.updates() + 1;
        if version <= self.published {
            return Ok(());
        }
        let weights = self
            .agent
            .weights()
            .context("cannot collect the weights to broadcast")?;
        self.broadcaster.publish(&weights, version)?;
        self.published = version;
        self.counters.weights_version = version;
        Ok(())
    }

    fn publish_status(&self, rates: (f64, f64)) {
        let c = &self.counters;
        let mut names = self.behavior.source_names();
        names.push("target".into());
        let reply = v1::StatusReply {
            env_steps: c.env_steps,
            updates: self.agent.updates(),
            updates_per_env_step: c.limiter.ratio(),
            replay_size: self.replay.len() as u64,
            weights_version: c.weights_version,
            episodes: c.episodes,
            has_eval: c.eval.last_eval.is_some(),
            last_eval_success: c.eval.last_eval.map_or(0.0, |(_, s)| s),
            guidance_fractions: names
                .into_iter()
                .zip(self.guidance.iter().copied())
                .collect(),
            transitions_per_sec: rates.0,
            updates_per_sec: rates.1,
            duplicates_dropped: c.duplicates_dropped,
            ..Default::default()
        };
        *self
            .shared
            .snapshot
            .lock()
            .unwrap_or_else(|p| p.into_inner()) = reply;
    }

    fn run(mut self, options: &LearnerOptions) -> Result<LearnerSummary> {
        let stop = Arc::new(AtomicBool::new(false));
        {
            let stop = stop.clone();
            // A second handler in one process (tests) is refused; the first one still works.
            let _ = ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst));
        }
        let cfg = self.config.clone();
        let total = cfg.run.total_env_steps;
        let batch_hint = cfg.distributed.batch_transitions;
        let drain_cap = MAX_DRAIN.max(QUEUED_BATCHES * cfg.distributed.actors + 1);
        let progress = progress_bar(options.progress, total, self.counters.env_steps);
        let mut logs = Logs {
            updates: self.run.metrics_log("updates")?,
            episodes: self.run.metrics_log("episodes")?,
            window: MetricsWindow::new(self.config.agent.algorithm),
            progress,
        };
        let started = Instant::now();
        let start_steps = self.counters.env_steps;
        let mut rates = Rates::new(started, start_steps, self.agent.updates());
        let mut last_tick = Instant::now();
        let mut interrupted = false;
        tracing::info!(
            run = %self.run.root().display(), task = %cfg.env.task, algorithm = ?cfg.agent.algorithm,
            transport = ?cfg.distributed.transport, from_step = self.counters.env_steps,
            addr = %self.server.as_ref().map(|s| s.local_addr().to_string()).unwrap_or_default(), "learner serving"
        );
        // The initial weights, so that every actor acts with the learner's networks.
        self.broadcast()?;
        self.publish_status((0.0, 0.0));
        self.set_readiness(Readiness::Ready);

        loop {
            // The evaluator's results, as they come: the learner never waits for them here.
            if let Some((_, r)) = self
                .end
                .record_evaluations(&mut self.counters.eval, false)?
            {
                logs.progress
                    .set_message(format!("success {:.2}", r.success_rate));
            }
            if stop.load(Ordering::SeqCst) {
                interrupted = true;
                tracing::warn!(
                    env_step = self.counters.env_steps,
                    "interrupted: writing a final checkpoint"
                );
                break;
            }
            if self.counters.env_steps >= total && !self.may_update() {
                break;
            }
            // Drain (unless the learner is too far behind: then the actors wait). Once
            // draining, take everything queued: iceoryx2 hands out one publisher's samples
            // before the next one's, so stopping early would starve the other actors.
            let mut drained = 0;
            let draining = self.counters.env_steps < total && self.may_insert(batch_hint);
            if draining {
                *self
                    .shared
                    .looked_at
                    .lock()
                    .unwrap_or_else(|p| p.into_inner()) = Instant::now();
            }
            while draining && drained < drain_cap && self.counters.env_steps < total {
                let wait = if drained == 0 && !self.may_update() {
                    DATA_WAIT
                } else {
                    Duration::ZERO
                };
                let Some(batch) = self.recv(wait)? else { break };
                let before = self.counters.env_steps;
                self.ingest(&batch, &mut logs.episodes)?;
                self.periodic(before, &mut logs, started, start_steps)?;
                drained += 1;
            }
            // Update, as far as the data allows.
            let mut n = 0;
            while n < UPDATE_CHUNK && self.may_update() {
                let m = self.agent.update(&self.replay, self.replay.inserted())?;
                if !m.guidance_fractions.is_empty() {
                    self.guidance.clone_from(&m.guidance_fractions);
                }
                logs.window.add(&m);
                self.counters.limiter.updated();
                n += 1;
                if self
                    .agent
                    .updates()
                    .is_multiple_of(cfg.distributed.weights_every)
                {
                    self.broadcast()?;
                }
            }
            self.counters.updates = self.agent.updates();
            let t = self.counters.env_steps;
            if last_tick.elapsed() >= Duration::from_millis(100) {
                self.broadcaster.tick();
                self.publish_status(rates.tick(t, self.agent.updates()));
                last_tick = Instant::now();
            }
        }
        logs.progress.finish_and_clear();
        // Shutting down: health NOT_SERVING through the final evaluation, checkpoint and
        // linger (Status still answers, so the actors learn the run is over).
        self.set_readiness(Readiness::Stopping);
        self.counters.updates = self.agent.updates();
        // Actors act on the newest weights until the very end.
        self.broadcast()?;

        // The final evaluation and checkpoint come after the owed updates.
        let outcome = Outcome {
            started,
            start_steps,
            episodes: self.counters.episodes,
            interrupted,
            // `run.stop_at_success` is honoured by `iob train` only.
            stopped_at_success: false,
        };
        let run = self.end.finish(
            &mut self.agent,
            &self.replay,
            &self.behavior,
            &mut self.counters,
            &outcome,
        )?;
        self.publish_status(rates.tick(run.env_steps, self.agent.updates()));
        let summary = LearnerSummary {
            run,
            transport: format!("{:?}", cfg.distributed.transport).to_lowercase(),
            updates_per_env_step: self.counters.limiter.ratio(),
            actors_registered: self.shared.actors().len(),
            rejected_batches: self.rejects.snapshot(),
            resumed_from_step: self.resumed_from,
            duplicates_dropped: self.counters.duplicates_dropped,
        };
        self.run.write_summary(&summary)?;
        if !interrupted {
            self.linger(&stop);
        }
        if let Some(server) = self.server.take()
            && let Err(e) = server.shutdown_blocking()
        {
            tracing::warn!(error = %e, "learner service did not shut down cleanly");
        }
        Ok(summary)
    }

    fn set_readiness(&self, readiness: Readiness) {
        if let Some(server) = &self.server {
            server.set_readiness(readiness);
            tracing::debug!(?readiness, "learner readiness");
        }
    }

    /// The run is over: keep answering status (`env_steps` at the total tells actors to
    /// exit) and drain, discarding, so no actor stays blocked in a send, until the actors
    /// have gone or [`END_GRACE`] has passed.
    fn linger(&mut self, stop: &AtomicBool) {
        let start = Instant::now();
        let mut last_batch = Instant::now();
        while start.elapsed() < END_GRACE && !stop.load(Ordering::SeqCst) {
            match self.recv(Duration::from_millis(50)) {
                Ok(Some(_)) => last_batch = Instant::now(),
                Ok(None) => {}
                Err(_) => break,
            }
            let quiet = last_batch.elapsed() > Duration::from_millis(500);
            if quiet
                && !self.shared.any_stream_open()
                && start.elapsed() > Duration::from_millis(1500)
            {
                break;
            }
        }
    }

    /// Metrics row, evaluation and checkpoint when the batch just taken crossed their
    /// `run.*_every` multiple.
    fn periodic(
        &mut self,
        before: u64,
        logs: &mut Logs,
        started: Instant,
        start_steps: u64,
    ) -> Result<()> {
        let cfg = &self.config.run;
        let (log_every, eval_every, checkpoint_every) =
            (cfg.log_every, cfg.eval_every, cfg.checkpoint_every);
        let t = self.counters.env_steps;
        logs.progress.set_position(t.min(cfg.total_env_steps));
        if crossed(before, t, log_every) {
            let elapsed = started.elapsed().as_secs_f64().max(1e-9);
            let row = logs.window.row(
                t,
                self.agent.updates(),
                (t - start_steps) as f64 / elapsed,
                &self.candidate_names,
                &self.option_names,
                None,
            );
            logs.updates.write(&row)?;
            logs.window = MetricsWindow::new(self.config.agent.algorithm);
        }
        // At the end of the run the final evaluation and checkpoint follow the owed updates.
        let last = t >= cfg.total_env_steps;
        if crossed(before, t, eval_every) && !last {
            self.end.evaluate(&mut self.agent, t)?;
        }
        if crossed(before, t, checkpoint_every) && !last {
            self.checkpoint()?;
        }
        Ok(())
    }

    /// Writes the agent's checkpoint and the learner's counters, crash-safe (see
    /// [`RunEnd::checkpoint`]): a learner killed at any point (`iob launch` then resumes it)
    /// leaves a pair that `--resume` can use.
    fn checkpoint(&mut self) -> Result<()> {
        self.counters.updates = self.agent.updates();
        self.end.checkpoint(
            &self.agent,
            &self.replay,
            &self.behavior,
            &mut self.counters,
        )
    }
}

/// The update credit of `rows` transitions just pushed into `replay`, which held
/// `(len, inserted)` = `before`: as the trainer gives it, one per transition that landed
/// with updates allowed, each judged as it landed (a batch can end the random phase).
fn update_credit(agent: &Agent, replay: &ReplayBuffer, before: (usize, u64), rows: usize) -> u64 {
    let (stored, inserted) = before;
    let landed_ready = (1..=rows).filter(|&k| {
        let stored_then = (stored + k).min(replay.capacity());
        agent.ready_with(stored_then, inserted + k as u64)
    });
    landed_ready.count() as u64
}

#[cfg(test)]
mod tests {
    use iob_agent::Transition;
    use iob_config::AgentConfig;

    use super::*;

    #[test]
    fn a_batch_is_credited_as_its_rows_would_be_one_by_one() {
        // Updates may start at 40 inserted transitions, 16 stored; the ring holds 32.
        let cfg = AgentConfig {
            algorithm: iob_config::Algorithm::Sac,
            actor_hidden: vec![4],
            critic_hidden: vec![4],
            batch_size: 16,
            random_steps: 40,
            replay_capacity: 32,
            ..AgentConfig::default()
        };
        let agent = Agent::new(&cfg, 2, 1, 0, tch::Device::Cpu, 0).unwrap();
        let t = Transition {
            obs: vec![0.0; 2],
            action: vec![0.0],
            reward: 0.0,
            next_obs: vec![0.0; 2],
            terminated: false,
            truncated: false,
            source_mean: Vec::new(),
            source_log_std: Vec::new(),
            extra: Vec::new(),
        };
        let (mut one_by_one, mut batched) = (agent.new_replay(), agent.new_replay());
        // Batches before, across and after the end of the random phase.
        for rows in [7, 30, 1, 9, 25] {
            let mut expected = 0;
            for _ in 0..rows {
                one_by_one.push(&t).unwrap();
                expected += u64::from(agent.ready_to_update(&one_by_one));
            }
            let before = (batched.len(), batched.inserted());
            for _ in 0..rows {
                batched.push(&t).unwrap();
            }
            let credit = update_credit(&agent, &batched, before, rows);
            assert_eq!(credit, expected, "batch of {rows} after {before:?}");
        }
    }
}
