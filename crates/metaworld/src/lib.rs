//! Meta-World v3 on MuJoCo, in Rust: a port of the Python `metaworld==3.1.1` Sawyer
//! environments on `mujoco-rs`, step for step (the same state-changing MuJoCo calls in the
//! same order, the same float64 arithmetic), so that observations and rewards agree with
//! Python (stepped with float64 actions) to rounding, ~1e-16. Calls whose outputs nothing
//! reads are deferred or left out; [`SawyerXyzEnv::step_info`] says which and why. The parity
//! harness `tests/parity/parity.py` checks all this against the Python package.
//!
//! * [`SawyerXyzEnv`] is Python's `SawyerXYZEnv` (mocap XYZ control, gripper, frame skip 5,
//!   39-d observation with the goal observable, truncation at 500 steps) and implements
//!   [`iob_env::Environment`]. Resets draw object/goal positions from the task's random reset
//!   space with a seeded RNG, or take an explicit `rand_vec`
//!   ([`SawyerXyzEnv::reset_with_rand_vec`]), so any episode can be replayed.
//! * [`Task`] is what each Python `envs/sawyer_*_v3.py` subclass overrides; [`SawyerBase`] is
//!   the base class's state and helpers that tasks call (`reset_hand`, `set_obj_xyz`,
//!   `tcp_center`, `touching_object`, `gripper_caging_reward`, ...).
//! * [`reward_utils`] ports `metaworld/utils/reward_utils.py`; [`tasks`] holds the tasks and
//!   their registry ([`make`], [`task_names`]); [`cli`] implements `iob env ...`;
//!   [`policies`] holds the scripted policies; [`spaces`] the observation and action lengths
//!   ([`OBS_DIM`], [`ACTION_DIM`]) that the environment and the policies share.
//!
//! Assets are read from the installed Python package: `$IOB_METAWORLD_DIR/assets/...`
//! (the variable at run time, else its value at build time; `make setup` sets it).
//!
//! # Adding a task
//!
//! 1. Create `src/tasks/<task>.rs` modelled on `src/tasks/push.rs`, following the Python
//!    file `metaworld/envs/sawyer_<task>_v3.py`:
//!    * `pub const SPEC: TaskSpec` with the constants of its `__init__` (`name`, `xml`,
//!      `hand_low/high`, `hand_init_pos`, `random_reset_low/high` = obj + goal bounds,
//!      `goal_low/high`, `num_objects`; the rest `..TaskSpec::BASE`);
//!    * a struct holding the body/geom/site/joint ids it needs, with a
//!      `pub fn build(names: &ModelNames) -> Result<Box<dyn Task>, MetaWorldError>` that
//!      resolves them by name once;
//!    * `impl Task`: `reset_model` (Python's `reset_model` without the final `_get_obs()`;
//!      use `base.state_rand_vec()?` for `_get_state_rand_vec()`, including in the
//!      placement `while` loop), `get_pos_objects`, `get_quat_objects` and
//!      `evaluate_state` (the v2 `compute_reward` plus the info dict).
//! 2. Add `pub mod <task>;` and one line to [`tasks::REGISTRY`] in `src/tasks/mod.rs`.
//! 3. Run `tests/parity/parity.py --tasks <name>-v3` and fix until it passes.
//!
//! After a step only `mj_kinematics` has run (positions and orientations are current); call
//! [`SawyerBase::forward`] before reading anything later in MuJoCo's pipeline (contacts,
//! constraint forces, velocities of bodies). [`SawyerBase::touching_object`] does this itself.

pub mod cli;
pub mod error;
pub mod policies;
pub mod reward_utils;
pub mod rotation;
pub mod sawyer_xyz_env;
pub mod spaces;
pub mod tasks;

pub use error::MetaWorldError;
pub use sawyer_xyz_env::{
    CagingDensity, CagingParams, FRAME_SKIP, Info, MAX_PATH_LENGTH, ModelNames, SawyerBase,
    SawyerXyzEnv, StepInfo, Task, TaskSpec,
};
pub use spaces::{ACTION_DIM, OBS_DIM};
pub use tasks::{make, task_names};
