//! Port of `metaworld/envs/sawyer_peg_insertion_side_v3.py` (`SawyerPegInsertionSideEnvV3`):
//! pick up a peg and insert it sideways into a hole in a box.

use crate::error::MetaWorldError;
use crate::reward_utils::{Sigmoid, hamacher_product, rect_prism_tolerance, tolerance};
use crate::rotation::quat_xyzw_from_matrix;
use crate::sawyer_xyz_env::{
    ACTION_DIM, CagingDensity, CagingParams, Info, ModelNames, OBS_DIM, Quat, SawyerBase, Task,
    TaskSpec, Vec3, norm2, norm3, sub3,
};

/// `goal_low`/`goal_high` of `__init__`: the box's position bounds (the random reset space's
/// second half).
const BOX_LOW: Vec3 = [-0.35, 0.4, -0.001];
const BOX_HIGH: Vec3 = [-0.25, 0.7, 0.001];
/// From the box's position to the goal (`np.array([0.03, 0.0, 0.13])`).
const GOAL_OFFSET: Vec3 = [0.03, 0.0, 0.13];

pub const SPEC: TaskSpec = TaskSpec {
    name: "peg-insert-side-v3",
    xml: "sawyer_xyz/sawyer_peg_insertion_side.xml",
    hand_low: [-0.5, 0.40, 0.05],
    hand_high: [0.5, 1.0, 0.5],
    hand_init_pos: [0.0, 0.6, 0.2],
    // obj_low + goal_low, obj_high + goal_high.
    random_reset_low: &[0.0, 0.5, 0.02, BOX_LOW[0], BOX_LOW[1], BOX_LOW[2]],
    random_reset_high: &[0.2, 0.7, 0.02, BOX_HIGH[0], BOX_HIGH[1], BOX_HIGH[2]],
    // `goal_space`: the box bounds shifted by the goal offset.
    goal_low: [
        BOX_LOW[0] + GOAL_OFFSET[0],
        BOX_LOW[1] + GOAL_OFFSET[1],
        BOX_LOW[2] + GOAL_OFFSET[2],
    ],
    goal_high: [
        BOX_HIGH[0] + GOAL_OFFSET[0],
        BOX_HIGH[1] + GOAL_OFFSET[1],
        BOX_HIGH[2] + GOAL_OFFSET[2],
    ],
    ..TaskSpec::BASE
};

/// `SawyerPegInsertionSideEnvV3.TARGET_RADIUS`.
const TARGET_RADIUS: f64 = 0.07;

pub struct SawyerPegInsertionSideEnvV3 {
    box_body: usize,
    goal_site: usize,
    peg_grasp_site: usize,
    peg_head_site: usize,
    brc_col_box_1: usize,
    tlc_col_box_1: usize,
    brc_col_box_2: usize,
    tlc_col_box_2: usize,
    /// Python `peg_head_pos_init`.
    peg_head_pos_init: Vec3,
}

/// `compute_reward`'s outputs (Python also returns `collision_boxes` and `ip_orig`, which
/// `evaluate_state` discards).
struct Reward {
    reward: f64,
    tcp_to_obj: f64,
    tcp_opened: f64,
    obj_to_target: f64,
    object_grasped: f64,
    in_place: f64,
}

impl SawyerPegInsertionSideEnvV3 {
    pub fn build(names: &ModelNames) -> Result<Box<dyn Task>, MetaWorldError> {
        Ok(Box::new(Self {
            box_body: names.body("box")?,
            goal_site: names.site("goal")?,
            peg_grasp_site: names.site("pegGrasp")?,
            peg_head_site: names.site("pegHead")?,
            brc_col_box_1: names.site("bottom_right_corner_collision_box_1")?,
            tlc_col_box_1: names.site("top_left_corner_collision_box_1")?,
            brc_col_box_2: names.site("bottom_right_corner_collision_box_2")?,
            tlc_col_box_2: names.site("top_left_corner_collision_box_2")?,
            peg_head_pos_init: [0.0; 3],
        }))
    }

    /// The model edits of `reset_model` for a given box position.
    fn place_box(&self, base: &mut SawyerBase, pos_box: Vec3) -> Vec3 {
        base.set_model_body_pos(self.box_body, pos_box);
        let target = [0, 1, 2].map(|i| pos_box[i] + GOAL_OFFSET[i]);
        base.set_model_site_pos(self.goal_site, target);
        target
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
        let obj_head = base.get_site_pos(self.peg_head_site);
        let tcp_opened = obs[3];
        let target = base.target_pos;
        let tcp_to_obj = norm3(sub3(obj, tcp));
        let scale = [1.0, 2.0, 2.0];
        // Force the agent to pick the peg up, then insert it.
        let head_to_target = sub3(obj_head, target);
        let obj_to_target = norm3([0, 1, 2].map(|i| head_to_target[i] * scale[i]));

        let init_to_target = sub3(self.peg_head_pos_init, target);
        let in_place_margin = norm3([0, 1, 2].map(|i| init_to_target[i] * scale[i]));
        let mut in_place = tolerance(
            obj_to_target,
            (0.0, TARGET_RADIUS),
            in_place_margin,
            Sigmoid::LongTail,
        );
        let brc_col_box_1 = base.get_site_pos(self.brc_col_box_1);
        let tlc_col_box_1 = base.get_site_pos(self.tlc_col_box_1);
        let brc_col_box_2 = base.get_site_pos(self.brc_col_box_2);
        let tlc_col_box_2 = base.get_site_pos(self.tlc_col_box_2);
        let collision_box_bottom_1 =
            rect_prism_tolerance(&obj_head, &brc_col_box_1, &tlc_col_box_1);
        let collision_box_bottom_2 =
            rect_prism_tolerance(&obj_head, &brc_col_box_2, &tlc_col_box_2);
        let collision_boxes = hamacher_product(collision_box_bottom_2, collision_box_bottom_1);
        in_place = hamacher_product(in_place, collision_boxes);

        let pad_success_margin = 0.03;
        let object_reach_radius = 0.01;
        let x_z_margin = 0.005;
        let obj_radius = 0.0075;

        let mut object_grasped = base.gripper_caging_reward(
            action,
            obj,
            CagingParams {
                obj_radius,
                pad_success_thresh: pad_success_margin,
                object_reach_radius,
                xz_thresh: x_z_margin,
                desired_gripper_effort: 1.0,
                density: CagingDensity::High,
            },
        );
        let lifted_in_hand =
            tcp_to_obj < 0.08 && tcp_opened > 0.0 && obj[2] - 0.01 > base.obj_init_pos[2];
        if lifted_in_hand {
            object_grasped = 1.0;
        }
        let in_place_and_object_grasped = hamacher_product(object_grasped, in_place);
        let mut reward = in_place_and_object_grasped;

        if lifted_in_hand {
            reward += 1.0 + 5.0 * in_place;
        }
        if obj_to_target <= 0.07 {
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

impl Task for SawyerPegInsertionSideEnvV3 {
    fn spec(&self) -> &'static TaskSpec {
        &SPEC
    }

    fn reset_model(&mut self, base: &mut SawyerBase) -> Result<(), MetaWorldError> {
        // The placement loop reads no simulation state, so it runs before the hand reset:
        // Python's first `reset_model` run (before `mj_resetData`) has already moved the box
        // there when the second one simulates the hand reset; do the same.
        let mut rand_vec = base.state_rand_vec()?;
        while norm2([rand_vec[0] - rand_vec[3], rand_vec[1] - rand_vec[4]]) < 0.1 {
            rand_vec = base.state_rand_vec()?;
        }
        let pos_peg = [rand_vec[0], rand_vec[1], rand_vec[2]];
        let pos_box = [rand_vec[3], rand_vec[4], rand_vec[5]];
        self.place_box(base, pos_box);

        base.reset_hand();
        base.obj_init_pos = pos_peg;
        self.peg_head_pos_init = base.get_site_pos(self.peg_head_site);
        base.set_obj_xyz(base.obj_init_pos);
        base.target_pos = self.place_box(base, pos_box);
        // `objHeight`, `heightTarget` and `maxPlacingDist` serve only the v1 reward.
        Ok(())
    }

    fn get_pos_objects(&self, base: &SawyerBase, pos: &mut [Vec3]) {
        pos[0] = base.get_site_pos(self.peg_grasp_site);
    }

    fn get_quat_objects(&self, base: &SawyerBase, quat: &mut [Quat]) {
        quat[0] = quat_xyzw_from_matrix(base.site_xmat(self.peg_grasp_site));
    }

    fn evaluate_state(
        &mut self,
        base: &mut SawyerBase,
        obs: &[f64; OBS_DIM],
        action: &[f64; ACTION_DIM],
    ) -> (f64, Info) {
        let r = self.compute_reward(base, action, obs);
        let obj_z = obs[6];
        let grasp_success =
            r.tcp_to_obj < 0.02 && r.tcp_opened > 0.0 && obj_z - 0.01 > base.obj_init_pos[2];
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

#[cfg(test)]
mod tests {
    use crate::tasks::pinned::check_scripted_episode;

    /// Python reference values (metaworld 3.1.1, MuJoCo 3.17, the `reset_mocap_welds` patch of
    /// tests/parity/parity.py): `env._last_rand_vec = RAND_VEC` frozen, `env.reset()`, then
    /// `env.step(policy.get_action(obs).astype(np.float64))` with the scripted policy; the
    /// reward and info after steps 1, 60 and the first success (79).
    const RAND_VEC: [f64; 6] = [0.1, 0.6, 0.02, -0.3, 0.55, 0.0];
    const PY_RESET_OBS: [f64; 39] = [
        0.0047398237114848725,
        0.6013941554408069,
        0.1951077138533845,
        1.0,
        0.13000000195431285,
        0.6,
        0.029999994137059456,
        -1.6890557173066678e-26,
        9.771567242768652e-08,
        -1.245746917955338e-33,
        0.9999999999999952,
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
        0.13000000195431285,
        0.6,
        0.029999994137059456,
        -1.6890557173066678e-26,
        9.771567242768652e-08,
        -1.245746917955338e-33,
        0.9999999999999952,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        -0.27,
        0.55,
        0.13,
    ];
    /// (step, reward, info as success, near_object, grasp_success, grasp_reward,
    /// in_place_reward, obj_to_target, unscaled_reward)
    const PY_STEPS: [(usize, f64, [f64; 7]); 3] = [
        (
            1,
            0.014834646913111172,
            [
                0.0,
                0.0,
                0.0,
                0.01695629796903604,
                0.10599257030273761,
                0.3634727678819312,
                0.014834646913111172,
            ],
        ),
        (
            60,
            2.8932886440439933,
            [
                0.0,
                1.0,
                0.0,
                1.0,
                0.3155481073406656,
                0.2188242253220114,
                2.8932886440439933,
            ],
        ),
        (
            79,
            10.0,
            [1.0, 1.0, 0.0, 1.0, 1.0, 0.06883766089786927, 10.0],
        ),
    ];
    const FIRST_SUCCESS: usize = 79;

    #[test]
    fn scripted_episode_matches_python() {
        check_scripted_episode(
            "peg-insert-side-v3",
            &RAND_VEC,
            &PY_RESET_OBS,
            &PY_STEPS,
            FIRST_SUCCESS,
        );
    }
}
