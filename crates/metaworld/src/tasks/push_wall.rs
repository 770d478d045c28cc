//! Port of `metaworld/envs/sawyer_push_wall_v3.py` (`SawyerPushWallEnvV3`): push a puck
//! around a wall to a goal on the table.

use crate::error::MetaWorldError;
use crate::reward_utils::{Sigmoid, tolerance};
use crate::rotation::quat_xyzw_from_matrix;
use crate::sawyer_xyz_env::{
    ACTION_DIM, CagingDensity, CagingParams, Info, ModelNames, OBS_DIM, Quat, SawyerBase, Task,
    TaskSpec, Vec3, norm2, norm3, scaled_dist, sub3,
};

pub const SPEC: TaskSpec = TaskSpec {
    name: "push-wall-v3",
    xml: "sawyer_xyz/sawyer_push_wall_v3.xml",
    hand_low: [-0.5, 0.40, 0.05],
    hand_high: [0.5, 1.0, 0.5],
    hand_init_pos: [0.0, 0.6, 0.2],
    random_reset_low: &[-0.05, 0.6, 0.015, -0.05, 0.85, 0.01],
    random_reset_high: &[0.05, 0.65, 0.015, 0.05, 0.9, 0.02],
    goal_low: [-0.05, 0.85, 0.01],
    goal_high: [0.05, 0.9, 0.02],
    ..TaskSpec::BASE
};

/// `compute_reward`'s `_TARGET_RADIUS`.
const TARGET_RADIUS: f64 = 0.05;
/// `init_config["obj_init_pos"]`.
const INIT_OBJ_POS: Vec3 = [0.0, 0.6, 0.02];
/// `compute_reward`'s `in_place_scaling`.
const IN_PLACE_SCALING: Vec3 = [3.0, 1.0, 1.0];

pub struct SawyerPushWallEnvV3 {
    obj_body: usize,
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

impl SawyerPushWallEnvV3 {
    pub fn build(names: &ModelNames) -> Result<Box<dyn Task>, MetaWorldError> {
        Ok(Box::new(Self {
            obj_body: names.body("obj")?,
            obj_geom: names.geom("objGeom")?,
            goal_site: names.site("goal")?,
        }))
    }

    /// Python `adjust_initObjPos`: the configured xy shifted by the body-to-geom offset, at
    /// the geom's current height.
    fn adjust_init_obj_pos(&self, base: &SawyerBase, orig_init_pos: Vec3) -> Vec3 {
        let body = base.get_body_com(self.obj_body);
        let geom = base.geom_xpos(self.obj_geom);
        let diff = [body[0] - geom[0], body[1] - geom[1]];
        [
            orig_init_pos[0] + diff[0],
            orig_init_pos[1] + diff[1],
            geom[2],
        ]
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
        let midpoint = [-0.05, 0.77, obj[2]];
        let target = base.target_pos;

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
                density: CagingDensity::High,
            },
        );
        let mut reward = 2.0 * object_grasped;

        if tcp_to_obj < 0.02 && tcp_opened > 0.0 {
            reward = 2.0 * object_grasped + 1.0 + 4.0 * in_place_part1;
            if obj[1] > 0.75 {
                reward = 2.0 * object_grasped + 1.0 + 4.0 + 3.0 * in_place_part2;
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

impl Task for SawyerPushWallEnvV3 {
    fn spec(&self) -> &'static TaskSpec {
        &SPEC
    }

    fn reset_model(&mut self, base: &mut SawyerBase) -> Result<(), MetaWorldError> {
        base.reset_hand();
        // Only the height of this survives: the puck geom's z after the hand reset.
        let obj_init_pos = self.adjust_init_obj_pos(base, INIT_OBJ_POS);
        let mut goal_pos = base.state_rand_vec()?;
        // `_target_pos = goal_pos[3:]` inside the loop; only its xy is tested.
        while norm2([goal_pos[0] - goal_pos[3], goal_pos[1] - goal_pos[4]]) < 0.15 {
            goal_pos = base.state_rand_vec()?;
        }
        base.target_pos = [goal_pos[3], goal_pos[4], obj_init_pos[2]];
        base.obj_init_pos = [goal_pos[0], goal_pos[1], obj_init_pos[2]];
        base.set_model_site_pos(self.goal_site, base.target_pos);
        // `liftThresh`, `objHeight`, `heightTarget`, `maxReachDist`, `maxPushDist` and
        // `maxPlacingDist` only serve the v1 reward.
        base.set_obj_xyz(base.obj_init_pos);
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
        let obj_z = obs[6];
        // `touching_main_object` is evaluated first in Python; it is pure, so testing the
        // cheap conditions first gives the same value and spares the contact computation.
        let grasp_success = r.tcp_opened > 0.0
            && obj_z - 0.02 > base.obj_init_pos[2]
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
    /// reward and info after steps 1, 60 and the first success (73).
    const RAND_VEC: [f64; 6] = [0.02, 0.62, 0.015, -0.03, 0.87, 0.015];
    const PY_RESET_OBS: [f64; 39] = [
        0.0047398237114848725,
        0.6013941554408069,
        0.1951077138533845,
        1.0,
        0.02,
        0.62,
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
        0.02,
        0.62,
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
        -0.03,
        0.87,
        0.019967640699755554,
    ];
    /// (step, reward, info as success, near_object, grasp_success, grasp_reward,
    /// in_place_reward, obj_to_target, unscaled_reward)
    const PY_STEPS: [(usize, f64, [f64; 7]); 3] = [
        (
            1,
            0.052647106540179255,
            [
                0.0,
                0.0,
                0.0,
                0.026323553270089627,
                0.14671293251867884,
                0.2549504170418639,
                0.052647106540179255,
            ],
        ),
        (
            60,
            3.711981818636329,
            [
                0.0,
                1.0,
                0.0,
                0.47869507994006466,
                0.4685884807457773,
                0.14050135918019388,
                3.711981818636329,
            ],
        ),
        (
            73,
            8.876421851311934,
            [
                1.0,
                1.0,
                0.0,
                0.4849360189744918,
                0.9688499377876499,
                0.0652383037034031,
                8.876421851311934,
            ],
        ),
    ];
    const FIRST_SUCCESS: usize = 73;

    #[test]
    fn scripted_episode_matches_python() {
        check_scripted_episode(
            "push-wall-v3",
            &RAND_VEC,
            &PY_RESET_OBS,
            &PY_STEPS,
            FIRST_SUCCESS,
        );
    }
}
