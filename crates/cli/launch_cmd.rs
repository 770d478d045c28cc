//! `iob launch`: a learner and N actors on this machine, supervised.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use iob_config::RunConfig;
use iob_runtime::{LaunchOptions, launch};

#[derive(clap::Args, Debug)]
pub struct LaunchArgs {
    /// Run configuration (TOML), e.g. configs/quickstart.toml.
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// Actor processes (default: distributed.actors).
    #[arg(long, value_name = "N")]
    pub actors: Option<usize>,
    /// Run folder to create (default: <run.out_dir>/<run.name>-<time>).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Address the learner serves on instead of distributed.listen (port 0: any free port).
    #[arg(long, value_name = "ADDR")]
    pub listen: Option<String>,
    /// Seconds between status lines (0: none).
    #[arg(long, value_name = "SECONDS", default_value_t = 5.0)]
    pub status_every: f64,
    /// Restarts allowed per actor, and for the learner (from its latest checkpoint).
    #[arg(long, value_name = "N", default_value_t = 5)]
    pub max_restarts: u32,
    /// Print the learner's summary as one JSON line at the end.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: LaunchArgs) -> Result<()> {
    let mut config = RunConfig::load(&args.config)?;
    if let Some(listen) = &args.listen {
        config.distributed.listen.clone_from(listen);
    }
    let options = LaunchOptions {
        actors: args.actors.unwrap_or(config.distributed.actors),
        out: args.out.clone(),
        exe: std::env::current_exe().context("cannot locate the iob executable to spawn")?,
        status_every: (args.status_every > 0.0).then(|| Duration::from_secs_f64(args.status_every)),
        max_restarts: args.max_restarts,
    };
    let report = launch(&config, &options)
        .with_context(|| format!("launching {} failed", args.config.display()))?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    match &report.summary {
        Some(s) => {
            let fmt = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.2}"));
            println!(
                "{} {} on {}: {} env steps, {} updates ({:.2} per step), {:.0} steps/s, {} actor restarts, {} learner restarts",
                if report.interrupted {
                    "interrupted"
                } else {
                    "finished"
                },
                s.run.algorithm,
                s.run.task,
                s.run.env_steps,
                s.run.updates,
                s.updates_per_env_step,
                s.run.env_steps_per_sec,
                report.actor_restarts,
                report.learner_restarts
            );
            println!(
                "evaluation: final success rate {} (mean return {}), best {}, first success at step {}",
                fmt(s.run.final_success_rate),
                fmt(s.run.final_mean_return),
                fmt(s.run.best_success_rate),
                s.run
                    .first_success_step
                    .map_or("-".to_owned(), |t| t.to_string())
            );
        }
        None => println!("the learner left no summary"),
    }
    println!("run folder: {}", report.run_dir.display());
    Ok(())
}
