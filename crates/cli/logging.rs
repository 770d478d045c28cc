//! Logging through `tracing`: human-readable by default, JSON lines with `--log-json`;
//! the filter comes from `--log` or `RUST_LOG` (default `info`).

use tracing_subscriber::EnvFilter;

#[derive(clap::Args, Debug)]
pub struct LogArgs {
    /// Log filter, e.g. `info`, `iob_runtime=debug` (overrides RUST_LOG).
    #[arg(long = "log", global = true, value_name = "FILTER")]
    pub filter: Option<String>,
    /// Emit logs as JSON lines instead of human-readable text.
    #[arg(long = "log-json", global = true)]
    pub json: bool,
}

pub fn init(args: &LogArgs) {
    let filter = match &args.filter {
        Some(f) => EnvFilter::new(f),
        None => EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")),
    };
    // Logs go to stderr so that stdout stays machine-readable (JSON results, replay lines).
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    if args.json {
        builder.json().init();
    } else {
        builder.init();
    }
}
