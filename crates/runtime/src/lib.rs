//! The roles that run an agent: the single-process trainer (`iob train`), and the learner,
//! actors and launcher of a distributed run. Each role is built from the same pieces
//! (`iob-agent` for the mathematics, `iob-transport` for the channels), so one process or
//! many learn the same way.

pub mod envs;
pub mod run_dir;
pub mod trainer;

pub use envs::{POINT_TASK, make_env, make_sources, scripted_policy};
pub use run_dir::{CsvLog, RunDir};
pub use trainer::{TrainOptions, TrainSummary, resume, train};
