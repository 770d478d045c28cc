//! Port of `metaworld/envs/sawyer_pick_place_wall_v3.py` (`SawyerPickPlaceWallEnvV3`): pick
//! up a puck, lift it over a wall and hold it at a goal in the air.

use crate::error::MetaWorldError;
use crate::reward_utils::{Sigmoid, hamacher_product, tolerance};
use crate::rotation::quat_xyzw_from_matrix;
use crate::sawyer_xyz_env::{
    ACTION_DIM, CagingDensity, CagingParams, Info, ModelNames, OBS_DIM, Quat, SawyerBase, Task,
    TaskSpec, Vec3, norm2, norm3, scaled_dist, sub3,
};

pub const SPEC: TaskSpec = TaskSpec {
    name: "pick-place-wall-v3",
    xml: "sawyer_xyz/sawyer_pick_place_wall_v3.xml",
    hand_low: [-0.5, 0.40, 0.05],
    hand_high: [0.5, 1.0, 0.5],
    hand_init_pos: [0.0, 0.6, 0.2],
    random_reset_low: &[-0.05, 0.6, 0.015, -0.05, 0.85, 0.05],
    random_reset_high: &[0.05, 0.65, 0.015, 0.05, 0.9, 0.3],
    goal_low: [-0.05, 0.85, 0.05],
    goal_high: [0.05, 0.9, 0.3],
    ..TaskSpec::BASE
};

/// `compute_reward`'s `_TARGET_RADIUS`.
const TARGET_RADIUS: f64 = 0.05;
/// `compute_reward`'s `in_place_scaling`.
const IN_PLACE_SCALING: Vec3 = [1.0, 1.0, 3.0];

pub struct SawyerPickPlaceWallEnvV3 {
    obj_geom: usize,
    goal_site: usize,
}

/// `compute_reward`'s outputs.
struct Reward {
    reward: f64,
    tcp_to_obj: f64,
    tcp_opened: f64,
    obj_to_target: f64,
    object_grasped: f64,
    in_place_part2: f64,
}

impl SawyerPickPlaceWallEnvV3 {
    pub fn build(names: &ModelNames) -> Result<Box<dyn Task>, MetaWorldError> {
        Ok(Box::new(Self {
            obj_geom: names.geom("objGeom")?,
            goal_site: names.site("goal")?,
        }))
    }

    /// Python `compute_reward` (v2).
    fn compute_reward(
        &self,
        base: &SawyerBase,
        action: &[f64; ACTION_DIM],
        obs: &[f64; OBS_DIM],
    ) -> Reward {
        let tcp = base.tcp_center();
        let obj = [obs[4], obs[5], obs[6]];
        let tcp_opened = obs[3];
        let target = base.target_pos;
        let midpoint = [target[0], 0.77, 0.25];

        let tcp_to_obj = norm3(sub3(obj, tcp));

        let obj_to_midpoint = scaled_dist(obj, midpoint, IN_PLACE_SCALING);
        let obj_to_midpoint_init = scaled_dist(base.obj_init_pos, midpoint, IN_PLACE_SCALING);

        let obj_to_target = norm3(sub3(obj, target));
        let obj_to_target_init = norm3(sub3(base.obj_init_pos, target));

        let in_place_part1 = tolerance(
            obj_to_midpoint,
            (0.0, TARGET_RADIUS),
            obj_to_midpoint_init,
            Sigmoid::LongTail,
        );
        let in_place_part2 = tolerance(
            obj_to_target,
            (0.0, TARGET_RADIUS),
            obj_to_target_init,
            Sigmoid::LongTail,
        );

        let object_grasped = base.gripper_caging_reward(
            action,
            obj,
            CagingParams {
                obj_radius: 0.015,
                pad_success_thresh: 0.05,
                object_reach_radius: 0.01,
                xz_thresh: 0.005,
                desired_gripper_effort: 1.0,
                density: CagingDensity::Low,
            },
        );
        let in_place_and_object_grasped = hamacher_product(object_grasped, in_place_part1);
        let mut reward = in_place_and_object_grasped;

        if tcp_to_obj < 0.02 && tcp_opened > 0.0 && obj[2] - 0.015 > base.obj_init_pos[2] {
            reward = in_place_and_object_grasped + 1.0 + 4.0 * in_place_part1;
            if obj[1] > 0.75 {
                reward = in_place_and_object_grasped + 1.0 + 4.0 + 3.0 * in_place_part2;
            }
        }
        if obj_to_target < TARGET_RADIUS {
            reward = 10.0;
        }
        Reward {
            reward,
            tcp_to_obj,
            tcp_opened,
            obj_to_target,
            object_grasped,
            in_place_part2,
        }
    }
}

impl Task for SawyerPickPlaceWallEnvV3 {
    fn spec(&self) -> &'static TaskSpec {
        &SPEC
    }

    fn reset_model(&mut self, base: &mut SawyerBase) -> Result<(), MetaWorldError> {
        base.reset_hand();
        // Python's `adjust_initObjPos` result and `self.goal` are overwritten below unread.
        let mut goal_pos = base.state_rand_vec()?;
        // `_target_pos = goal_pos[3:]` inside the loop; only its xy is tested.
        while norm2([goal_pos[0] - goal_pos[3], goal_pos[1] - goal_pos[4]]) < 0.15 {
            goal_pos = base.state_rand_vec()?;
        }
        base.target_pos = [goal_pos[3], goal_pos[4], goal_pos[5]];
        base.obj_init_pos = [goal_pos[0], goal_pos[1], goal_pos[2]];

        base.set_obj_xyz(base.obj_init_pos);
        base.set_model_site_pos(self.goal_site, base.target_pos);
        // `liftThresh`, `objHeight`, `heightTarget`, `maxReachDist`, `maxPushDist`,
        // `maxPlacingDist` and `target_rewards` only serve the v1 reward.
        Ok(())
    }

    fn get_pos_objects(&self, base: &SawyerBase, pos: &mut [Vec3]) {
        pos[0] = base.geom_xpos(self.obj_geom);
    }

    fn get_quat_objects(&self, base: &SawyerBase, quat: &mut [Quat]) {
        quat[0] = quat_xyzw_from_matrix(base.geom_xmat(self.obj_geom));
    }

    fn evaluate_state(
        &mut self,
        base: &mut SawyerBase,
        obs: &[f64; OBS_DIM],
        action: &[f64; ACTION_DIM],
    ) -> (f64, Info) {
        let r = self.compute_reward(base, action, obs);
        // `touching_main_object` moved last: it is pure, and the others are cheap.
        let grasp_success = r.tcp_opened > 0.0
            && obs[6] - 0.02 > base.obj_init_pos[2]
            && base.touching_object(self.obj_geom);
        let info = Info {
            success: f64::from(r.obj_to_target <= 0.07),
            near_object: f64::from(r.tcp_to_obj <= 0.03),
            grasp_success: f64::from(grasp_success),
            grasp_reward: r.object_grasped,
            in_place_reward: r.in_place_part2,
            obj_to_target: r.obj_to_target,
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
    /// reward and info after steps 1, 60 and the first success (78).
    const RAND_VEC: [f64; 6] = [-0.02, 0.63, 0.015, 0.03, 0.88, 0.2];
    const PY_RESET_OBS: [f64; 39] = [
        0.0047398237114848725,
        0.6013941554408069,
        0.1951077138533845,
        1.0,
        -0.02,
        0.63,
        0.015,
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
        -0.02,
        0.63,
        0.015,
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
        0.03,
        0.88,
        0.2,
    ];
    /// (step, reward, info as success, near_object, grasp_success, grasp_reward,
    /// in_place_reward, obj_to_target, unscaled_reward)
    const PY_STEPS: [(usize, f64, [f64; 7]); 3] = [
        (
            1,
            0.0,
            [
                0.0,
                0.0,
                0.0,
                0.0,
                0.13635917051587107,
                0.31424921549146967,
                0.0,
            ],
        ),
        (
            60,
            5.80371711580873,
            [
                0.0,
                1.0,
                1.0,
                0.8956183889873602,
                0.340354468987594,
                0.19617694548088896,
                5.80371711580873,
            ],
        ),
        (
            78,
            8.808210457025119,
            [
                1.0,
                1.0,
                1.0,
                0.8999912705832775,
                0.9720569255850309,
                0.06780248150772072,
                8.808210457025119,
            ],
        ),
    ];
    const FIRST_SUCCESS: usize = 78;

    #[test]
    fn scripted_episode_matches_python() {
        check_scripted_episode(
            "pick-place-wall-v3",
            &RAND_VEC,
            &PY_RESET_OBS,
            &PY_STEPS,
            FIRST_SUCCESS,
        );
    }
}
