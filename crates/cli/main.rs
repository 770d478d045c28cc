//! `iob`: the command-line front end. A thin layer: each subcommand parses its flags and
//! calls into the libraries under `crates/`.

use anyhow::Result;
use clap::{Parser, Subcommand};

mod env_cmd;
mod logging;

#[derive(Parser)]
#[command(name = "iob", version, about = "Multi-policy reuse (IOB) on Meta-World, as a distributed actor-learner system")]
struct Cli {
    #[command(flatten)]
    log: logging::LogArgs,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Meta-World environments: list, replay, rollout, bench
    #[command(subcommand)]
    Env(env_cmd::EnvCommand),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    logging::init(&cli.log);
    match run(cli.command) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            // `{:#}` prints the whole context chain on one line, without a backtrace.
            eprintln!("error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(command: Command) -> Result<()> {
    match command {
        Command::Env(cmd) => env_cmd::run(cmd),
    }
}
