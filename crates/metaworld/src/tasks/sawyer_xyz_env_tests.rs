//! Tests of [`SawyerXyzEnv`](crate::SawyerXyzEnv) itself (reset and first step pinned to
//! Python, the gripper caging reward, deferred `mj_forward`, action and `rand_vec` errors,
//! truncation, seeded resets). They need concrete tasks and the scripted policies, so they
//! sit here, above the environment, rather than in `sawyer_xyz_env`.

use iob_env::{EnvError, Environment};

use super::make;
use crate::error::MetaWorldError;
use crate::policies::policy_for;
use crate::sawyer_xyz_env::{CagingDensity, CagingParams, Info, MAX_PATH_LENGTH, norm2};
use crate::spaces::OBS_DIM;

/// Expected values below come from the Python reference (metaworld 3.1.1 on MuJoCo 3.17
/// with the `reset_mocap_welds` patch of tests/parity/parity.py), printed by:
///   env = ALL_V3_ENVIRONMENTS[TASK](); env._partially_observable = False
///   del env.sawyer_observation_space; env._set_task_called = True
///   env._freeze_rand_vec = True; env._last_rand_vec = np.array(RAND_VEC)
///   print(list(env.reset()[0])); o, r, _, _, info = env.step(np.array([0.3, -0.4, -0.8, 0.6]))
///   print(r, list(o[:7]), info)
const PUSH_RAND_VEC: [f64; 6] = [0.05, 0.65, 0.02, -0.05, 0.85, 0.015];
const PY_PUSH_RESET_OBS: [f64; OBS_DIM] = [
    0.0047398237114848725,
    0.6013941554408069,
    0.1951077138533845,
    1.0,
    0.05,
    0.65,
    0.019967640699755554,
    7.078246543736648e-05,
    -5.1049721764891105e-05,
    1.1606259236942807e-08,
    0.9999999961918842,
    0.0,
    0.0,
    0.0,
    0.0,
    0.0,
    0.0,
    0.0,
    0.0047398237114848725,
    0.6013941554408069,
    0.1951077138533845,
    1.0,
    0.05,
    0.65,
    0.019967640699755554,
    7.078246543736648e-05,
    -5.1049721764891105e-05,
    1.1606259236942807e-08,
    0.9999999961918842,
    0.0,
    0.0,
    0.0,
    0.0,
    0.0,
    0.0,
    0.0,
    -0.05,
    0.85,
    0.019967640699755554,
];
const PY_PUSH_STEP_REWARD: f64 = 0.05138330533133543;
const PY_PUSH_STEP_OBS7: [f64; 7] = [
    0.004923848085823479,
    0.6003288417521037,
    0.19408607083169216,
    0.9991862138281302,
    0.05000060524915755,
    0.650000478485936,
    0.01996770570191807,
];
const PY_PUSH_STEP_INFO: Info = Info {
    success: 0.0,
    near_object: 0.0,
    grasp_success: 0.0,
    grasp_reward: 0.025691652665667714,
    in_place_reward: 0.15564038070729294,
    obj_to_target: 0.2236066404560844,
    unscaled_reward: 0.05138330533133543,
};
const PICK_PLACE_RAND_VEC: [f64; 6] = [-0.03, 0.62, 0.02, 0.04, 0.88, 0.25];
const PY_PICK_PLACE_STEP_REWARD: f64 = 0.022539050939684932;
const PY_PICK_PLACE_STEP_INFO: Info = Info {
    success: 0.0,
    near_object: 0.0,
    grasp_success: 0.0,
    grasp_reward: 0.02650449624521282,
    in_place_reward: 0.13092444712366036,
    obj_to_target: 0.35412064711053814,
    unscaled_reward: 0.022539050939684932,
};
const TEST_ACTION: [f64; 4] = [0.3, -0.4, -0.8, 0.6];
/// Parity runs show ~2e-16; anything near this bound is a real difference.
const TOL: f64 = 1e-12;

fn assert_close(got: &[f64], expected: &[f64], what: &str) {
    assert_eq!(got.len(), expected.len(), "{what}: length");
    for (i, (g, e)) in got.iter().zip(expected).enumerate() {
        assert!((g - e).abs() <= TOL, "{what}[{i}]: {g} vs Python {e}");
    }
}

fn info_values(info: &Info) -> [f64; 7] {
    [
        info.success,
        info.near_object,
        info.grasp_success,
        info.grasp_reward,
        info.in_place_reward,
        info.obj_to_target,
        info.unscaled_reward,
    ]
}

#[test]
fn push_reset_and_first_step_match_python() {
    let mut env = make("push-v3").unwrap();
    let obs = *env.reset_with_rand_vec(&PUSH_RAND_VEC).unwrap();
    assert_close(&obs, &PY_PUSH_RESET_OBS, "reset obs");
    let step = env.step_info(&TEST_ACTION).unwrap();
    assert_close(&env.obs()[..7], &PY_PUSH_STEP_OBS7, "step obs");
    assert_close(&[step.reward], &[PY_PUSH_STEP_REWARD], "reward");
    assert_close(
        &info_values(&step.info),
        &info_values(&PY_PUSH_STEP_INFO),
        "info",
    );
    assert!(!step.truncated);
}

#[test]
fn pick_place_first_step_matches_python() {
    let mut env = make("pick-place-v3").unwrap();
    let obs = *env.reset_with_rand_vec(&PICK_PLACE_RAND_VEC).unwrap();
    // The goal is observed unclipped at reset, and the object sits where rand_vec put it.
    assert_eq!(obs[36..], PICK_PLACE_RAND_VEC[3..]);
    assert_eq!(obs[4..7], PICK_PLACE_RAND_VEC[..3]);
    let step = env.step_info(&TEST_ACTION).unwrap();
    assert_close(&[step.reward], &[PY_PICK_PLACE_STEP_REWARD], "reward");
    assert_close(
        &info_values(&step.info),
        &info_values(&PY_PICK_PLACE_STEP_INFO),
        "info",
    );
}

#[test]
fn gripper_caging_reward_matches_python_in_every_density() {
    // Python, continuing the push-v3 setup above: pol = SawyerPushV3Policy(); step with
    // a = pol.get_action(obs).astype(np.float64) and, after steps 10, 35 and 65, print
    //   env._gripper_caging_reward(a, obs[4:7], obj_radius=0.015, pad_success_thresh=0.05,
    //       object_reach_radius=0.01, xz_thresh=0.005[, high_density=True | medium_density=True])
    // Step 35 has the fingers caging the puck (caging > 0.97), where gripping counts.
    let expected: [(usize, [f64; 3]); 3] = [
        (10, [0.0, 0.024727316634822354, 0.04895843914628578]),
        (
            35,
            [0.6000000238418579, 0.800000011920929, 0.800000011920929],
        ),
        (
            65,
            [0.5897024313154396, 0.7807107963476173, 0.7931371253026864],
        ),
    ];
    let mut env = make("push-v3").unwrap();
    env.reset_with_rand_vec(&PUSH_RAND_VEC).unwrap();
    let policy = policy_for("push-v3").unwrap();
    let mut checked = 0;
    for t in 0..=65 {
        let action = policy.raw_action(env.obs());
        env.step_info(&action).unwrap();
        if let Some((_, values)) = expected.iter().find(|(step, _)| *step == t) {
            let obs = env.obs();
            let obj = [obs[4], obs[5], obs[6]];
            let got = [
                CagingDensity::Low,
                CagingDensity::High,
                CagingDensity::Medium,
            ]
            .map(|density| {
                let params = CagingParams {
                    obj_radius: 0.015,
                    pad_success_thresh: 0.05,
                    object_reach_radius: 0.01,
                    xz_thresh: 0.005,
                    desired_gripper_effort: 1.0,
                    density,
                };
                env.base().gripper_caging_reward(&action, obj, params)
            });
            assert_close(&got, values, &format!("caging reward after step {t}"));
            checked += 1;
        }
    }
    assert_eq!(checked, expected.len());
}

#[test]
fn deferred_forward_gives_the_trajectory_of_a_forward_every_step() {
    // Python runs mj_forward after every step; the port only mj_kinematics. The two must
    // agree bit for bit, including through grasps (scripted pick-place lifts the puck).
    let run = |always_forward: bool| {
        let mut env = make("pick-place-v3").unwrap();
        env.set_always_forward(always_forward);
        env.reset_with_rand_vec(&PICK_PLACE_RAND_VEC).unwrap();
        let policy = policy_for("pick-place-v3").unwrap();
        let mut trace = Vec::new();
        let mut grasped = false;
        for _ in 0..150 {
            let action = policy.raw_action(env.obs());
            let step = env.step_info(&action).unwrap();
            grasped |= step.info.grasp_success > 0.0;
            trace.push((*env.obs(), step.reward, step.info));
        }
        (trace, grasped)
    };
    let (lazy, grasped) = run(false);
    let (eager, _) = run(true);
    assert!(
        grasped,
        "the scripted policy should grasp within 150 steps, so contacts are exercised"
    );
    assert!(lazy == eager, "trajectories differ");
}

#[test]
fn bad_actions_are_errors_naming_the_value() {
    let mut env = make("reach-v3").unwrap();
    assert!(
        matches!(env.step_info(&[0.0; 4]), Err(EnvError::EpisodeOver)),
        "step before reset"
    );
    env.reset_random().unwrap();
    assert!(matches!(
        env.step_info(&[0.0; 3]),
        Err(EnvError::ActionLength {
            expected: 4,
            got: 3
        })
    ));
    let err = env.step_info(&[0.0, 0.0, f64::NAN, 0.0]).unwrap_err();
    assert!(
        matches!(err, EnvError::NonFiniteAction { index: 2, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("NaN"), "{err}");
    let err = env.step_info(&[f64::INFINITY, 0.0, 0.0, 0.0]).unwrap_err();
    assert!(err.to_string().contains("value 0 is inf"), "{err}");
    // Rejected actions do not count as steps.
    assert_eq!(env.curr_path_length(), 0);
}

#[test]
fn episodes_truncate_at_max_path_length() {
    let mut env = make("reach-v3").unwrap();
    env.reset_random().unwrap();
    for t in 1..=MAX_PATH_LENGTH {
        let step = env.step(&[0.0, 0.0, 0.0, -1.0]).unwrap();
        assert_eq!(step.truncated, t == MAX_PATH_LENGTH, "step {t}");
        assert!(!step.terminated);
    }
    assert!(matches!(env.step(&[0.0; 4]), Err(EnvError::EpisodeOver)));
    env.reset().unwrap();
    assert!(env.step(&[0.0; 4]).is_ok());
}

#[test]
fn bad_rand_vecs_are_errors() {
    let mut env = make("push-v3").unwrap();
    let err = env.reset_with_rand_vec(&[0.0; 5]).unwrap_err();
    assert!(
        matches!(
            err,
            MetaWorldError::RandVecLength {
                expected: 6,
                got: 5,
                ..
            }
        ),
        "{err}"
    );
    let err = env
        .reset_with_rand_vec(&[0.0, 0.6, f64::NAN, 0.0, 0.8, 0.01])
        .unwrap_err();
    assert!(
        matches!(err, MetaWorldError::NonFiniteRandVec { index: 2, .. }),
        "{err}"
    );
    // Object and goal 0.1 apart: Python's placement loop would never end.
    let err = env
        .reset_with_rand_vec(&[0.0, 0.7, 0.02, 0.0, 0.8, 0.015])
        .unwrap_err();
    assert!(
        matches!(
            err,
            MetaWorldError::RandVecRejected {
                task: "push-v3",
                ..
            }
        ),
        "{err}"
    );
    assert!(
        matches!(env.step_info(&[0.0; 4]), Err(EnvError::EpisodeOver)),
        "no episode after a failed reset"
    );
}

#[test]
fn random_resets_are_seeded_in_bounds_and_replayable() {
    let mut env = make("pick-place-v3").unwrap();
    env.seed(7);
    let first = env.reset().unwrap();
    let rand_vec = env.last_rand_vec().to_vec();
    let spec = env.spec();
    for (i, v) in rand_vec.iter().enumerate() {
        assert!(
            (spec.random_reset_low[i]..=spec.random_reset_high[i]).contains(v),
            "rand_vec[{i}] = {v}"
        );
    }
    assert!(norm2([rand_vec[0] - rand_vec[3], rand_vec[1] - rand_vec[4]]) >= 0.15);
    let second = env.reset().unwrap();
    assert_ne!(first, second, "consecutive resets draw new positions");

    env.seed(7);
    assert_eq!(env.reset().unwrap(), first, "same seed, same episode");
    let replayed = *env.reset_with_rand_vec(&rand_vec).unwrap();
    assert_eq!(replayed.to_vec(), first, "rand_vec reproduces the episode");
}
