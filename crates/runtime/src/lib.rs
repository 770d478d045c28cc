//! The roles that run an agent: the single-process trainer (`iob train`), and the learner,
//! actors and launcher of a distributed run. Each role is built from the same pieces
//! (`iob-agent` for the mathematics, `iob-transport` for the channels), so one process or
//! many learn the same way.
//!
//! * [`trainer`]: environments and agent in one process (the reference).
//! * [`learner`]: replay, updates, the [`rate_limiter`], the weights broadcaster,
//!   evaluation, checkpoints and the status service.
//! * [`actor`]: environments, Behavior-π and the adder that ships batches.
//! * [`wiring`]: what the learner and its actors agree on (data path, iceoryx2 services).
//! * [`continual`]: task sequences learned in one network (`iob continual run`).
//! * [`experiment`]: grids of methods × targets × seeds, each run a resumable `iob train`.
//! * [`launch`]: one learner and N actors on this machine, supervised.
//! * [`status`]: the learner's status as a table, JSON or a progress line.
//! * [`evaluator`]: the evaluator role, on its own thread or inline.
//! * [`metrics`]: what the trainer and the learner share (CSV rows, evaluation, seeds).
//! * [`run_end`]: evaluations, checkpoints and the end of a run (final evaluation,
//!   checkpoint, exported actor, summary), the same for the trainer and the learner.
//! * [`run_dir`]: a run's folder, its CSV metrics and their [`tensorboard`] mirror.
//! * [`sources_zoo`]: source policies made for transfer (`iob sources`).
//! * [`guidance_probe`]: which policy eq. 6 picks where each candidate acts
//!   (`iob sources probe`).
//! * [`pipeline_bench`]: what shipping transitions costs the actors (`iob bench transport`).

pub mod actor;
pub mod continual;
pub mod envs;
pub mod evaluator;
pub mod experiment;
pub mod guidance_probe;
pub mod launch;
pub mod learner;
pub mod metrics;
pub mod pipeline_bench;
pub mod rate_limiter;
pub mod run_dir;
pub mod run_end;
pub mod sources_zoo;
pub mod status;
pub mod tensorboard;
pub mod trainer;
pub mod wiring;

pub use actor::{ActorOptions, ActorReport, run_actor};
pub use continual::{
    ContinualOptions, ContinualReport, ContinualSuite, SuiteProgress, run_continual, suite_progress,
};
pub use envs::{POINT_TASK, make_env, make_run_env, make_sources, scripted_policy};
pub use experiment::{
    ExperimentOptions, ExperimentReport, GridFilter, Suite, run_experiment, status_table,
};
pub use launch::{LaunchOptions, LaunchReport, launch};
pub use learner::{LearnerOptions, LearnerSummary, resume_learner, run_learner};
pub use rate_limiter::RateLimiter;
pub use run_dir::{CsvLog, RunDir};
pub use trainer::{TrainOptions, TrainSummary, resume, train};
