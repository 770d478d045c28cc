//! What happens when the simulation diverges. Its own test binary: it changes MuJoCo's global
//! log configuration (no log file), which is only sound while no other thread uses MuJoCo.

use iob_metaworld::make;
use mujoco_rs::prelude::MjtWarning;

#[test]
fn a_diverging_simulation_is_reset_by_mujoco_and_the_episode_goes_on() {
    // SAFETY: the only test in this binary, and it has not touched MuJoCo yet.
    unsafe { iob_metaworld::cli::mujoco_log_to_stderr_only() };
    // Python does the same: v3 never sets `_did_see_sim_exception`, and mj_step's own check
    // resets the data when a velocity blows up (warning mjWARN_BADQVEL), then steps on.
    let mut env = make("push-v3").unwrap();
    env.reset_with_rand_vec(&[0.05, 0.65, 0.02, -0.05, 0.85, 0.015])
        .unwrap();
    env.base_mut().set_state(|_, qvel| qvel[9] = 1e12);
    let bad_qvel = |env: &iob_metaworld::SawyerXyzEnv| {
        env.base().physics().warning()[MjtWarning::mjWARN_BADQVEL as usize].number
    };
    let before = bad_qvel(&env);
    let step = env.step_info(&[0.3, -0.4, -0.8, 0.6]).unwrap();
    assert_eq!(bad_qvel(&env), before + 1, "MuJoCo flagged the divergence");
    assert!(env.obs().iter().all(|v| v.is_finite()) && step.reward.is_finite());
    // The data went back to the model's defaults: the puck is near its XML position again.
    let obs = env.obs();
    assert!(
        obs[4].abs() < 1e-3 && (obs[5] - 0.6).abs() < 1e-3,
        "puck at {:?}",
        &obs[4..7]
    );
    assert!(env.step_info(&[0.0; 4]).is_ok());
}
