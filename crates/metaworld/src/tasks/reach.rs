//! Port of `metaworld/envs/sawyer_reach_v3.py` (`SawyerReachEnvV3`): move the gripper to a
//! goal in the air.

use crate::error::MetaWorldError;
use crate::reward_utils::{Sigmoid, tolerance};
use crate::rotation::quat_xyzw_from_matrix;
use crate::sawyer_xyz_env::{
    ACTION_DIM, Info, ModelNames, OBS_DIM, Quat, SawyerBase, Task, TaskSpec, Vec3, norm2, norm3,
    sub3,
};

pub const SPEC: TaskSpec = TaskSpec {
    name: "reach-v3",
    xml: "sawyer_xyz/sawyer_reach_v3.xml",
    hand_low: [-0.5, 0.40, 0.05],
    hand_high: [0.5, 1.0, 0.5],
    hand_init_pos: [0.0, 0.6, 0.2],
    // obj_low + goal_low, obj_high + goal_high
    random_reset_low: &[-0.1, 0.6, 0.02, -0.1, 0.8, 0.05],
    random_reset_high: &[0.1, 0.7, 0.02, 0.1, 0.9, 0.3],
    goal_low: [-0.1, 0.8, 0.05],
    goal_high: [0.1, 0.9, 0.3],
    ..TaskSpec::BASE
};

/// `compute_reward`'s `_TARGET_RADIUS`.
const TARGET_RADIUS: f64 = 0.05;

pub struct SawyerReachEnvV3 {
    obj_body: usize,
    obj_geom: usize,
    goal_site: usize,
}

impl SawyerReachEnvV3 {
    pub fn build(names: &ModelNames) -> Result<Box<dyn Task>, MetaWorldError> {
        Ok(Box::new(Self {
            obj_body: names.body("obj")?,
            obj_geom: names.geom("objGeom")?,
            goal_site: names.site("goal")?,
        }))
    }

    /// Python `compute_reward` (v2): `(reward, tcp_to_target, in_place)`.
    fn compute_reward(&self, base: &SawyerBase) -> (f64, f64, f64) {
        let tcp = base.tcp_center();
        let target = base.target_pos;
        let tcp_to_target = norm3(sub3(tcp, target));
        let in_place_margin = norm3(sub3(base.hand_init_pos, target));
        let in_place = tolerance(
            tcp_to_target,
            (0.0, TARGET_RADIUS),
            in_place_margin,
            Sigmoid::LongTail,
        );
        (10.0 * in_place, tcp_to_target, in_place)
    }
}

impl Task for SawyerReachEnvV3 {
    fn spec(&self) -> &'static TaskSpec {
        &SPEC
    }

    fn reset_model(&mut self, base: &mut SawyerBase) -> Result<(), MetaWorldError> {
        base.reset_hand();
        // Python first sets `_target_pos = self.goal` and `obj_init_pos` from
        // `fix_extreme_obj_pos`; both are overwritten below before anything reads them.
        let mut goal_pos = base.state_rand_vec()?;
        while norm2([goal_pos[0] - goal_pos[3], goal_pos[1] - goal_pos[4]]) < 0.15 {
            goal_pos = base.state_rand_vec()?;
        }
        base.target_pos = [goal_pos[3], goal_pos[4], goal_pos[5]];
        base.obj_init_pos = [goal_pos[0], goal_pos[1], goal_pos[2]];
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
        _obs: &[f64; OBS_DIM],
        _action: &[f64; ACTION_DIM],
    ) -> (f64, Info) {
        let (reward, reach_dist, in_place) = self.compute_reward(base);
        let info = Info {
            success: f64::from(reach_dist <= 0.05),
            near_object: reach_dist,
            grasp_success: 1.0,
            grasp_reward: reach_dist,
            in_place_reward: in_place,
            obj_to_target: reach_dist,
            unscaled_reward: reward,
        };
        (reward, info)
    }
}
