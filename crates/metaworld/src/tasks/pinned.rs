//! Test support: one scripted episode pinned to values printed by the Python reference, so a
//! task's unit test checks its reset, reward and info fields without running Python.

use crate::policies::policy_for;
use crate::tasks::make;

/// Parity runs show ~1e-15; anything near this bound is a real difference.
const TOL: f64 = 1e-12;

fn assert_close(got: &[f64], expected: &[f64], what: &str) {
    assert_eq!(got.len(), expected.len(), "{what}: length");
    for (i, (g, e)) in got.iter().zip(expected).enumerate() {
        assert!((g - e).abs() <= TOL, "{what}[{i}]: {g} vs Python {e}");
    }
}

/// Resets `task` with `rand_vec`, checks the reset observation, then steps the scripted
/// policy's raw actions until `first_success`, checking reward and info (success,
/// near_object, grasp_success, grasp_reward, in_place_reward, obj_to_target,
/// unscaled_reward) after each pinned step and that success first comes at `first_success`.
pub(crate) fn check_scripted_episode(
    task: &str,
    rand_vec: &[f64],
    reset_obs: &[f64],
    steps: &[(usize, f64, [f64; 7])],
    first_success: usize,
) {
    let mut env = make(task).unwrap();
    assert_close(
        env.reset_with_rand_vec(rand_vec).unwrap(),
        reset_obs,
        "reset obs",
    );
    let policy = policy_for(task).unwrap();
    let mut seen_success = None;
    let mut checked = 0;
    for t in 1..=first_success {
        let action = policy.raw_action(env.obs());
        let step = env.step_info(&action).unwrap();
        if step.info.success > 0.0 && seen_success.is_none() {
            seen_success = Some(t);
        }
        if let Some((_, reward, info)) = steps.iter().find(|(at, _, _)| *at == t) {
            let i = step.info;
            let got = [
                i.success,
                i.near_object,
                i.grasp_success,
                i.grasp_reward,
                i.in_place_reward,
                i.obj_to_target,
                i.unscaled_reward,
            ];
            assert_close(
                &[step.reward],
                &[*reward],
                &format!("{task}: reward at step {t}"),
            );
            assert_close(&got, info, &format!("{task}: info at step {t}"));
            checked += 1;
        }
    }
    assert_eq!(
        checked,
        steps.len(),
        "{task}: not every pinned step was reached"
    );
    assert_eq!(seen_success, Some(first_success), "{task}: first success");
}
