//! `iob learner`: the learner of a distributed run (replay, updates, weights, status).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use iob_config::RunConfig;
use iob_runtime::{LearnerOptions, resume_learner, run_learner};

#[derive(clap::Args, Debug)]
pub struct LearnerArgs {
    /// Run configuration (TOML), e.g. configs/quickstart.toml.
    #[arg(long, value_name = "FILE", required_unless_present = "resume")]
    pub config: Option<PathBuf>,
    /// Run folder to create (default: <run.out_dir>/<run.name>-<time>).
    #[arg(long, value_name = "DIR", conflicts_with = "resume")]
    pub out: Option<PathBuf>,
    /// Continue the run in this folder from its latest checkpoint (its config.toml is used).
    #[arg(long, value_name = "RUN_DIR", conflicts_with = "config")]
    pub resume: Option<PathBuf>,
    /// With --out: when that folder already holds a checkpoint, resume from it instead of
    /// starting over (for schedulers that requeue or restart the learner: Slurm,
    /// Kubernetes). Its stored config must then equal --config's.
    #[arg(long, requires = "out")]
    pub or_resume: bool,
    /// Shared secret actors must present, instead of distributed.token (prefer the
    /// environment variable: a command line is visible to every user of the host).
    #[arg(long, env = "IOB_TOKEN", hide_env_values = true, value_name = "TOKEN")]
    pub token: Option<String>,
    /// Address to serve on instead of distributed.listen (port 0: any free port; the
    /// bound address is written to <run>/learner.addr).
    #[arg(long, value_name = "ADDR")]
    pub listen: Option<String>,
    /// Draw a progress bar on stderr.
    #[arg(long)]
    pub progress: bool,
    /// Print the summary as one JSON line on stdout.
    #[arg(long)]
    pub json: bool,
    /// Benchmarks only: take batches into replay but never update.
    #[arg(long, hide = true)]
    pub ingest_only: bool,
}

fn has_checkpoint(run_dir: &Path) -> bool {
    run_dir
        .join("checkpoints")
        .join(iob_runtime::run_end::LATEST)
        .is_file()
}

/// A requeued job must continue the run it started, not a different one under its name.
fn same_config(config: &RunConfig, path: &Path, run_dir: &Path) -> Result<()> {
    if let Some(difference) = iob_runtime::experiment::config_difference(run_dir, config)? {
        anyhow::bail!(
            "--or-resume: {} holds a run of another configuration than {} ({difference}); \
             give --out a new folder, or resume it with --resume {}",
            run_dir.display(),
            path.display(),
            run_dir.display()
        );
    }
    Ok(())
}

pub fn run(args: LearnerArgs) -> Result<()> {
    let options = LearnerOptions {
        out: args.out.clone(),
        listen: args.listen.clone(),
        progress: args.progress,
        ingest_only: args.ingest_only,
        token: args.token.clone(),
    };
    let summary = match (&args.config, &args.resume) {
        (_, Some(dir)) => resume_learner(dir, &options)
            .with_context(|| format!("resuming the learner from {} failed", dir.display()))?,
        (Some(path), None) => {
            let config = RunConfig::load(path)?;
            match args.out.as_deref().filter(|_| args.or_resume) {
                Some(dir) if has_checkpoint(dir) => {
                    same_config(&config, path, dir)?;
                    tracing::info!(run_dir = %dir.display(), "a checkpoint is there: resuming (--or-resume)");
                    resume_learner(dir, &options).with_context(|| {
                        format!("resuming the learner from {} failed", dir.display())
                    })?
                }
                _ => run_learner(&config, &options)
                    .with_context(|| format!("the learner for {} failed", path.display()))?,
            }
        }
        (None, None) => unreachable!("clap requires --config or --resume"),
    };
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        let r = &summary.run;
        let fmt = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.2}"));
        println!(
            "learner: {} on {} for {} env steps ({} updates, {:.2} per step, {:.0} steps/s){}; final success rate {}, best {}",
            r.algorithm,
            r.task,
            r.env_steps,
            r.updates,
            summary.updates_per_env_step,
            r.env_steps_per_sec,
            if r.interrupted { ", interrupted" } else { "" },
            fmt(r.final_success_rate),
            fmt(r.best_success_rate),
        );
        println!("run folder: {}", r.run_dir.display());
    }
    Ok(())
}
