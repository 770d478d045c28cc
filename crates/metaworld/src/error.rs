//! Errors of the Meta-World port; each names what went wrong and what to do about it.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum MetaWorldError {
    #[error("unknown Meta-World task `{name}`; valid tasks: {valid}")]
    UnknownTask { name: String, valid: String },

    #[error(
        "the Meta-World assets are not configured (IOB_METAWORLD_DIR is unset at build and run time); \
         run `make setup`"
    )]
    NoAssetDir,

    #[error("Meta-World asset {} not found; run `make setup` (or point IOB_METAWORLD_DIR at the metaworld package)", path.display())]
    MissingAsset { path: PathBuf },

    #[error("MuJoCo could not load {}: {message}", path.display())]
    ModelLoad { path: PathBuf, message: String },

    #[error("{xml} has no {kind} named `{name}`")]
    MissingElement {
        xml: &'static str,
        kind: &'static str,
        name: String,
    },

    #[error("{task} takes a rand_vec of {expected} values, got {got}")]
    RandVecLength {
        task: &'static str,
        expected: usize,
        got: usize,
    },

    #[error("rand_vec value {index} is {value}, which is not finite")]
    NonFiniteRandVec { index: usize, value: f64 },

    #[error(
        "{task}'s reset_model rejects rand_vec {rand_vec:?} (it fails the task's placement check, \
         e.g. object and goal too close); Python's reset_model would loop forever on it"
    )]
    RandVecRejected {
        task: &'static str,
        rand_vec: Vec<f64>,
    },
}

impl From<MetaWorldError> for iob_env::EnvError {
    fn from(err: MetaWorldError) -> Self {
        iob_env::EnvError::Other(err.to_string())
    }
}
