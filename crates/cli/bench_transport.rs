//! `iob bench transport`: raw transition throughput of the iceoryx2 and gRPC transports
//! (synthetic batches, no environments), and the pipeline's overhead: real actor
//! processes' env steps/s when shipping to an ingest-only learner over each transport,
//! against the same actors shipping nothing. Flag parsing and printing only; the
//! measurements are `iob_transport::bench::bench_transport` and
//! `iob_runtime::pipeline_bench::bench_pipeline`.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use iob_config::RunConfig;
use iob_runtime::pipeline_bench::{PipelineBenchOptions, PipelineReport, bench_pipeline};
use iob_transport::Shape;
use iob_transport::bench::{BenchConfig, BenchReport, BenchTransport, bench_transport};

/// The pipeline's default config (push-wall-v3, scripted sources, 2x256 networks).
const BENCH_CONFIG: &str = include_str!("../../configs/bench-transport.toml");

#[derive(Args, Debug, Clone)]
pub struct TransportBenchArgs {
    /// Which measurements: raw transport throughput, the pipeline's overhead, or both.
    #[arg(long, value_enum, default_value_t = What::Both)]
    pub what: What,
    /// Transport of the raw measurement.
    #[arg(long, value_enum, default_value_t = TransportChoice::Both)]
    pub transport: TransportChoice,
    /// Sending threads (raw) and actor processes (pipeline).
    #[arg(long, default_value_t = 2)]
    pub actors: usize,
    /// Transitions per batch (raw).
    #[arg(long, default_value_t = 1000)]
    pub batch_transitions: usize,
    /// Timed batches per actor.
    #[arg(long, default_value_t = 200)]
    pub batches: usize,
    /// Untimed batches per actor first (connections, page faults).
    #[arg(long, default_value_t = 10)]
    pub warmup: usize,
    /// Observation size (Meta-World: 39).
    #[arg(long, default_value_t = 39)]
    pub obs_dim: usize,
    /// Action size (Meta-World: 4).
    #[arg(long, default_value_t = 4)]
    pub action_dim: usize,
    /// Source policies whose Gaussians ride along with each transition.
    #[arg(long, default_value_t = 4)]
    pub num_sources: usize,
    /// Run config of the pipeline's learner and actors (default: configs/bench-transport.toml,
    /// built in).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Meta-World task the pipeline's actors step instead of the config's.
    #[arg(long)]
    pub task: Option<String>,
    /// Transitions per batch in the pipeline instead of distributed.batch_transitions.
    #[arg(long, value_name = "N")]
    pub pipeline_batch_transitions: Option<usize>,
    /// Timed seconds per pipeline arm (baseline, iceoryx2, gRPC).
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
    /// Seconds each pipeline arm steps before timing.
    #[arg(long, default_value_t = 2.0)]
    pub warmup_seconds: f64,
    /// Rounds of the three pipeline arms; each arm's figure is the median.
    #[arg(long, default_value_t = 3)]
    pub repeats: usize,
    /// Keep the pipeline's run folders and logs here (default: a temporary folder,
    /// removed afterwards).
    #[arg(long, value_name = "DIR")]
    pub work_dir: Option<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum What {
    Raw,
    Pipeline,
    Both,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum TransportChoice {
    Iceoryx2,
    Grpc,
    Both,
}

pub fn run_transport(args: TransportBenchArgs) -> Result<()> {
    let raw = if args.what == What::Pipeline {
        Vec::new()
    } else {
        run_raw(&args)?
    };
    let pipeline = if args.what == What::Raw {
        None
    } else {
        Some(run_pipeline(&args)?)
    };
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    if args.json {
        let raw: serde_json::Map<String, serde_json::Value> = raw
            .iter()
            .map(|r| {
                Ok((
                    format!("{:?}", r.transport).to_lowercase(),
                    serde_json::to_value(r)?,
                ))
            })
            .collect::<Result<_>>()?;
        let object = serde_json::json!({
            "bench": "transport",
            "raw": (!raw.is_empty()).then_some(raw),
            "pipeline": pipeline,
        });
        writeln!(out, "{object}")?;
        return Ok(());
    }
    for r in &raw {
        writeln!(
            out,
            "{:<9} {} actors x {} batches of {} transitions: {:>12.0} transitions/s, {:>8.1} batches/s, {:>8.1} MB/s payload ({:.2} s)",
            format!("{:?}", r.transport).to_lowercase(),
            r.actors,
            r.batches / r.actors as u64,
            r.batch_transitions,
            r.transitions_per_sec,
            r.batches_per_sec,
            r.payload_mb_per_sec,
            r.seconds
        )?;
    }
    if let Some(p) = &pipeline {
        print_pipeline(&mut out, p)?;
    }
    Ok(())
}

fn print_pipeline(out: &mut impl Write, p: &PipelineReport) -> Result<()> {
    writeln!(
        out,
        "pipeline: {} actor process{} on {} ({} env{} each, batches of {}), {} s timed after {} s, median of {}",
        p.actors,
        if p.actors == 1 { "" } else { "es" },
        p.task,
        p.envs_per_actor,
        if p.envs_per_actor == 1 { "" } else { "s" },
        p.batch_transitions,
        p.seconds,
        p.warmup_seconds,
        p.repeats
    )?;
    writeln!(
        out,
        "  baseline (nothing shipped) {:>8.0} env steps/s",
        p.baseline_env_steps_per_sec
    )?;
    writeln!(
        out,
        "  iceoryx2                   {:>8.0} env steps/s  {:.3} of baseline (target {:.2}: {})",
        p.iceoryx2_env_steps_per_sec,
        p.iceoryx2_ratio,
        p.target_ratio,
        if p.iceoryx2_pass { "pass" } else { "FAIL" }
    )?;
    writeln!(
        out,
        "  grpc                       {:>8.0} env steps/s  {:.3} of baseline",
        p.grpc_env_steps_per_sec, p.grpc_ratio
    )?;
    Ok(())
}

fn run_pipeline(args: &TransportBenchArgs) -> Result<PipelineReport> {
    let mut config = match &args.config {
        Some(path) => RunConfig::load(path)?,
        None => RunConfig::parse(
            BENCH_CONFIG,
            Path::new("configs/bench-transport.toml (built in)"),
        )?,
    };
    if let Some(task) = &args.task {
        config.env.task.clone_from(task);
    }
    if let Some(n) = args.pipeline_batch_transitions {
        anyhow::ensure!(n >= 1, "--pipeline-batch-transitions must be at least 1");
        config.distributed.batch_transitions = n;
    }
    let seconds = |s: f64, flag: &str| {
        Duration::try_from_secs_f64(s).with_context(|| format!("{flag} {s} is not a duration"))
    };
    let options = PipelineBenchOptions {
        exe: std::env::current_exe().context("cannot locate the iob executable to spawn")?,
        actors: args.actors,
        warmup: seconds(args.warmup_seconds, "--warmup-seconds")?,
        window: seconds(args.seconds, "--seconds")?,
        repeats: args.repeats,
        work_dir: args.work_dir.clone(),
    };
    bench_pipeline(&config, &options).context("benchmarking the pipeline's overhead")
}

fn run_raw(args: &TransportBenchArgs) -> Result<Vec<BenchReport>> {
    let kinds: &[BenchTransport] = match args.transport {
        TransportChoice::Iceoryx2 => &[BenchTransport::Iceoryx2],
        TransportChoice::Grpc => &[BenchTransport::Grpc],
        TransportChoice::Both => &[BenchTransport::Iceoryx2, BenchTransport::Grpc],
    };
    let mut reports: Vec<BenchReport> = Vec::new();
    for &transport in kinds {
        let config = BenchConfig {
            transport,
            actors: args.actors,
            batch_transitions: args.batch_transitions,
            shape: Shape {
                obs_dim: args.obs_dim,
                action_dim: args.action_dim,
                num_sources: args.num_sources,
            },
            batches_per_actor: args.batches,
            warmup_batches: args.warmup,
        };
        let report = bench_transport(&config)
            .with_context(|| format!("benchmarking the {transport:?} transport"))?;
        reports.push(report);
    }
    Ok(reports)
}
