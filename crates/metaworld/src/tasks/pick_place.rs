//! Port of `metaworld/envs/sawyer_pick_place_v3.py` (`SawyerPickPlaceEnvV3`): pick up a puck
//! and hold it at a goal in the air.

use crate::error::MetaWorldError;
use crate::reward_utils::{Sigmoid, hamacher_product, tolerance};
use crate::rotation::quat_xyzw_from_matrix;
use crate::sawyer_xyz_env::{
    ACTION_DIM, Info, ModelNames, OBS_DIM, Quat, SawyerBase, Task, TaskSpec, Vec3, norm2, norm3,
    sub3,
};

pub const SPEC: TaskSpec = TaskSpec {
    name: "pick-place-v3",
    xml: "sawyer_xyz/sawyer_pick_place_v3.xml",
    hand_low: [-0.5, 0.40, 0.05],
    hand_high: [0.5, 1.0, 0.5],
    hand_init_pos: [0.0, 0.6, 0.2],
    random_reset_low: &[-0.1, 0.6, 0.02, -0.1, 0.8, 0.05],
    random_reset_high: &[0.1, 0.7, 0.02, 0.1, 0.9, 0.3],
    goal_low: [-0.1, 0.8, 0.05],
    goal_high: [0.1, 0.9, 0.3],
    ..TaskSpec::BASE
};

/// `compute_reward`'s `_TARGET_RADIUS`.
const TARGET_RADIUS: f64 = 0.05;

pub struct SawyerPickPlaceEnvV3 {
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
    in_place: f64,
}

impl SawyerPickPlaceEnvV3 {
    pub fn build(names: &ModelNames) -> Result<Box<dyn Task>, MetaWorldError> {
        Ok(Box::new(Self {
            obj_body: names.body("obj")?,
            obj_geom: names.geom("objGeom")?,
            goal_site: names.site("goal")?,
        }))
    }

    /// Pick-place's own `_gripper_caging_reward(action, obj_pos)` override.
    fn gripper_caging_reward(
        &self,
        base: &SawyerBase,
        action: &[f64; ACTION_DIM],
        obj_pos: Vec3,
    ) -> f64 {
        let pad_success_margin = 0.05;
        let x_z_success_margin = 0.005;
        let obj_radius = 0.015;
        let tcp = base.tcp_center();
        let left_pad = base.left_pad();
        let right_pad = base.right_pad();
        // Python's `init_left_pad`/`init_right_pad` hold `get_body_com(...)`, a live view of
        // `data.xpos`, so they are the pads' *current* positions, not those at reset.
        let (init_left_pad, init_right_pad) = (left_pad, right_pad);
        let delta_object_y_left_pad = left_pad[1] - obj_pos[1];
        let delta_object_y_right_pad = obj_pos[1] - right_pad[1];
        let right_caging_margin =
            ((obj_pos[1] - init_right_pad[1]).abs() - pad_success_margin).abs();
        let left_caging_margin = ((obj_pos[1] - init_left_pad[1]).abs() - pad_success_margin).abs();

        let right_caging = tolerance(
            delta_object_y_right_pad,
            (obj_radius, pad_success_margin),
            right_caging_margin,
            Sigmoid::LongTail,
        );
        let left_caging = tolerance(
            delta_object_y_left_pad,
            (obj_radius, pad_success_margin),
            left_caging_margin,
            Sigmoid::LongTail,
        );
        let y_caging = hamacher_product(left_caging, right_caging);

        // x-z distances: Python zeroes y by adding `[0, -y, 0]`, which leaves an exact 0.
        let tcp_obj_norm_x_z = norm3([tcp[0] - obj_pos[0], 0.0, tcp[2] - obj_pos[2]]);
        let (obj_init, init_tcp) = (base.obj_init_pos, base.init_tcp);
        let tcp_obj_x_z_margin =
            norm3([obj_init[0] - init_tcp[0], 0.0, obj_init[2] - init_tcp[2]]) - x_z_success_margin;
        let x_z_caging = tolerance(
            tcp_obj_norm_x_z,
            (0.0, x_z_success_margin),
            tcp_obj_x_z_margin,
            Sigmoid::LongTail,
        );

        // Python's min(max(0, a), 1); the action is finite.
        let gripper_closed = action[3].clamp(0.0, 1.0);
        let caging = hamacher_product(y_caging, x_z_caging);
        let gripping = if caging > 0.97 { gripper_closed } else { 0.0 };
        let caging_and_gripping = hamacher_product(caging, gripping);
        (caging_and_gripping + caging) / 2.0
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

        let obj_to_target = norm3(sub3(obj, target));
        let tcp_to_obj = norm3(sub3(obj, tcp));
        let in_place_margin = norm3(sub3(base.obj_init_pos, target));
        let in_place = tolerance(
            obj_to_target,
            (0.0, TARGET_RADIUS),
            in_place_margin,
            Sigmoid::LongTail,
        );

        let object_grasped = self.gripper_caging_reward(base, action, obj);
        let mut reward = hamacher_product(object_grasped, in_place);
        if tcp_to_obj < 0.02 && tcp_opened > 0.0 && obj[2] - 0.01 > base.obj_init_pos[2] {
            reward += 1.0 + 5.0 * in_place;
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
            in_place,
        }
    }
}

impl Task for SawyerPickPlaceEnvV3 {
    fn spec(&self) -> &'static TaskSpec {
        &SPEC
    }

    fn reset_model(&mut self, base: &mut SawyerBase) -> Result<(), MetaWorldError> {
        base.reset_hand();
        // Python's `fix_extreme_obj_pos` result and `self.goal` are overwritten below unread.
        let mut goal_pos = base.state_rand_vec()?;
        while norm2([goal_pos[0] - goal_pos[3], goal_pos[1] - goal_pos[4]]) < 0.15 {
            goal_pos = base.state_rand_vec()?;
        }
        base.target_pos = [goal_pos[3], goal_pos[4], goal_pos[5]];
        base.obj_init_pos = [goal_pos[0], goal_pos[1], goal_pos[2]];
        base.init_tcp = base.tcp_center();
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
        // `touching_main_object` moved last: it is pure, and the others are cheap.
        let grasp_success = r.tcp_opened > 0.0
            && obs[6] - 0.02 > base.obj_init_pos[2]
            && base.touching_object(self.obj_geom);
        let info = Info {
            success: f64::from(r.obj_to_target <= 0.07),
            near_object: f64::from(r.tcp_to_obj <= 0.03),
            grasp_success: f64::from(grasp_success),
            grasp_reward: r.object_grasped,
            in_place_reward: r.in_place,
            obj_to_target: r.obj_to_target,
            unscaled_reward: r.reward,
        };
        (r.reward, info)
    }
}
