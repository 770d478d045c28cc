//! The lengths of Meta-World's observation and action vectors: the contract between the
//! environment ([`crate::sawyer_xyz_env`]) and the scripted policies ([`crate::policies`]),
//! kept here so that neither has to import the other.

/// Length of the observation: hand (3), gripper opening (1), padded objects (14), the
/// previous frame's 18 values, goal (3).
pub const OBS_DIM: usize = 39;
/// Length of an action: xyz hand displacement in [-1, 1], then grab effort.
pub const ACTION_DIM: usize = 4;
