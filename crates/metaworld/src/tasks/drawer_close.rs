//! Port of `metaworld/envs/sawyer_drawer_close_v3.py` (`SawyerDrawerCloseEnvV3`): push an
//! open drawer shut.

use crate::error::MetaWorldError;
use crate::reward_utils::{Sigmoid, hamacher_product, tolerance};
use crate::sawyer_xyz_env::{
    ACTION_DIM, Info, ModelNames, OBS_DIM, Quat, SawyerBase, Task, TaskSpec, Vec3, norm3, sub3,
};

const HAND_LOW: Vec3 = [-0.5, 0.40, 0.05];
const HAND_HIGH: Vec3 = [0.5, 1.0, 0.5];

pub const SPEC: TaskSpec = TaskSpec {
    name: "drawer-close-v3",
    xml: "sawyer_xyz/sawyer_drawer.xml",
    hand_low: HAND_LOW,
    hand_high: HAND_HIGH,
    // `np.array([0, 0.6, 0.2], dtype=np.float32)`: the mocap is held at the float32 values.
    hand_init_pos: [0.0, 0.6_f32 as f64, 0.2_f32 as f64],
    // Only the drawer's position: `obj_low`/`obj_high`.
    random_reset_low: &[-0.1, 0.9, 0.0],
    random_reset_high: &[0.1, 0.9, 0.0],
    // `goal_low = self.hand_low`, `goal_high = self.hand_high`.
    goal_low: HAND_LOW,
    goal_high: HAND_HIGH,
    ..TaskSpec::BASE
};

/// `self.TARGET_RADIUS`: the base class's 0.05 (the class's own `_TARGET_RADIUS = 0.04` is
/// never read).
const TARGET_RADIUS: f64 = 0.05;
/// `self.maxDist`: how far the drawer starts pulled out.
const MAX_DIST: f64 = 0.15;
/// `_get_pos_objects`' offset from the drawer link to its handle.
const HANDLE_OFFSET: Vec3 = [0.0, -0.16, 0.05];
/// `reset_model`'s offset from the drawer body to the goal (the closed handle).
const GOAL_OFFSET: Vec3 = [0.0, -0.16, 0.09];

pub struct SawyerDrawerCloseEnvV3 {
    drawer_body: usize,
    drawer_link_body: usize,
    goal_site: usize,
}

/// `compute_reward`'s outputs (`tcp_opened` is always 0 and unread).
struct Reward {
    reward: f64,
    tcp_to_obj: f64,
    target_to_obj: f64,
    object_grasped: f64,
    in_place: f64,
}

fn add3(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

impl SawyerDrawerCloseEnvV3 {
    pub fn build(names: &ModelNames) -> Result<Box<dyn Task>, MetaWorldError> {
        Ok(Box::new(Self {
            drawer_body: names.body("drawer")?,
            drawer_link_body: names.body("drawer_link")?,
            goal_site: names.site("goal")?,
        }))
    }

    /// Python `_get_pos_objects`: the handle, offset from the drawer link's frame.
    fn pos_object(&self, base: &SawyerBase) -> Vec3 {
        add3(base.get_body_com(self.drawer_link_body), HANDLE_OFFSET)
    }

    /// The task's `_set_obj_xyz(pos)` override: the drawer's slide joint qpos[9], keeping
    /// the velocities.
    fn set_obj_xyz(&self, base: &mut SawyerBase, pos: f64) {
        base.set_state(|qpos, _qvel| qpos[9] = pos);
    }

    /// Python `compute_reward` (v2).
    fn compute_reward(
        &self,
        base: &SawyerBase,
        action: &[f64; ACTION_DIM],
        obs: &[f64; OBS_DIM],
    ) -> Reward {
        let obj = [obs[4], obs[5], obs[6]];

        let tcp = base.tcp_center();
        let target = base.target_pos;

        let target_to_obj = norm3(sub3(obj, target));
        let target_to_obj_init = norm3(sub3(base.obj_init_pos, target));

        let in_place = tolerance(
            target_to_obj,
            (0.0, TARGET_RADIUS),
            (target_to_obj_init - TARGET_RADIUS).abs(),
            Sigmoid::LongTail,
        );

        let handle_reach_radius = 0.005;
        let tcp_to_obj = norm3(sub3(obj, tcp));
        let tcp_to_obj_init = norm3(sub3(base.obj_init_pos, base.init_tcp));
        let reach = tolerance(
            tcp_to_obj,
            (0.0, handle_reach_radius),
            (tcp_to_obj_init - handle_reach_radius).abs(),
            Sigmoid::Gaussian,
        );
        // Python `min(max(0, action[-1]), 1)`; actions are finite, so `clamp` is the same.
        let gripper_closed = action[3].clamp(0.0, 1.0);

        let reach = hamacher_product(reach, gripper_closed);
        let object_grasped = reach;

        let mut reward = hamacher_product(reach, in_place);
        if target_to_obj <= TARGET_RADIUS + 0.015 {
            reward = 1.0;
        }
        reward *= 10.0;

        Reward {
            reward,
            tcp_to_obj,
            target_to_obj,
            object_grasped,
            in_place,
        }
    }
}

impl Task for SawyerDrawerCloseEnvV3 {
    fn spec(&self) -> &'static TaskSpec {
        &SPEC
    }

    fn reset_model(&mut self, base: &mut SawyerBase) -> Result<(), MetaWorldError> {
        // Python's second `reset_model` run (see `Task::reset_model`) holds the hand with the
        // drawer body where the first run moved it; here it is where the last episode left
        // it. The hand never reaches the drawer then, and checked in Python the whole
        // trajectory is bit for bit the same wherever the drawer stood during this.
        base.reset_hand();

        // Compute nightstand position.
        let rand_vec = base.state_rand_vec()?;
        let obj_init_pos = [rand_vec[0], rand_vec[1], rand_vec[2]];
        // Set mujoco body to computed position.
        base.set_model_body_pos(self.drawer_body, obj_init_pos);
        // Set `_target_pos` to current drawer position (closed).
        base.target_pos = add3(obj_init_pos, GOAL_OFFSET);
        // Pull drawer out all the way and mark its starting position.
        self.set_obj_xyz(base, -MAX_DIST);
        base.obj_init_pos = self.pos_object(base);
        base.set_model_site_pos(self.goal_site, base.target_pos);
        Ok(())
    }

    fn get_pos_objects(&self, base: &SawyerBase, pos: &mut [Vec3]) {
        pos[0] = self.pos_object(base);
    }

    fn get_quat_objects(&self, _base: &SawyerBase, quat: &mut [Quat]) {
        quat[0] = [0.0; 4];
    }

    fn evaluate_state(
        &mut self,
        base: &mut SawyerBase,
        obs: &[f64; OBS_DIM],
        action: &[f64; ACTION_DIM],
    ) -> (f64, Info) {
        let r = self.compute_reward(base, action, obs);
        let info = Info {
            success: f64::from(r.target_to_obj <= TARGET_RADIUS + 0.015),
            near_object: f64::from(r.tcp_to_obj <= 0.01),
            grasp_success: 1.0,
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
    /// reward and info after steps 1, 60 and the first success (78).
    const RAND_VEC: [f64; 3] = [0.05, 0.9, 0.0];
    const PY_RESET_OBS: [f64; 39] = [
        0.004739823634976289,
        0.6013941794814435,
        0.19510771686352352,
        1.0,
        0.05,
        0.58,
        0.14,
        0.0,
        0.0,
        0.0,
        0.0,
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
        0.58,
        0.14,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.05,
        0.74,
        0.09,
    ];
    /// (step, reward, info as success, near_object, grasp_success, grasp_reward,
    /// in_place_reward, obj_to_target, unscaled_reward)
    const PY_STEPS: [(usize, f64, [f64; 7]); 3] = [
        (
            1,
            0.5120359796689369,
            [
                0.0,
                0.0,
                1.0,
                0.09539123231365818,
                0.09953483549497646,
                0.1679355577611684,
                0.5120359796689369,
            ],
        ),
        (
            60,
            0.026543339847777087,
            [
                0.0,
                0.0,
                1.0,
                0.0027048672965613407,
                0.12440229286058772,
                0.15402482025299424,
                0.026543339847777087,
            ],
        ),
        (
            78,
            10.0,
            [
                1.0,
                0.0,
                1.0,
                0.020041861854761905,
                0.873876220512196,
                0.06489609337891661,
                10.0,
            ],
        ),
    ];
    const FIRST_SUCCESS: usize = 78;

    #[test]
    fn scripted_episode_matches_python() {
        check_scripted_episode(
            "drawer-close-v3",
            &RAND_VEC,
            &PY_RESET_OBS,
            &PY_STEPS,
            FIRST_SUCCESS,
        );
    }
}
