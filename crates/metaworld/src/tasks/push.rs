//! Port of `metaworld/envs/sawyer_push_v3.py` (`SawyerPushEnvV3`): push a puck to a goal on
//! the table.

use crate::error::MetaWorldError;
use crate::reward_utils::{Sigmoid, tolerance};
use crate::rotation::quat_xyzw_from_matrix;
use crate::sawyer_xyz_env::{
    ACTION_DIM, CagingDensity, CagingParams, Info, ModelNames, OBS_DIM, Quat, SawyerBase, Task,
    TaskSpec, Vec3, norm2, norm3, sub3,
};

pub const SPEC: TaskSpec = TaskSpec {
    name: "push-v3",
    xml: "sawyer_xyz/sawyer_push_v3.xml",
    hand_low: [-0.5, 0.40, 0.05],
    hand_high: [0.5, 1.0, 0.5],
    hand_init_pos: [0.0, 0.6, 0.2],
    random_reset_low: &[-0.1, 0.6, 0.02, -0.1, 0.8, 0.01],
    random_reset_high: &[0.1, 0.7, 0.02, 0.1, 0.9, 0.02],
    goal_low: [-0.1, 0.8, 0.01],
    goal_high: [0.1, 0.9, 0.02],
    ..TaskSpec::BASE
};

/// `SawyerPushEnvV3.TARGET_RADIUS`.
const TARGET_RADIUS: f64 = 0.05;
/// `init_config["obj_init_pos"]`.
const INIT_OBJ_POS: Vec3 = [0.0, 0.6, 0.02];

pub struct SawyerPushEnvV3 {
    obj_body: usize,
    obj_geom: usize,
    goal_site: usize,
}

/// `compute_reward`'s outputs.
struct Reward {
    reward: f64,
    tcp_to_obj: f64,
    tcp_opened: f64,
    target_to_obj: f64,
    object_grasped: f64,
    in_place: f64,
}

impl SawyerPushEnvV3 {
    pub fn build(names: &ModelNames) -> Result<Box<dyn Task>, MetaWorldError> {
        Ok(Box::new(Self {
            obj_body: names.body("obj")?,
            obj_geom: names.geom("objGeom")?,
            goal_site: names.site("goal")?,
        }))
    }

    /// Python `fix_extreme_obj_pos`: its xy correction is `body_com - body_com`, i.e. zero,
    /// so this is the configured xy at the object body's current height.
    fn fix_extreme_obj_pos(&self, base: &SawyerBase, orig_init_pos: Vec3) -> Vec3 {
        [
            orig_init_pos[0],
            orig_init_pos[1],
            base.get_body_com(self.obj_body)[2],
        ]
    }

    /// Python `compute_reward` (v2).
    fn compute_reward(
        &self,
        base: &SawyerBase,
        action: &[f64; ACTION_DIM],
        obs: &[f64; OBS_DIM],
    ) -> Reward {
        let obj = [obs[4], obs[5], obs[6]];
        let tcp_opened = obs[3];
        let tcp_to_obj = norm3(sub3(obj, base.tcp_center()));
        let target_to_obj = norm3(sub3(obj, base.target_pos));
        let target_to_obj_init = norm3(sub3(base.obj_init_pos, base.target_pos));

        let in_place = tolerance(
            target_to_obj,
            (0.0, TARGET_RADIUS),
            target_to_obj_init,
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
            reward += 1.0 + reward + 5.0 * in_place;
        }
        if target_to_obj < TARGET_RADIUS {
            reward = 10.0;
        }
        Reward {
            reward,
            tcp_to_obj,
            tcp_opened,
            target_to_obj,
            object_grasped,
            in_place,
        }
    }
}

impl Task for SawyerPushEnvV3 {
    fn spec(&self) -> &'static TaskSpec {
        &SPEC
    }

    fn reset_model(&mut self, base: &mut SawyerBase) -> Result<(), MetaWorldError> {
        base.reset_hand();
        // Only the height of this survives: the object's resting z after the hand reset.
        let obj_init_pos = self.fix_extreme_obj_pos(base, INIT_OBJ_POS);
        let mut goal_pos = base.state_rand_vec()?;
        while norm2([goal_pos[0] - goal_pos[3], goal_pos[1] - goal_pos[4]]) < 0.15 {
            goal_pos = base.state_rand_vec()?;
        }
        base.target_pos = [goal_pos[3], goal_pos[4], obj_init_pos[2]];
        base.obj_init_pos = [goal_pos[0], goal_pos[1], obj_init_pos[2]];
        base.set_obj_xyz(base.obj_init_pos);
        base.set_model_site_pos(self.goal_site, base.target_pos);
        Ok(())
    }

    fn get_pos_objects(&self, base: &SawyerBase, pos: &mut [Vec3]) {
        pos[0] = base.get_body_com(self.obj_body);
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
        // Python evaluates `touching_main_object` first; it is pure, so testing the cheap
        // conditions first gives the same value and spares the contact computation.
        let grasp_success = r.tcp_opened > 0.0
            && obj_z - 0.02 > base.obj_init_pos[2]
            && base.touching_object(self.obj_geom);
        let info = Info {
            success: f64::from(r.target_to_obj <= TARGET_RADIUS),
            near_object: f64::from(r.tcp_to_obj <= 0.03),
            grasp_success: f64::from(grasp_success),
            grasp_reward: r.object_grasped,
            in_place_reward: r.in_place,
            obj_to_target: r.target_to_obj,
            unscaled_reward: r.reward,
        };
        (r.reward, info)
    }
}
