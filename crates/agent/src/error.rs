//! Errors of the learning core; each one says what is wrong and what the user can do.

use std::path::PathBuf;

/// Everything the agent can refuse or fail at.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    #[error("cannot {action} {path}: {source}")]
    Io {
        action: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is not a valid {kind} file: {message}")]
    Corrupt {
        path: PathBuf,
        kind: &'static str,
        message: String,
    },
    #[error("{path} does not match this agent: {what}")]
    Mismatch { path: PathBuf, what: String },
    #[error("weights blob refused: {0}")]
    Weights(String),
    #[error("source policy `{name}`: {message}")]
    Source { name: String, message: String },
    #[error("device `{spec}`: {message}")]
    Device { spec: String, message: String },
    #[error("environment: {0}")]
    Env(#[from] iob_env::EnvError),
    #[error("invalid agent setup: {0}")]
    Invalid(String),
}

pub type Result<T, E = AgentError> = std::result::Result<T, E>;
