//! `iob experiment`: run a suite's grid of methods × targets × seeds, or show its state.

use std::path::PathBuf;

use anyhow::{Context, Result};
use iob_runtime::{ExperimentOptions, GridFilter, Suite, run_experiment, status_table};

#[derive(clap::Subcommand, Debug)]
pub enum ExperimentCommand {
    /// Start, resume or skip every run of a suite (each one an `iob train` child)
    Run(RunArgs),
    /// Each planned run of a suite, its folder and state (done / partial / pending)
    Status(StatusArgs),
}

/// Which suite, and which of its runs.
#[derive(clap::Args, Debug)]
pub struct Selection {
    /// Suite file, e.g. configs/experiments/cpu-mini.toml.
    #[arg(long, value_name = "FILE")]
    pub suite: PathBuf,
    /// Only this method (repeatable).
    #[arg(long = "method", value_name = "M")]
    pub methods: Vec<String>,
    /// Only this target task (repeatable).
    #[arg(long = "target", value_name = "T")]
    pub targets: Vec<String>,
    /// Only this seed (repeatable).
    #[arg(long = "seed", value_name = "S")]
    pub seeds: Vec<u64>,
}

impl Selection {
    fn load(self) -> Result<(Suite, GridFilter)> {
        let suite = Suite::load(&self.suite)?;
        let filter = GridFilter {
            methods: self.methods,
            targets: self.targets,
            seeds: self.seeds,
        };
        Ok((suite, filter))
    }
}

#[derive(clap::Args, Debug)]
pub struct RunArgs {
    #[command(flatten)]
    pub selection: Selection,
    /// Runs at once (each uses its config's run.threads).
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub jobs: usize,
    /// Resolve and validate every run and print the plan; start nothing.
    #[arg(long)]
    pub dry_run: bool,
}

#[derive(clap::Args, Debug)]
pub struct StatusArgs {
    #[command(flatten)]
    pub selection: Selection,
}

pub fn run(command: ExperimentCommand) -> Result<()> {
    match command {
        ExperimentCommand::Run(args) => {
            let (suite, filter) = args.selection.load()?;
            let options = ExperimentOptions {
                // The `iob` launcher execs `iob-core`, so this is the program itself.
                exe: std::env::current_exe().context("cannot locate the running program")?,
                jobs: args.jobs,
                filter,
                dry_run: args.dry_run,
            };
            let report = run_experiment(&suite, &options)?;
            anyhow::ensure!(
                report.failed.is_empty(),
                "{} run(s) failed: {}",
                report.failed.len(),
                report
                    .failed
                    .iter()
                    .map(|(_, log)| log.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
            anyhow::ensure!(
                !report.interrupted,
                "interrupted; run the same command again to resume"
            );
            Ok(())
        }
        ExperimentCommand::Status(args) => {
            let (suite, filter) = args.selection.load()?;
            print!("{}", status_table(&suite, &filter)?);
            Ok(())
        }
    }
}
