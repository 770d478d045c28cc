//! The registry of ported tasks: one line per task, pointing at its [`TaskSpec`] and
//! constructor. See the crate documentation for how to add one.

use crate::error::MetaWorldError;
use crate::sawyer_xyz_env::{SawyerXyzEnv, TaskBuilder, TaskSpec};

pub mod coffee_button;
pub mod drawer_close;
pub mod hammer;
pub mod peg_insert_side;
pub mod pick_place;
pub mod pick_place_wall;
#[cfg(test)]
mod pinned;
pub mod push;
pub mod push_back;
pub mod push_wall;
pub mod reach;
#[cfg(test)]
mod sawyer_xyz_env_tests;
pub mod shelf_place;

/// A registered task: its constants and how to build it from its model.
pub struct TaskEntry {
    pub spec: &'static TaskSpec,
    pub build: TaskBuilder,
}

/// Every ported task, in Meta-World's naming.
pub const REGISTRY: &[TaskEntry] = &[
    TaskEntry {
        spec: &reach::SPEC,
        build: reach::SawyerReachEnvV3::build,
    },
    TaskEntry {
        spec: &push::SPEC,
        build: push::SawyerPushEnvV3::build,
    },
    TaskEntry {
        spec: &pick_place::SPEC,
        build: pick_place::SawyerPickPlaceEnvV3::build,
    },
    TaskEntry {
        spec: &push_wall::SPEC,
        build: push_wall::SawyerPushWallEnvV3::build,
    },
    TaskEntry {
        spec: &pick_place_wall::SPEC,
        build: pick_place_wall::SawyerPickPlaceWallEnvV3::build,
    },
    TaskEntry {
        spec: &push_back::SPEC,
        build: push_back::SawyerPushBackEnvV3::build,
    },
    TaskEntry {
        spec: &drawer_close::SPEC,
        build: drawer_close::SawyerDrawerCloseEnvV3::build,
    },
    TaskEntry {
        spec: &hammer::SPEC,
        build: hammer::SawyerHammerEnvV3::build,
    },
    TaskEntry {
        spec: &peg_insert_side::SPEC,
        build: peg_insert_side::SawyerPegInsertionSideEnvV3::build,
    },
    TaskEntry {
        spec: &shelf_place::SPEC,
        build: shelf_place::SawyerShelfPlaceEnvV3::build,
    },
    TaskEntry {
        spec: &coffee_button::SPEC,
        build: coffee_button::SawyerCoffeeButtonEnvV3::build,
    },
];

/// The names of all ported tasks, in registry order.
pub fn task_names() -> impl Iterator<Item = &'static str> {
    REGISTRY.iter().map(|entry| entry.spec.name)
}

/// The registry entry for `name`, or an error listing the valid names.
pub fn lookup(name: &str) -> Result<&'static TaskEntry, MetaWorldError> {
    REGISTRY
        .iter()
        .find(|entry| entry.spec.name == name)
        .ok_or_else(|| MetaWorldError::UnknownTask {
            name: name.to_owned(),
            valid: task_names().collect::<Vec<_>>().join(", "),
        })
}

/// Builds the environment for task `name` (e.g. `"push-v3"`).
pub fn make(name: &str) -> Result<SawyerXyzEnv, MetaWorldError> {
    let entry = lookup(name)?;
    SawyerXyzEnv::with_task(entry.spec, entry.build)
}

#[cfg(test)]
mod tests {
    use super::*;
    use iob_env::Environment;

    #[test]
    fn unknown_task_lists_the_valid_ones() {
        let err = make("push-v2").err().expect("push-v2 is not registered");
        let message = err.to_string();
        assert!(message.contains("push-v2"), "{message}");
        for name in task_names() {
            assert!(message.contains(name), "{message} should list {name}");
        }
    }

    #[test]
    fn every_registered_task_builds_resets_and_steps() {
        for name in task_names() {
            let mut env = make(name).unwrap();
            assert_eq!(env.name(), name);
            assert_eq!(
                env.spec().random_reset_low.len(),
                env.spec().random_reset_high.len()
            );
            let obs = env.reset().unwrap();
            assert_eq!(obs.len(), env.obs_dim());
            let step = env.step(&[0.1, -0.1, 0.1, 0.5]).unwrap();
            assert!(
                step.obs.iter().all(|v| v.is_finite()),
                "{name}: {:?}",
                step.obs
            );
        }
    }

    #[test]
    fn names_are_unique() {
        let mut names: Vec<_> = task_names().collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), REGISTRY.len());
    }
}
