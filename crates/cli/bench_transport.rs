//! `iob bench transport`: raw transition throughput of the iceoryx2 and gRPC
//! transports (no environments). Flag parsing and printing only; the measurement is
//! `iob_transport::bench::bench_transport`.

use std::io::Write;

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use iob_transport::Shape;
use iob_transport::bench::{BenchConfig, BenchReport, BenchTransport, bench_transport};

#[derive(Args, Debug, Clone)]
pub struct TransportBenchArgs {
    /// Transport to measure.
    #[arg(long, value_enum, default_value_t = TransportChoice::Both)]
    pub transport: TransportChoice,
    /// Sending actor threads.
    #[arg(long, default_value_t = 2)]
    pub actors: usize,
    /// Transitions per batch.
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
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum TransportChoice {
    Iceoryx2,
    Grpc,
    Both,
}

pub fn run_transport(args: TransportBenchArgs) -> Result<()> {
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
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    if args.json {
        let object = serde_json::json!({ "bench": "transport", "results": reports });
        writeln!(out, "{object}")?;
    } else {
        for r in &reports {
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
    }
    Ok(())
}
