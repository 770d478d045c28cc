//! Port of `metaworld/envs/sawyer_coffee_button_v3.py` (`SawyerCoffeeButtonEnvV3`): push the
//! button of a coffee machine.

use crate::error::MetaWorldError;
use crate::reward_utils::{Sigmoid, hamacher_product, tolerance};
use crate::sawyer_xyz_env::{
    ACTION_DIM, Info, ModelNames, OBS_DIM, Quat, SawyerBase, Task, TaskSpec, Vec3, norm3, sub3,
};

/// `self.max_dist`: how far the button travels.
const MAX_DIST: f64 = 0.03;
/// `obj_low`/`obj_high`: the coffee machine's position bounds.
const OBJ_LOW: Vec3 = [-0.1, 0.8, -0.001];
const OBJ_HIGH: Vec3 = [0.1, 0.9, 0.001];

pub const SPEC: TaskSpec = TaskSpec {
    name: "coffee-button-v3",
    xml: "sawyer_xyz/sawyer_coffee.xml",
    hand_low: [-0.5, 0.4, 0.05],
    hand_high: [0.5, 1.0, 0.5],
    hand_init_pos: [0.0, 0.4, 0.2],
    random_reset_low: &OBJ_LOW,
    random_reset_high: &OBJ_HIGH,
    // `obj_low + np.array([-0.001, -0.22 + self.max_dist, 0.299])`, and likewise high.
    goal_low: [
        OBJ_LOW[0] + -0.001,
        OBJ_LOW[1] + (-0.22 + MAX_DIST),
        OBJ_LOW[2] + 0.299,
    ],
    goal_high: [
        OBJ_HIGH[0] + 0.001,
        OBJ_HIGH[1] + (-0.22 + MAX_DIST),
        OBJ_HIGH[2] + 0.301,
    ],
    ..TaskSpec::BASE
};

pub struct SawyerCoffeeButtonEnvV3 {
    machine_body: usize,
    button_start_site: usize,
}

/// `compute_reward`'s outputs.
struct Reward {
    reward: f64,
    tcp_to_obj: f64,
    tcp_open: f64,
    obj_to_target: f64,
    near_button: f64,
    button_pressed: f64,
}

impl SawyerCoffeeButtonEnvV3 {
    pub fn build(names: &ModelNames) -> Result<Box<dyn Task>, MetaWorldError> {
        Ok(Box::new(Self {
            machine_body: names.body("coffee_machine")?,
            button_start_site: names.site("buttonStart")?,
        }))
    }

    /// The task's own `_set_obj_xyz(pos)`: it writes qpos[0:3], which in this model is the
    /// mug's free joint (the mug comes before the arm), and zeroes qvel[9:15] as the base
    /// version does.
    fn set_obj_xyz(base: &mut SawyerBase, pos: Vec3) {
        base.set_state(|qpos, qvel| {
            qpos[0..3].copy_from_slice(&pos);
            qvel[9..15].fill(0.0);
        });
    }

    /// Python `compute_reward` (v2).
    fn compute_reward(&self, base: &SawyerBase, obs: &[f64; OBS_DIM]) -> Reward {
        let obj = [obs[4], obs[5], obs[6]];
        let tcp = base.tcp_center();

        let tcp_to_obj = norm3(sub3(obj, tcp));
        let tcp_to_obj_init = norm3(sub3(obj, base.init_tcp));
        let obj_to_target = (base.target_pos[1] - obj[1]).abs();

        let tcp_closed = obs[3].max(0.0);
        let near_button = tolerance(tcp_to_obj, (0.0, 0.05), tcp_to_obj_init, Sigmoid::LongTail);
        let button_pressed = tolerance(obj_to_target, (0.0, 0.005), MAX_DIST, Sigmoid::LongTail);

        let mut reward = 2.0 * hamacher_product(tcp_closed, near_button);
        if tcp_to_obj <= 0.05 {
            reward += 8.0 * button_pressed;
        }
        Reward {
            reward,
            tcp_to_obj,
            tcp_open: obs[3],
            obj_to_target,
            near_button,
            button_pressed,
        }
    }
}

impl Task for SawyerCoffeeButtonEnvV3 {
    fn spec(&self) -> &'static TaskSpec {
        &SPEC
    }

    fn reset_model(&mut self, base: &mut SawyerBase) -> Result<(), MetaWorldError> {
        // Python's first `reset_model` run (before `mj_resetData`) has already moved the
        // machine when the second one simulates the hand reset; do the same.
        let rand_vec = base.state_rand_vec()?;
        let obj_init_pos = [rand_vec[0], rand_vec[1], rand_vec[2]];
        base.set_model_body_pos(self.machine_body, obj_init_pos);

        base.reset_hand();

        base.obj_init_pos = obj_init_pos;
        base.set_model_body_pos(self.machine_body, obj_init_pos);

        let pos_mug = [
            obj_init_pos[0] + 0.0,
            obj_init_pos[1] + -0.22,
            obj_init_pos[2] + 0.0,
        ];
        Self::set_obj_xyz(base, pos_mug);

        let pos_button = [
            obj_init_pos[0] + 0.0,
            obj_init_pos[1] + -0.22,
            obj_init_pos[2] + 0.3,
        ];
        base.target_pos = [
            pos_button[0] + 0.0,
            pos_button[1] + MAX_DIST,
            pos_button[2] + 0.0,
        ];
        // `maxDist` serves only the v1 reward.
        Ok(())
    }

    fn get_pos_objects(&self, base: &SawyerBase, pos: &mut [Vec3]) {
        pos[0] = base.get_site_pos(self.button_start_site);
    }

    fn get_quat_objects(&self, _base: &SawyerBase, quat: &mut [Quat]) {
        quat[0] = [1.0, 0.0, 0.0, 0.0];
    }

    fn evaluate_state(
        &mut self,
        base: &mut SawyerBase,
        obs: &[f64; OBS_DIM],
        _action: &[f64; ACTION_DIM],
    ) -> (f64, Info) {
        let r = self.compute_reward(base, obs);
        let info = Info {
            success: f64::from(r.obj_to_target <= 0.02),
            near_object: f64::from(r.tcp_to_obj <= 0.05),
            grasp_success: f64::from(r.tcp_open > 0.0),
            grasp_reward: r.near_button,
            in_place_reward: r.button_pressed,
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
    /// reward and info after steps 1 and the first success (36).
    const RAND_VEC: [f64; 3] = [0.05, 0.85, 0.0];
    const PY_RESET_OBS: [f64; 39] = [
        0.004836735954382988,
        0.40023321323139055,
        0.19566897219343954,
        1.0,
        0.05,
        0.63,
        0.3,
        1.0,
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
        0.004836735954382988,
        0.40023321323139055,
        0.19566897219343954,
        1.0,
        0.05,
        0.63,
        0.3,
        1.0,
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
        0.66,
        0.3,
    ];
    /// (step, reward, info as success, near_object, grasp_success, grasp_reward,
    /// in_place_reward, obj_to_target, unscaled_reward)
    const PY_STEPS: [(usize, f64, [f64; 7]); 2] = [
        (
            1,
            0.28246869570603467,
            [
                0.0,
                0.0,
                1.0,
                0.14123434785301733,
                0.13793103448275837,
                0.030000000000000027,
                0.28246869570603467,
            ],
        ),
        (
            36,
            1.241092842933742,
            [
                1.0,
                0.0,
                1.0,
                0.620546421466871,
                0.3122562866024607,
                0.01984081390290038,
                1.241092842933742,
            ],
        ),
    ];
    const FIRST_SUCCESS: usize = 36;

    #[test]
    fn scripted_episode_matches_python() {
        check_scripted_episode(
            "coffee-button-v3",
            &RAND_VEC,
            &PY_RESET_OBS,
            &PY_STEPS,
            FIRST_SUCCESS,
        );
    }
}
