//! Port of `metaworld/envs/sawyer_hammer_v3.py` (`SawyerHammerEnvV3`): pick up a hammer and
//! drive a nail into a block.

use crate::error::MetaWorldError;
use crate::reward_utils::{Sigmoid, tolerance};
use crate::sawyer_xyz_env::{
    ACTION_DIM, CagingDensity, CagingParams, Info, ModelNames, OBS_DIM, Quat, SawyerBase, Task,
    TaskSpec, Vec3, norm3, sub3,
};

pub const SPEC: TaskSpec = TaskSpec {
    name: "hammer-v3",
    xml: "sawyer_xyz/sawyer_hammer.xml",
    hand_low: [-0.5, 0.40, 0.05],
    hand_high: [0.5, 1.0, 0.5],
    // `init_config["hand_init_pos"]`.
    hand_init_pos: [0.0, 0.4, 0.2],
    // obj_low/obj_high: the hammer's position only.
    random_reset_low: &[-0.1, 0.4, 0.0],
    random_reset_high: &[0.1, 0.5, 0.0],
    goal_low: [0.2399, 0.7399, 0.109],
    goal_high: [0.2401, 0.7401, 0.111],
    // The hammer and the nail.
    num_objects: 2,
    ..TaskSpec::BASE
};

/// `SawyerHammerEnvV3.HAMMER_HANDLE_LENGTH`.
const HAMMER_HANDLE_LENGTH: f64 = 0.14;
/// `reset_model`'s `self.model.body("box").pos`.
const BOX_POS: Vec3 = [0.24, 0.85, 0.0];

pub struct SawyerHammerEnvV3 {
    hammer_body: usize,
    nail_body: usize,
    box_body: usize,
    goal_site: usize,
    /// `qpos` address of `NailSlideJoint`.
    nail_qpos: usize,
}

/// `compute_reward`'s outputs.
struct Reward {
    reward: f64,
    reward_grab: f64,
    reward_quat: f64,
    reward_in_place: f64,
    success: bool,
}

impl SawyerHammerEnvV3 {
    pub fn build(names: &ModelNames) -> Result<Box<dyn Task>, MetaWorldError> {
        let nail_joint = names.joint("NailSlideJoint")?;
        Ok(Box::new(Self {
            hammer_body: names.body("hammer")?,
            nail_body: names.body("nail_link")?,
            box_body: names.body("box")?,
            goal_site: names.site("goal")?,
            nail_qpos: names.model().jnt_qposadr()[nail_joint] as usize,
        }))
    }

    /// Python `_reward_quat(obs)`: the hammer lying flat has quaternion [1, 0, 0, 0].
    fn reward_quat(obs: &[f64; OBS_DIM]) -> f64 {
        let ideal = [1.0, 0.0, 0.0, 0.0];
        let d = [0, 1, 2, 3].map(|i| obs[7 + i] - ideal[i]);
        let error = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2] + d[3] * d[3]).sqrt();
        (1.0 - error / 0.4).max(0.0)
    }

    /// Python `_reward_pos(hammer_head, target_pos)`.
    fn reward_pos(hammer_head: Vec3, target_pos: Vec3) -> f64 {
        let pos_error = sub3(target_pos, hammer_head);
        // a: the weight of just *trying* to lift the hammer; b: of hitting the nail.
        let a = 0.1;
        let b = 0.9;
        let lifted = hammer_head[2] > 0.02;
        a * f64::from(lifted) + b * tolerance(norm3(pos_error), (0.0, 0.02), 0.2, Sigmoid::LongTail)
    }

    /// Python `compute_reward` (v2).
    fn compute_reward(
        &self,
        base: &SawyerBase,
        actions: &[f64; ACTION_DIM],
        obs: &[f64; OBS_DIM],
    ) -> Reward {
        let hand = [obs[0], obs[1], obs[2]];
        let hammer = [obs[4], obs[5], obs[6]];
        let hammer_head = [hammer[0] + 0.16, hammer[1] + 0.06, hammer[2] + 0.0];
        // `_gripper_caging_reward` treats the object as a sphere; the handle is not one, so
        // its x follows the hand's while the hand is within half a handle of it.
        let mut hammer_threshed = hammer;
        let threshold = HAMMER_HANDLE_LENGTH / 2.0;
        if (hammer[0] - hand[0]).abs() < threshold {
            hammer_threshed[0] = hand[0];
        }

        let reward_quat = Self::reward_quat(obs);
        let reward_grab = base.gripper_caging_reward(
            actions,
            hammer_threshed,
            CagingParams {
                obj_radius: 0.015,
                pad_success_thresh: 0.02,
                object_reach_radius: 0.01,
                xz_thresh: 0.01,
                desired_gripper_effort: 1.0,
                density: CagingDensity::High,
            },
        );
        let reward_in_place = Self::reward_pos(hammer_head, base.target_pos);

        let mut reward = (2.0 * reward_grab + 6.0 * reward_in_place) * reward_quat;
        // Success overrides the reward only above a threshold, as the success test alone
        // is easy to game.
        let success = base.physics().qpos()[self.nail_qpos] > 0.09;
        if success && reward > 5.0 {
            reward = 10.0;
        }
        Reward {
            reward,
            reward_grab,
            reward_quat,
            reward_in_place,
            success,
        }
    }
}

impl Task for SawyerHammerEnvV3 {
    fn spec(&self) -> &'static TaskSpec {
        &SPEC
    }

    fn reset_model(&mut self, base: &mut SawyerBase) -> Result<(), MetaWorldError> {
        // Python's first `reset_model` run (before `mj_resetData`) has already placed the
        // box when the second one simulates the hand reset; do the same.
        base.set_model_body_pos(self.box_body, BOX_POS);
        base.reset_hand();

        // Box and nail are not randomised.
        base.set_model_body_pos(self.box_body, BOX_POS);
        base.target_pos = base.get_site_pos(self.goal_site);

        // Randomise the hammer's position. (`nail_init_pos`, `liftThresh`, `hammerHeight`,
        // `heightTarget`, `maxHammerDist` and `pickCompleted` serve only the v1 reward.)
        let rand_vec = base.state_rand_vec()?;
        let hammer_init_pos = [rand_vec[0], rand_vec[1], rand_vec[2]];
        base.obj_init_pos = hammer_init_pos;
        // `_set_hammer_xyz`: the hammer's free joint at qpos[9:12], as `_set_obj_xyz`.
        base.set_obj_xyz(hammer_init_pos);
        Ok(())
    }

    fn get_pos_objects(&self, base: &SawyerBase, pos: &mut [Vec3]) {
        pos[0] = base.get_body_com(self.hammer_body);
        pos[1] = base.get_body_com(self.nail_body);
    }

    fn get_quat_objects(&self, base: &SawyerBase, quat: &mut [Quat]) {
        quat[0] = base.body_xquat(self.hammer_body);
        quat[1] = base.body_xquat(self.nail_body);
    }

    fn evaluate_state(
        &mut self,
        base: &mut SawyerBase,
        obs: &[f64; OBS_DIM],
        action: &[f64; ACTION_DIM],
    ) -> (f64, Info) {
        let r = self.compute_reward(base, action, obs);
        // Python unpacks `compute_reward` as (reward, reward_grab, reward_ready,
        // reward_success, success): `near_object` is the quaternion reward.
        let info = Info {
            success: f64::from(r.success),
            near_object: r.reward_quat,
            grasp_success: f64::from(r.reward_grab >= 0.5),
            grasp_reward: r.reward_grab,
            in_place_reward: r.reward_in_place,
            obj_to_target: 0.0,
            unscaled_reward: r.reward,
        };
        (r.reward, info)
    }
}

#[cfg(test)]
mod tests {
    use crate::tasks::pinned::check_scripted_episode;

    /// Python reference values (metaworld 3.1.1, MuJoCo 3.17, the `reset_mocap_welds` patch of
    /// tests/parity/parity.py): `env._last_rand_vec = RAND_VEC` frozen, `env.reset()`, then
    /// `env.step(policy.get_action(obs).astype(np.float64))` with the scripted policy; the
    /// reward and info after steps 1, 60 and the first success (62).
    const RAND_VEC: [f64; 3] = [0.05, 0.45, 0.0];
    const PY_RESET_OBS: [f64; 39] = [
        0.004836735954382988,
        0.40023321323139055,
        0.19566897219343954,
        1.0,
        0.05,
        0.45,
        0.0,
        0.9995562578834715,
        2.985738396762322e-05,
        -0.02978735358672692,
        -9.090956102714572e-07,
        0.24,
        0.64,
        0.11,
        1.0,
        0.0,
        0.0,
        0.0,
        0.004836735954382988,
        0.40023321323139055,
        0.19566897219343954,
        1.0,
        0.05,
        0.45,
        0.0,
        0.9995562578834715,
        2.985738396762322e-05,
        -0.02978735358672692,
        -9.090956102714572e-07,
        0.24,
        0.64,
        0.11,
        1.0,
        0.0,
        0.0,
        0.0,
        0.24,
        0.74,
        0.11,
    ];
    /// (step, reward, info as success, near_object, grasp_success, grasp_reward,
    /// in_place_reward, obj_to_target, unscaled_reward)
    const PY_STEPS: [(usize, f64, [f64; 7]); 3] = [
        (
            1,
            0.41870191074521096,
            [
                0.0,
                0.9256041136941167,
                0.0,
                0.022915987345201887,
                0.06775388470910888,
                0.0,
                0.41870191074521096,
            ],
        ),
        (
            60,
            6.096477107466182,
            [
                0.0,
                0.9084676331961802,
                1.0,
                0.8868628776672638,
                0.8228333266350165,
                0.0,
                6.096477107466182,
            ],
        ),
        (
            62,
            10.0,
            [
                1.0,
                0.9045335108027193,
                1.0,
                0.8894614759827999,
                0.9544280011609991,
                0.0,
                10.0,
            ],
        ),
    ];
    const FIRST_SUCCESS: usize = 62;

    #[test]
    fn scripted_episode_matches_python() {
        check_scripted_episode(
            "hammer-v3",
            &RAND_VEC,
            &PY_RESET_OBS,
            &PY_STEPS,
            FIRST_SUCCESS,
        );
    }
}
