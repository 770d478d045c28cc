//! Experiment grids (`iob experiment`): a suite file names a base run config, methods
//! (config overrides), targets and seeds. Each (seed, target, method) is one `iob train`
//! child process in its own folder, `<out_dir>/<target>/<method>/seed-<seed>`, which is
//! started, resumed or skipped according to what that folder already holds, so a grid can
//! be stopped and run again until it is complete.

mod plan;
mod record;
mod runner;
mod status;
mod suite;
mod train_child;

pub(crate) use plan::RUNNING_FILE;
pub use plan::{GridFilter, PlannedRun, RunState, config_difference, run_state};
pub use record::{
    Checkout, EXPERIMENT_FILE, ExperimentRecord, Provenance, RunRecord, resumed_record, rfc3339_utc,
};
pub(crate) use runner::claim;
pub use runner::{ExperimentOptions, ExperimentReport, run_experiment};
pub(crate) use status::aligned_table;
pub use status::status_table;
pub use suite::{Method, Suite, deep_merge, read_base_config, run_name};
pub(crate) use train_child::{set_aside, spawn_train, train_command, train_log};
