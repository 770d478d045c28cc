//! Port of `metaworld/envs/sawyer_push_back_v3.py` (`SawyerPushBackEnvV3`): push a block
//! back towards the robot, to a goal on the table.

use crate::error::MetaWorldError;
use crate::reward_utils::{Sigmoid, hamacher_product, tolerance};
use crate::rotation::quat_xyzw_from_matrix;
use crate::sawyer_xyz_env::{
    ACTION_DIM, Info, ModelNames, OBS_DIM, Quat, SawyerBase, Task, TaskSpec, Vec3, norm2, norm3,
    sub3,
};

pub const SPEC: TaskSpec = TaskSpec {
    name: "push-back-v3",
    xml: "sawyer_xyz/sawyer_push_back_v3.xml",
    hand_low: [-0.5, 0.40, 0.05],
    hand_high: [0.5, 1.0, 0.5],
    // `np.array([0, 0.6, 0.2], dtype=np.float32)`: the mocap is held at the float32 values.
    hand_init_pos: [0.0, 0.6_f32 as f64, 0.2_f32 as f64],
    random_reset_low: &[-0.1, 0.8, 0.02, -0.1, 0.6, 0.0199],
    random_reset_high: &[0.1, 0.85, 0.02, 0.1, 0.7, 0.0201],
    goal_low: [-0.1, 0.6, 0.0199],
    goal_high: [0.1, 0.7, 0.0201],
    ..TaskSpec::BASE
};

/// `SawyerPushBackEnvV3.OBJ_RADIUS`.
const OBJ_RADIUS: f64 = 0.007;
/// `SawyerPushBackEnvV3.TARGET_RADIUS`.
const TARGET_RADIUS: f64 = 0.05;
/// `init_config["obj_init_pos"]`.
const INIT_OBJ_POS: Vec3 = [0.0, 0.8, 0.02];

pub struct SawyerPushBackEnvV3 {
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

impl SawyerPushBackEnvV3 {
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

    /// Push-back's own `_gripper_caging_reward(action, obj_pos, obj_radius)` override (the
    /// other keyword arguments are unused there).
    fn gripper_caging_reward(&self, base: &SawyerBase, obj_pos: Vec3, obj_radius: f64) -> f64 {
        let pad_success_margin = 0.05;
        let grip_success_margin = obj_radius + 0.003;
        let x_z_success_margin = 0.01;

        let tcp = base.tcp_center();
        let left_pad = base.left_pad();
        let right_pad = base.right_pad();
        // `init_left_pad`/`init_right_pad` are `get_body_com(...)` views of `data.xpos` taken
        // in `__init__`, so they are the pads' current positions.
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
        let right_gripping = tolerance(
            delta_object_y_right_pad,
            (obj_radius, grip_success_margin),
            right_caging_margin,
            Sigmoid::LongTail,
        );
        let left_gripping = tolerance(
            delta_object_y_left_pad,
            (obj_radius, grip_success_margin),
            left_caging_margin,
            Sigmoid::LongTail,
        );

        let y_caging = hamacher_product(right_caging, left_caging);
        let y_gripping = hamacher_product(right_gripping, left_gripping);

        // x-z distances: Python zeroes y by adding `[0, -y, 0]`, which leaves an exact 0.
        let tcp_xz = [tcp[0] + 0.0, tcp[1] + -tcp[1], tcp[2] + 0.0];
        let obj_position_x_z = [obj_pos[0] + 0.0, obj_pos[1] + -obj_pos[1], obj_pos[2] + 0.0];
        let tcp_obj_norm_x_z = norm3(sub3(tcp_xz, obj_position_x_z));
        let obj_init = base.obj_init_pos;
        let init_tcp = base.init_tcp;
        let init_obj_x_z = [
            obj_init[0] + 0.0,
            obj_init[1] + -obj_init[1],
            obj_init[2] + 0.0,
        ];
        let init_tcp_x_z = [
            init_tcp[0] + 0.0,
            init_tcp[1] + -init_tcp[1],
            init_tcp[2] + 0.0,
        ];
        let tcp_obj_x_z_margin = norm3(sub3(init_obj_x_z, init_tcp_x_z)) - x_z_success_margin;
        let x_z_caging = tolerance(
            tcp_obj_norm_x_z,
            (0.0, x_z_success_margin),
            tcp_obj_x_z_margin,
            Sigmoid::LongTail,
        );

        // Python computes `gripper_closed = min(max(0, action[-1]), 1)` only to assert on it.
        let caging = hamacher_product(y_caging, x_z_caging);
        let gripping = if caging > 0.95 { y_gripping } else { 0.0 };
        (caging + gripping) / 2.0
    }

    /// Python `compute_reward` (v2).
    fn compute_reward(
        &self,
        base: &SawyerBase,
        _action: &[f64; ACTION_DIM],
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
        let object_grasped = self.gripper_caging_reward(base, obj, OBJ_RADIUS);

        let mut reward = hamacher_product(object_grasped, in_place);

        if tcp_to_obj < 0.01
            && (0.0 < tcp_opened && tcp_opened < 0.55)
            && target_to_obj_init - target_to_obj > 0.01
        {
            reward += 1.0 + 5.0 * in_place;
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

impl Task for SawyerPushBackEnvV3 {
    fn spec(&self) -> &'static TaskSpec {
        &SPEC
    }

    fn reset_model(&mut self, base: &mut SawyerBase) -> Result<(), MetaWorldError> {
        base.reset_hand();
        // Only the height of this survives: the block geom's z after the hand reset.
        let obj_init_pos = self.adjust_init_obj_pos(base, INIT_OBJ_POS);
        let mut goal_pos = base.state_rand_vec()?;
        // `_target_pos = [goal_pos[-3], goal_pos[-2], obj_init_pos[-1]]`, recomputed in the
        // loop; only its xy is tested.
        while norm2([goal_pos[0] - goal_pos[3], goal_pos[1] - goal_pos[4]]) < 0.15 {
            goal_pos = base.state_rand_vec()?;
        }
        base.target_pos = [goal_pos[3], goal_pos[4], obj_init_pos[2]];
        base.obj_init_pos = [goal_pos[0], goal_pos[1], obj_init_pos[2]];

        base.set_obj_xyz(base.obj_init_pos);
        base.set_model_site_pos(self.goal_site, base.target_pos);
        // `liftThresh`, `objHeight`, `heightTarget`, `maxReachDist`, `maxPushDist` and
        // `maxPlacingDist` only serve the v1 reward.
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
            success: f64::from(r.target_to_obj <= 0.07),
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

#[cfg(test)]
mod tests {
    use crate::tasks::pinned::check_scripted_episode;

    /// Python reference values (metaworld 3.1.1, MuJoCo 3.17, the `reset_mocap_welds` patch of
    /// tests/parity/parity.py): `env._last_rand_vec = RAND_VEC` frozen, `env.reset()`, then
    /// `env.step(policy.get_action(obs).astype(np.float64))` with the scripted policy; the
    /// reward and info after steps 1, 60 and the first success (80).
    const RAND_VEC: [f64; 6] = [-0.03, 0.83, 0.02, 0.02, 0.66, 0.02];
    const PY_RESET_OBS: [f64; 39] = [
        0.004739823634976289,
        0.6013941794814435,
        0.19510771686352352,
        1.0,
        -0.03,
        0.83,
        0.019968025349154553,
        0.0,
        0.0,
        0.0,
        1.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.004739823634976289,
        0.6013941794814435,
        0.19510771686352352,
        1.0,
        -0.03,
        0.83,
        0.019968025349154553,
        0.0,
        0.0,
        0.0,
        1.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.02,
        0.66,
        0.019968025349154553,
    ];
    /// (step, reward, info as success, near_object, grasp_success, grasp_reward,
    /// in_place_reward, obj_to_target, unscaled_reward)
    const PY_STEPS: [(usize, f64, [f64; 7]); 3] = [
        (
            1,
            0.012502371783226931,
            [
                0.0,
                0.0,
                0.0,
                0.013271883312178035,
                0.17738149403261178,
                0.17720045146669344,
                0.012502371783226931,
            ],
        ),
        (
            60,
            0.15067553858483737,
            [
                0.0,
                1.0,
                0.0,
                0.5001974126249075,
                0.17738149403261178,
                0.17720045146669344,
                0.15067553858483737,
            ],
        ),
        (
            80,
            0.4359681252412128,
            [
                1.0,
                1.0,
                0.0,
                0.44619977273107037,
                0.9500311525116405,
                0.06354641300906504,
                0.4359681252412128,
            ],
        ),
    ];
    const FIRST_SUCCESS: usize = 80;

    #[test]
    fn scripted_episode_matches_python() {
        check_scripted_episode(
            "push-back-v3",
            &RAND_VEC,
            &PY_RESET_OBS,
            &PY_STEPS,
            FIRST_SUCCESS,
        );
    }
}
