//! `iob continual`: learn a sequence of tasks in one network (Fine-tuning, PackNet,
//! PackNet+IOB), resumable mid-sequence.

use std::path::PathBuf;

use anyhow::{Context, Result};
use iob_runtime::{ContinualOptions, ContinualSuite, run_continual, suite_progress};

#[derive(clap::Subcommand, Debug)]
pub enum ContinualCommand {
    /// Train every (method, seed) chain of a continual suite, task after task (each task an
    /// `iob train` child), resuming or skipping what its folders hold
    Run(RunArgs),
    /// Where each chain (its first unfinished task) and each reference stands, read from
    /// the run folders; starts nothing
    Status(Selection),
}

/// A suite and, optionally, some of its chains.
#[derive(clap::Args, Debug)]
pub struct Selection {
    /// Continual suite file, e.g. configs/continual/cpu-mini.toml.
    #[arg(long, value_name = "FILE")]
    pub suite: PathBuf,
    /// Only this method's chains (repeatable; e.g. packnet-iob). The suite's single-task
    /// references still run (every method's FT is measured against them).
    #[arg(long = "method", value_name = "M")]
    pub methods: Vec<String>,
    /// Only this seed's chains and references (repeatable).
    #[arg(long = "seed", value_name = "S")]
    pub seeds: Vec<u64>,
}

impl Selection {
    fn load(&self) -> Result<ContinualSuite> {
        let mut suite = ContinualSuite::load(&self.suite)?;
        suite.retain(&self.methods, &self.seeds)?;
        Ok(suite)
    }
}

#[derive(clap::Args, Debug)]
pub struct RunArgs {
    #[command(flatten)]
    pub selection: Selection,
    /// Chains (method, seed) at once (each task uses its config's run.threads).
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub jobs: usize,
    /// Resolve and validate every task's config and print where each chain stands; start
    /// nothing.
    #[arg(long)]
    pub dry_run: bool,
}

pub fn run(command: ContinualCommand) -> Result<()> {
    match command {
        ContinualCommand::Run(args) => {
            let suite = args.selection.load()?;
            if args.dry_run {
                let progress = suite_progress(&suite)?;
                print!("{}", progress.render(&suite));
                println!(
                    "dry run of continual suite {}: every task of {} chains and {} references \
                     resolves and validates; nothing started",
                    suite.name, progress.chains, progress.references
                );
                return Ok(());
            }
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
        ContinualCommand::Status(selection) => {
            let suite = selection.load()?;
            print!("{}", suite_progress(&suite)?.render(&suite));
            Ok(())
        }
    }
}
