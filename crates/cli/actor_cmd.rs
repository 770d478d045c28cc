//! `iob actor`: one actor of a distributed run (environments and Behavior-π).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use iob_config::RunConfig;
use iob_runtime::{ActorOptions, run_actor};

#[derive(clap::Args, Debug)]
pub struct ActorArgs {
    /// Run configuration (TOML): the same as the learner's.
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// The learner's gRPC address (host:port).
    #[arg(long, value_name = "ADDR", default_value = iob_runtime::status::DEFAULT_ADDR)]
    pub learner: String,
    /// Actor id, unique within the run (default: <hostname>-<pid>).
    #[arg(long, value_name = "NAME")]
    pub id: Option<String>,
    /// Exit with an error after this many seconds without reaching the learner.
    #[arg(long, value_name = "SECONDS", default_value_t = 120)]
    pub give_up_after: u64,
    /// Index of the actor within the run, for its seeds (default: assigned by the learner).
    #[arg(long, value_name = "N")]
    pub index: Option<u32>,
    /// Times this actor was restarted before (seeds: a restart draws new episodes).
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub incarnation: u32,
    /// Shared secret to present to the learner, instead of distributed.token (prefer the
    /// environment variable: a command line is visible to every user of the host).
    #[arg(long, env = "IOB_TOKEN", hide_env_values = true, value_name = "TOKEN")]
    pub token: Option<String>,
    /// Benchmarks only: pack batches but drop them instead of sending.
    #[arg(long, hide = true)]
    pub discard_batches: bool,
    /// Benchmarks only: rewrite this file with the step count ten times a second.
    #[arg(long, hide = true, value_name = "FILE")]
    pub progress_file: Option<PathBuf>,
}

pub fn run(args: ActorArgs) -> Result<()> {
    let mut config = RunConfig::load(&args.config)?;
    if let Some(token) = args.token.clone().filter(|t| !t.is_empty()) {
        config.distributed.token = token;
    }
    let options = ActorOptions {
        learner: args.learner.clone(),
        id: args.id.clone(),
        give_up_after: Duration::from_secs(args.give_up_after),
        index: args.index,
        incarnation: args.incarnation,
        discard_batches: args.discard_batches,
        progress_file: args.progress_file.clone(),
    };
    let report = run_actor(&config, &options)
        .with_context(|| format!("actor for the learner at {} failed", args.learner))?;
    println!("{}", serde_json::to_string(&report)?);
    Ok(())
}
