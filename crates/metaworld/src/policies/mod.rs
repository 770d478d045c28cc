//! Meta-World's scripted policies, ported exactly from `metaworld==3.1.1`
//! (`metaworld/policies/sawyer_*_v3_policy.py`).
//!
//! Each policy is a hand-written state machine over the 39-d observation (hand position,
//! gripper opening, object pose, previous frame, goal) that solves its task most of the
//! time. They serve two purposes here:
//!
//! * **Oracles in tests**: an environment port can be checked by running the scripted
//!   policy and expecting success, and the policies themselves are checked against Python's
//!   `get_action` (`tests/scripted_policies.rs`).
//! * **Source policies for transfer** (IOB, `shared/paper/IOB.tex`): a deterministic
//!   action is not a distribution, so the agent's `ScriptedSource` (crate `iob-agent`)
//!   wraps a policy as a pre-tanh diagonal Gaussian `N(atanh(clip(a, ±c)), σ²)` that it can
//!   sample from and score.
//!
//! The code mirrors the Python structure (`_parse_obs`, `_desired_pos`, `_grab_effort`,
//! `move`) and its float64 operation order, so that a reader can check it line by line and
//! the results agree bit for bit, including the final rounding of the action to float32.

mod coffee_button;
mod drawer_close;
mod hammer;
mod peg_insert_side;
mod pick_place;
mod pick_place_wall;
mod push;
mod push_back;
mod push_wall;
mod reach;
mod shelf_place;

use crate::spaces::{ACTION_DIM, OBS_DIM};

/// A Meta-World scripted policy: a pure function of the observation.
pub trait ScriptedPolicy: Send + Sync {
    /// The Meta-World task this policy solves, e.g. `"push-v3"`.
    fn task(&self) -> &'static str;

    /// Exactly Python's `get_action(obs)`: unclipped (gains can push components far past
    /// ±1) and rounded to float32 like `Action.array`, then widened back to f64.
    ///
    /// # Panics
    /// If `obs.len() != OBS_DIM` (Python's `assert_fully_parsed`).
    fn raw_action(&self, obs: &[f64]) -> [f64; ACTION_DIM];

    /// The action the environment executes: [`raw_action`](Self::raw_action) clipped to
    /// [-1, 1], as `SawyerXYZEnv.step` does with `np.clip(action, -1, 1)`.
    ///
    /// # Panics
    /// If `obs.len() != OBS_DIM`.
    fn act(&self, obs: &[f64]) -> [f64; ACTION_DIM] {
        self.raw_action(obs).map(|a| a.clamp(-1.0, 1.0))
    }
}

/// Tasks that have a scripted policy here, in Meta-World's naming.
pub fn tasks_with_policies() -> &'static [&'static str] {
    &TASKS
}

const TASKS: [&str; 11] = [
    "reach-v3",
    "push-v3",
    "pick-place-v3",
    "hammer-v3",
    "peg-insert-side-v3",
    "push-wall-v3",
    "pick-place-wall-v3",
    "push-back-v3",
    "shelf-place-v3",
    "drawer-close-v3",
    "coffee-button-v3",
];

/// The scripted policy for a Meta-World task (e.g. `"push-v3"`).
pub fn policy_for(task: &str) -> Result<Box<dyn ScriptedPolicy>, UnknownPolicy> {
    let policy: Box<dyn ScriptedPolicy> = match task {
        "reach-v3" => Box::new(reach::SawyerReachV3Policy),
        "push-v3" => Box::new(push::SawyerPushV3Policy),
        "pick-place-v3" => Box::new(pick_place::SawyerPickPlaceV3Policy),
        "hammer-v3" => Box::new(hammer::SawyerHammerV3Policy),
        "peg-insert-side-v3" => Box::new(peg_insert_side::SawyerPegInsertionSideV3Policy),
        "push-wall-v3" => Box::new(push_wall::SawyerPushWallV3Policy),
        "pick-place-wall-v3" => Box::new(pick_place_wall::SawyerPickPlaceWallV3Policy),
        "push-back-v3" => Box::new(push_back::SawyerPushBackV3Policy),
        "shelf-place-v3" => Box::new(shelf_place::SawyerShelfPlaceV3Policy),
        "drawer-close-v3" => Box::new(drawer_close::SawyerDrawerCloseV3Policy),
        "coffee-button-v3" => Box::new(coffee_button::SawyerCoffeeButtonV3Policy),
        _ => {
            return Err(UnknownPolicy {
                task: task.to_owned(),
            });
        }
    };
    debug_assert_eq!(policy.task(), task);
    Ok(policy)
}

/// No scripted policy exists for the requested task.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("no scripted policy for task `{task}`; tasks with one: {}", TASKS.join(", "))]
pub struct UnknownPolicy {
    /// The task that was asked for.
    pub task: String,
}

/// Default clip `c` of a scripted source `N(atanh(clip(a, ±c)), σ²)`: atanh(0.9) ≈ 1.47,
/// so a saturated scripted action becomes a mean that tanh maps back to ±0.9. The clip
/// exists because scripted actions saturate at ±1 and atanh(±1) is infinite.
///
/// Why not closer to 1: the guidance score of eq. 6 subtracts α log π(a|s), and the tanh
/// Jacobian makes log π of a sample around a saturated mean large. With σ = 0.5 the mean
/// per-dimension log π of such samples is 3.9 at c = 0.995 but 1.0 at c = 0.9. On
/// push-back-v3 (reach/push/pick-place sources, α ≈ 0.5 at 4.5k steps) push and pick-place
/// won the guidance on 0.0% of states at c = 0.995 and on 3.7% and 1.7% at c = 0.9.
pub const DEFAULT_ATANH_CLIP: f64 = 0.9;

// ---- Shared pieces of `metaworld/policies/policy.py` and `action.py`, and the numpy
// ---- operations the policies use, in numpy's float64 operation order.

/// Python's `assert_fully_parsed`: every policy parses the full 39-d observation.
fn assert_fully_parsed(obs: &[f64]) {
    assert_eq!(
        obs.len(),
        OBS_DIM,
        "Meta-World observations have {OBS_DIM} values, got {}",
        obs.len()
    );
}

/// Python's `move(from_xyz, to_xyz, p)`: `p * (to_xyz - from_xyz)`, unclipped.
fn r#move(from_xyz: [f64; 3], to_xyz: [f64; 3], p: f64) -> [f64; 3] {
    let error = sub(to_xyz, from_xyz);
    error.map(|e| p * e)
}

/// Python's `Action({"delta_pos": np.arange(3), "grab_effort": 3}).array`: a float32
/// array, so each component is rounded to f32 (then widened back, exactly).
fn action(delta_pos: [f64; 3], grab_effort: f64) -> [f64; ACTION_DIM] {
    let [x, y, z] = delta_pos;
    [x, y, z, grab_effort].map(|v| f64::from(v as f32))
}

/// `obs[i..i + 3]`.
fn xyz(obs: &[f64], i: usize) -> [f64; 3] {
    [obs[i], obs[i + 1], obs[i + 2]]
}

/// `a + b` for 3-vectors.
fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// `a - b` for 3-vectors.
fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// `v[:2]`.
fn xy(v: [f64; 3]) -> [f64; 2] {
    [v[0], v[1]]
}

/// `v[[0, 2]]`.
fn xz(v: [f64; 3]) -> [f64; 2] {
    [v[0], v[2]]
}

/// `v[1:]`.
fn yz(v: [f64; 3]) -> [f64; 2] {
    [v[1], v[2]]
}

/// `np.linalg.norm(a - b)`: `sqrt(dot(d, d))`, summed left to right.
fn norm_diff<const N: usize>(a: [f64; N], b: [f64; N]) -> f64 {
    let mut sqnorm = 0.0;
    for i in 0..N {
        let d = a[i] - b[i];
        sqnorm += d * d;
    }
    sqnorm.sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An observation with the hand, object and goal at the given places; the rest zero.
    fn observation(hand: [f64; 3], gripper: f64, object: [f64; 3], goal: [f64; 3]) -> Vec<f64> {
        let mut obs = vec![0.0; OBS_DIM];
        obs[0..3].copy_from_slice(&hand);
        obs[3] = gripper;
        obs[4..7].copy_from_slice(&object);
        obs[36..39].copy_from_slice(&goal);
        obs
    }

    #[test]
    fn reach_moves_toward_the_goal_with_gain_5() {
        let policy = policy_for("reach-v3").unwrap();
        let obs = observation([0.0, 0.6, 0.2], 1.0, [0.1, 0.7, 0.02], [0.1, 0.62, 0.15]);
        let raw = policy.raw_action(&obs);
        let expected = [5.0 * 0.1, 5.0 * (0.62 - 0.6), 5.0 * (0.15 - 0.2), 0.0];
        for (r, e) in raw.iter().zip(expected) {
            assert!((r - e).abs() < 1e-6, "{raw:?} vs {expected:?}");
        }
        // Far from the goal the gain saturates: raw exceeds 1, the executed action does not.
        let far = observation([-0.3, 0.4, 0.1], 1.0, [0.0; 3], [0.3, 0.9, 0.3]);
        assert!(policy.raw_action(&far)[0] > 1.0);
        assert_eq!(policy.act(&far), [1.0, 1.0, 1.0, 0.0]);
    }

    #[test]
    fn push_hovers_above_the_puck_then_descends_then_grips_toward_the_goal() {
        let policy = policy_for("push-v3").unwrap();
        let puck = [0.0, 0.6, 0.02];
        let goal = [0.1, 0.8, 0.02];
        // Far in XY: aim 0.2 above the puck (offset 5 mm in x), no grip.
        let a = policy.raw_action(&observation([0.2, 0.6, 0.22], 1.0, puck, goal));
        assert!(a[0] < 0.0 && a[2].abs() < 1e-6 && a[3] == 0.0, "{a:?}");
        // Above the puck but high: descend; within 0.10 of it the grip closes.
        let a = policy.raw_action(&observation([-0.005, 0.6, 0.1], 1.0, puck, goal));
        assert!(a[2] < 0.0 && (a[3] - 0.6).abs() < 1e-6, "{a:?}");
        // At the puck: head for the goal.
        let a = policy.raw_action(&observation([-0.005, 0.6, 0.03], 1.0, puck, goal));
        assert!(a[0] > 0.0 && a[1] > 0.0, "{a:?}");
    }

    #[test]
    fn actions_are_float32_values() {
        let policy = policy_for("push-v3").unwrap();
        let obs = observation(
            [0.0123, 0.6789, 0.2345],
            1.0,
            [0.1, 0.7, 0.02],
            [0.1, 0.8, 0.02],
        );
        for a in policy.raw_action(&obs) {
            assert_eq!(f64::from(a as f32), a);
        }
    }

    #[test]
    fn every_listed_task_has_a_policy_and_unknown_tasks_list_them() {
        for task in tasks_with_policies() {
            assert_eq!(policy_for(task).unwrap().task(), *task);
        }
        let err = policy_for("door-open-v3").err().unwrap().to_string();
        assert!(
            err.contains("door-open-v3") && err.contains("pick-place-wall-v3"),
            "{err}"
        );
    }

    #[test]
    #[should_panic(expected = "39 values")]
    fn short_observations_are_rejected() {
        policy_for("reach-v3").unwrap().act(&[0.0; 18]);
    }
}
