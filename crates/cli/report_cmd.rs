//! `iob report`: forward transfer, tables and plots of a folder of runs (see `iob-report`).

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result};

#[derive(clap::Args)]
pub struct ReportArgs {
    /// Folder searched recursively for run folders (those holding a config.toml)
    dir: PathBuf,
    /// Where report.md, report.json and the figures go [default: DIR/report]
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the numbers as one JSON object on stdout and write no files
    #[arg(long)]
    json: bool,
    /// Method that forward transfer is measured against
    #[arg(long, default_value = "sac")]
    reference: String,
    /// Read the reference method's runs from this folder instead of DIR (e.g. a variant's
    /// grid compared with the SAC runs of results/cpu-mini); for a continual folder, the
    /// single-task SAC runs of each task's budget [default: DIR/reference]
    #[arg(long, value_name = "DIR")]
    reference_dir: Option<PathBuf>,
    /// Only the runs of this seed (repeatable), e.g. the seeds every compared arm has
    #[arg(long = "seed", value_name = "N")]
    seeds: Vec<u64>,
    /// Only the runs of this method (repeatable); the reference method's are always read
    #[arg(long = "method", value_name = "M")]
    methods: Vec<String>,
    /// Also give every method's FT minus this method's, per task and on average, with a
    /// bootstrap interval of the difference (e.g. `--versus cup`); for a continual folder,
    /// success, forgetting and FT minus this method's (e.g. `--versus packnet`)
    #[arg(long, value_name = "M")]
    versus: Option<String>,
}

pub fn run(args: ReportArgs) -> Result<()> {
    let out = args.out.unwrap_or_else(|| args.dir.join("report"));
    let selection = iob_report::Selection {
        seeds: args.seeds,
        methods: args.methods,
    };
    if iob_report::is_continual(&args.dir) {
        anyhow::ensure!(
            selection.seeds.is_empty() && selection.methods.is_empty(),
            "--seed and --method are for a grid; {} is a continual results folder, whose \
             report reads every chain",
            args.dir.display()
        );
        // A continual results folder: success, forgetting and FT per method (Table 3), and
        // the average success through the sequence (Figure 9).
        let mut report = iob_report::analyse_continual(&args.dir, args.reference_dir.as_deref())?;
        if let Some(baseline) = &args.versus {
            report.compare_with(baseline)?;
        }
        for warning in report.warnings() {
            eprintln!("warning: {warning}");
        }
        let mut stdout = std::io::stdout().lock();
        if args.json {
            let json = serde_json::to_string_pretty(&report.to_json())?;
            writeln!(stdout, "{json}").context("cannot write to stdout")?;
        } else {
            let markdown = report.write(&out)?;
            write!(stdout, "{markdown}").context("cannot write to stdout")?;
            eprintln!("report written to {}", out.display());
        }
        return Ok(());
    }
    let mut report = iob_report::analyse(
        &args.dir,
        &args.reference,
        Some(&out),
        args.reference_dir.as_deref(),
        &selection,
    )?;
    if let Some(baseline) = &args.versus {
        report.compare_with(baseline)?;
    }
    for warning in report.warnings() {
        eprintln!("warning: {warning}");
    }
    let mut stdout = std::io::stdout().lock();
    if args.json {
        let json = serde_json::to_string_pretty(&report.to_json())?;
        writeln!(stdout, "{json}").context("cannot write to stdout")?;
    } else {
        let markdown = report.write(&out)?;
        write!(stdout, "{markdown}").context("cannot write to stdout")?;
        eprintln!("report written to {}", out.display());
    }
    Ok(())
}
