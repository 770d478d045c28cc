//! `iob train`: the single-process trainer.

use std::path::PathBuf;

use anyhow::{Context, Result};
use iob_config::RunConfig;
use iob_runtime::{TrainOptions, resume, train};

#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    /// Run configuration (TOML), e.g. configs/quickstart.toml.
    #[arg(long, value_name = "FILE", required_unless_present = "resume")]
    pub config: Option<PathBuf>,
    /// Run folder to create (default: <run.out_dir>/<run.name>-<time>).
    #[arg(long, value_name = "DIR", conflicts_with = "resume")]
    pub out: Option<PathBuf>,
    /// Continue the run in this folder from its latest checkpoint.
    #[arg(long, value_name = "RUN_DIR", conflicts_with = "config")]
    pub resume: Option<PathBuf>,
    /// Override run.total_env_steps.
    #[arg(long, value_name = "N")]
    pub steps: Option<u64>,
    /// Override run.seed.
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,
    /// Do not draw a progress bar.
    #[arg(long)]
    pub no_progress: bool,
    /// Print the summary as one JSON line on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: TrainArgs) -> Result<()> {
    let options = TrainOptions {
        out: args.out.clone(),
        progress: !args.no_progress,
    };
    let summary = match (&args.config, &args.resume) {
        (_, Some(dir)) => {
            anyhow::ensure!(
                args.steps.is_none() && args.seed.is_none(),
                "--steps and --seed cannot change a resumed run; edit its config.toml"
            );
            resume(dir, &options)?
        }
        (Some(path), None) => {
            let mut config = RunConfig::load(path)?;
            if let Some(steps) = args.steps {
                config.run.total_env_steps = steps;
            }
            if let Some(seed) = args.seed {
                config.run.seed = seed;
            }
            train(&config, &options)
                .with_context(|| format!("training with {} failed", path.display()))?
        }
        (None, None) => unreachable!("clap requires --config or --resume"),
    };
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        let fmt = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.2}"));
        println!(
            "trained {} on {} for {} env steps ({} updates, {:.0} steps/s); final success rate {}, best {}",
            summary.algorithm,
            summary.task,
            summary.env_steps,
            summary.updates,
            summary.env_steps_per_sec,
            fmt(summary.final_success_rate),
            fmt(summary.best_success_rate),
        );
        println!("run folder: {}", summary.run_dir.display());
    }
    Ok(())
}
