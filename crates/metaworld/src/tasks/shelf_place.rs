//! Port of `metaworld/envs/sawyer_shelf_place_v3.py` (`SawyerShelfPlaceEnvV3`): pick up a
//! block and place it on a shelf.

use crate::error::MetaWorldError;
use crate::reward_utils::{Sigmoid, hamacher_product, tolerance};
use crate::rotation::quat_xyzw_from_matrix;
use crate::sawyer_xyz_env::{
    ACTION_DIM, CagingDensity, CagingParams, Info, ModelNames, OBS_DIM, Quat, SawyerBase, Task,
    TaskSpec, Vec3, norm2, norm3, sub3,
};

pub const SPEC: TaskSpec = TaskSpec {
    name: "shelf-place-v3",
    xml: "sawyer_xyz/sawyer_shelf_placing.xml",
    hand_low: [-0.5, 0.40, 0.05],
    hand_high: [0.5, 1.0, 0.5],
    // `init_config["hand_init_pos"]` is a float32 array.
    hand_init_pos: [0.0, 0.6_f32 as f64, 0.2_f32 as f64],
    // obj_low + goal_low, obj_high + goal_high.
    random_reset_low: &[-0.1, 0.5, 0.019, -0.1, 0.8, 0.299],
    random_reset_high: &[0.1, 0.6, 0.021, 0.1, 0.9, 0.301],
    goal_low: [-0.1, 0.8, 0.299],
    goal_high: [0.1, 0.9, 0.301],
    ..TaskSpec::BASE
};

/// `init_config["obj_init_pos"]`.
const INIT_OBJ_POS: Vec3 = [0.0, 0.6, 0.02];
/// `compute_reward`'s `_TARGET_RADIUS`.
const TARGET_RADIUS: f64 = 0.05;

pub struct SawyerShelfPlaceEnvV3 {
    obj_body: usize,
    obj_geom: usize,
    shelf_body: usize,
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

impl SawyerShelfPlaceEnvV3 {
    pub fn build(names: &ModelNames) -> Result<Box<dyn Task>, MetaWorldError> {
        Ok(Box::new(Self {
            obj_body: names.body("obj")?,
            obj_geom: names.geom("objGeom")?,
            shelf_body: names.body("shelf")?,
            goal_site: names.site("goal")?,
        }))
    }

    /// Python `adjust_initObjPos`: shifts the configured xy by the offset of the object
    /// body from its geom, at the body's current height.
    fn adjust_init_obj_pos(&self, base: &SawyerBase, orig_init_pos: Vec3) -> Vec3 {
        let obj = base.get_body_com(self.obj_body);
        let geom = base.geom_xpos(self.obj_geom);
        let diff = [obj[0] - geom[0], obj[1] - geom[1]];
        let adjusted_pos = [orig_init_pos[0] + diff[0], orig_init_pos[1] + diff[1]];
        [adjusted_pos[0], adjusted_pos[1], obj[2]]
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

        let mut in_place = tolerance(
            obj_to_target,
            (0.0, TARGET_RADIUS),
            in_place_margin,
            Sigmoid::LongTail,
        );

        let object_grasped = base.gripper_caging_reward(
            action,
            obj,
            CagingParams {
                obj_radius: 0.02,
                pad_success_thresh: 0.05,
                object_reach_radius: 0.01,
                xz_thresh: 0.01,
                desired_gripper_effort: 1.0,
                density: CagingDensity::Low,
            },
        );
        let mut reward = hamacher_product(object_grasped, in_place);

        let below_shelf_top = 0.0 < obj[2] && obj[2] < 0.24;
        let within_shelf_x = target[0] - 0.15 < obj[0] && obj[0] < target[0] + 0.15;
        if below_shelf_top
            && within_shelf_x
            && (target[1] - 3.0 * TARGET_RADIUS) < obj[1]
            && obj[1] < target[1]
        {
            let z_scaling = (0.24 - obj[2]) / 0.24;
            let y_scaling = (obj[1] - (target[1] - 3.0 * TARGET_RADIUS)) / (3.0 * TARGET_RADIUS);
            let bound_loss = hamacher_product(y_scaling, z_scaling);
            in_place = (in_place - bound_loss).clamp(0.0, 1.0);
        }

        if below_shelf_top && within_shelf_x && obj[1] > target[1] {
            in_place = 0.0;
        }

        if tcp_to_obj < 0.025 && tcp_opened > 0.0 && obj[2] - 0.01 > base.obj_init_pos[2] {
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

impl Task for SawyerShelfPlaceEnvV3 {
    fn spec(&self) -> &'static TaskSpec {
        &SPEC
    }

    fn reset_model(&mut self, base: &mut SawyerBase) -> Result<(), MetaWorldError> {
        // The placement loop reads no simulation state, so it runs before the hand reset:
        // Python's first `reset_model` run (before `mj_resetData`) has already moved the
        // shelf there when the second one simulates the hand reset; do the same.
        let mut goal_pos = base.state_rand_vec()?;
        while norm2([goal_pos[0] - goal_pos[3], goal_pos[1] - goal_pos[4]]) < 0.1 {
            goal_pos = base.state_rand_vec()?;
        }
        // `goal_pos - np.array([0, 0, 0, 0, 0, 0.3])`.
        let base_shelf_pos: Vec<f64> = goal_pos
            .iter()
            .zip([0.0, 0.0, 0.0, 0.0, 0.0, 0.3])
            .map(|(g, d)| g - d)
            .collect();
        let shelf_pos = [base_shelf_pos[3], base_shelf_pos[4], base_shelf_pos[5]];
        base.set_model_body_pos(self.shelf_body, shelf_pos);

        base.reset_hand();
        let obj_init_pos = self.adjust_init_obj_pos(base, INIT_OBJ_POS);
        base.obj_init_pos = [base_shelf_pos[0], base_shelf_pos[1], obj_init_pos[2]];

        base.set_model_body_pos(self.shelf_body, shelf_pos);
        base.forward();
        let site = base.model().site_pos()[self.goal_site];
        let shelf = base.model().body_pos()[self.shelf_body];
        base.target_pos = [site[0] + shelf[0], site[1] + shelf[1], site[2] + shelf[2]];

        base.set_obj_xyz(base.obj_init_pos);
        // Python then writes the goal site's `data.xpos` (`_set_pos_site`); nothing reads it
        // before the next step recomputes it from the model, so that write is left out.
        // `liftThresh`, `objHeight`, `heightTarget` and `maxPlacingDist` serve only v1.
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
    /// reward and info after steps 1, 60 and the first success (89).
    const RAND_VEC: [f64; 6] = [0.05, 0.55, 0.02, -0.05, 0.85, 0.3];
    const PY_RESET_OBS: [f64; 39] = [
        0.004739823634976289,
        0.6013941794814435,
        0.19510771686352352,
        1.0,
        0.05,
        0.55,
        0.019968103353004144,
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
        0.05,
        0.55,
        0.019968103353004144,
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
        -0.05,
        0.85,
        0.3,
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
                0.12507185604083199,
                0.4223954003315355,
                0.0,
            ],
        ),
        (
            60,
            2.260138149194084,
            [
                0.0,
                1.0,
                1.0,
                0.0,
                0.2520276298388168,
                0.29255856366877386,
                2.260138149194084,
            ],
        ),
        (
            89,
            6.63975717251596,
            [
                1.0,
                1.0,
                1.0,
                0.6941486685410276,
                0.9900805336260161,
                0.06409310884104645,
                6.63975717251596,
            ],
        ),
    ];
    const FIRST_SUCCESS: usize = 89;

    #[test]
    fn scripted_episode_matches_python() {
        check_scripted_episode(
            "shelf-place-v3",
            &RAND_VEC,
            &PY_RESET_OBS,
            &PY_STEPS,
            FIRST_SUCCESS,
        );
    }
}
