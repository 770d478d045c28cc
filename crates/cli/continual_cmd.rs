//! `iob continual`: learn a sequence of tasks in one network (Fine-tuning, PackNet,
//! PackNet+IOB), resumable mid-sequence.

use std::path::PathBuf;

use anyhow::{Context, Result};
use iob_runtime::{ContinualOptions, ContinualSuite, run_continual};

#[derive(clap::Subcommand, Debug)]
pub enum ContinualCommand {
    /// Train every (method, seed) chain of a continual suite, task after task (each task an
    /// `iob train` child), resuming or skipping what its folders hold
    Run(RunArgs),
}

#[derive(clap::Args, Debug)]
pub struct RunArgs {
    /// Continual suite file, e.g. configs/continual/cpu-mini.toml.
    #[arg(long, value_name = "FILE")]
    pub suite: PathBuf,
    /// Chains (method, seed) at once (each task uses its config's run.threads).
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub jobs: usize,
    /// Only this method's chains (repeatable; e.g. packnet-iob).
    #[arg(long = "method", value_name = "M")]
    pub methods: Vec<String>,
    /// Only this seed's chains and references (repeatable).
    #[arg(long = "seed", value_name = "S")]
    pub seeds: Vec<u64>,
}

pub fn run(command: ContinualCommand) -> Result<()> {
    match command {
        ContinualCommand::Run(args) => {
            let mut suite = ContinualSuite::load(&args.suite)?;
            suite.retain(&args.methods, &args.seeds)?;
            let options = ContinualOptions {
                // The `iob` launcher execs `iob-core`, so this is the program itself.
                exe: std::env::current_exe().context("cannot locate the running program")?,
                jobs: args.jobs,
            };
            let report = run_continual(&suite, &options)?;
            anyhow::ensure!(
                report.failed.is_empty(),
                "{} chain(s) failed: {}",
                report.failed.len(),
                report
                    .failed
                    .iter()
                    .map(|(dir, why)| format!("{}: {why}", dir.display()))
                    .collect::<Vec<_>>()
                    .join("; ")
            );
            anyhow::ensure!(
                !report.interrupted,
                "interrupted; run the same command again to resume"
            );
            Ok(())
        }
    }
}
