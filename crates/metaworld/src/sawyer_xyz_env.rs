//! Port of `metaworld/sawyer_xyz_env.py` (`SawyerMocapBase` + `SawyerXYZEnv`, v3) and the
//! parts of gymnasium's `MujocoEnv` it relies on.
//!
//! [`SawyerBase`] is what the Python base class's `self` offers a task: the MuJoCo state and
//! the helpers (`_reset_hand`, `_set_obj_xyz`, `tcp_center`, `touching_object`,
//! `_gripper_caging_reward`, ...). [`Task`] is what each `envs/sawyer_*_v3.py` subclass
//! overrides. [`SawyerXyzEnv`] is `SawyerXYZEnv.step`/`reset` tying the two together.

use std::path::{Path, PathBuf};

use iob_env::{EnvError, Environment, Step, check_action};
use mujoco_rs::prelude::{MjData, MjModel, MjtEq, MjtObjBase};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::error::MetaWorldError;
use crate::reward_utils::{Sigmoid, hamacher_product, tolerance};
pub use crate::spaces::{ACTION_DIM, OBS_DIM};

/// MuJoCo steps per environment step (`frame_skip=5`).
pub const FRAME_SKIP: usize = 5;
/// Python `SawyerXYZEnv.max_path_length`.
pub const MAX_PATH_LENGTH: usize = 500;
/// Python's `_obs_obj_max_len`: room for two objects' position + quaternion.
const OBS_OBJ_MAX_LEN: usize = 14;
/// One frame of the observation (`_get_curr_obs_combined_no_goal`).
const FRAME_LEN: usize = 4 + OBS_OBJ_MAX_LEN;
/// Objects a task may report (`OBS_OBJ_MAX_LEN / 7`).
pub const MAX_OBJECTS: usize = 2;
/// Python `SawyerXYZEnv._HAND_SPACE`, the bounds the hand part of the observation is clipped to.
const HAND_SPACE_LOW: Vec3 = [-0.525, 0.348, -0.0525];
const HAND_SPACE_HIGH: Vec3 = [0.525, 1.025, 0.7];
/// The mocap orientation every step and hand reset writes (`np.array([1, 0, 1, 0])`,
/// unnormalised, as MuJoCo normalises it itself).
const MOCAP_QUAT: [f64; 4] = [1.0, 0.0, 1.0, 0.0];
/// `reset_mocap_welds`' weld parameters. Python writes these 11 values over the whole
/// `eq_data` row, which fails on MuJoCo 3.17, whose rows have 12; writing the first 11 and
/// leaving the 12th at its compiled default is the agreed reading (and the patch the Python
/// reference gets in the parity harness).
const MOCAP_WELD_EQ_DATA: [f64; 11] = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 5.0];
/// `_reset_hand(steps=50)`.
const RESET_HAND_STEPS: usize = 50;

pub type Vec3 = [f64; 3];
pub type Quat = [f64; 4];
/// The MuJoCo state of one environment; the model is owned because tasks move bodies and
/// sites in it at reset, as Python's `self.model.body(...).pos = ...` does.
pub type Physics = MjData<Box<MjModel>>;

/// The constants a Python task sets in its `__init__` (and the base's defaults).
#[derive(Debug, Clone, Copy)]
pub struct TaskSpec {
    /// Meta-World's name, e.g. `"push-v3"`.
    pub name: &'static str,
    /// The model file relative to `metaworld/assets`, as passed to `full_V3_path_for`.
    pub xml: &'static str,
    pub hand_low: Vec3,
    pub hand_high: Vec3,
    /// `mocap_low`/`mocap_high`; Python defaults them to `hand_low`/`hand_high`.
    pub mocap_low: Option<Vec3>,
    pub mocap_high: Option<Vec3>,
    pub action_scale: f64,
    pub max_path_length: usize,
    /// `init_config["hand_init_pos"]`, where `_reset_hand` holds the mocap.
    pub hand_init_pos: Vec3,
    /// `_random_reset_space.low`/`.high`: the box `rand_vec` is drawn from.
    pub random_reset_low: &'static [f64],
    pub random_reset_high: &'static [f64],
    /// `goal_space`: with the goal observable, the goal part of the observation is clipped to it.
    pub goal_low: Vec3,
    pub goal_high: Vec3,
    /// How many objects `get_pos_objects`/`get_quat_objects` report (1 or 2).
    pub num_objects: usize,
}

impl TaskSpec {
    /// The base class's defaults; tasks override fields with `..TaskSpec::BASE`.
    pub const BASE: TaskSpec = TaskSpec {
        name: "",
        xml: "",
        hand_low: [-0.2, 0.55, 0.05],
        hand_high: [0.2, 0.75, 0.3],
        mocap_low: None,
        mocap_high: None,
        action_scale: 1.0 / 100.0,
        max_path_length: MAX_PATH_LENGTH,
        hand_init_pos: [0.0, 0.6, 0.2],
        random_reset_low: &[],
        random_reset_high: &[],
        goal_low: [0.0; 3],
        goal_high: [0.0; 3],
        num_objects: 1,
    };

    pub fn rand_vec_len(&self) -> usize {
        self.random_reset_low.len()
    }
}

/// The `info` dict of `evaluate_state`; every field a float, as in Python.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Info {
    pub success: f64,
    pub near_object: f64,
    pub grasp_success: f64,
    pub grasp_reward: f64,
    pub in_place_reward: f64,
    pub obj_to_target: f64,
    pub unscaled_reward: f64,
}

/// One Meta-World task: what a Python `Sawyer*EnvV3` subclass overrides.
///
/// Implementations read and move the simulation only through [`SawyerBase`], whose methods
/// carry the Python names, so each method reads like its Python original.
pub trait Task: Send {
    fn spec(&self) -> &'static TaskSpec;

    /// Python `reset_model` (minus its final `_get_obs()`, which the base does). Runs right
    /// after `mj_resetData`. Python's `reset()` also runs `reset_model` once *before*
    /// `mj_resetData`; that run's simulation is wiped and its model edits are redone
    /// identically by the second run (same `rand_vec`), so the port runs it once.
    fn reset_model(&mut self, base: &mut SawyerBase) -> Result<(), MetaWorldError>;

    /// Python `_get_pos_objects`, one position per object (`pos.len() == spec().num_objects`).
    fn get_pos_objects(&self, base: &SawyerBase, pos: &mut [Vec3]);

    /// Python `_get_quat_objects`, one quaternion per object.
    fn get_quat_objects(&self, base: &SawyerBase, quat: &mut [Quat]);

    /// Python `evaluate_state(obs, action)` with `reward_function_version="v2"`: the reward
    /// and the info dict. `obs` is the clipped observation, `action` the raw one.
    fn evaluate_state(
        &mut self,
        base: &mut SawyerBase,
        obs: &[f64; OBS_DIM],
        action: &[f64; ACTION_DIM],
    ) -> (f64, Info);
}

/// Name lookups on a freshly loaded model, for a task's constructor: ids are resolved once
/// so that no step looks a name up.
pub struct ModelNames<'a> {
    model: &'a MjModel,
    xml: &'static str,
}

impl<'a> ModelNames<'a> {
    pub fn model(&self) -> &'a MjModel {
        self.model
    }

    fn lookup(
        &self,
        kind: MjtObjBase,
        kind_name: &'static str,
        name: &str,
    ) -> Result<usize, MetaWorldError> {
        self.model
            .name_to_id(kind, name)
            .ok_or_else(|| MetaWorldError::MissingElement {
                xml: self.xml,
                kind: kind_name,
                name: name.to_owned(),
            })
    }

    pub fn body(&self, name: &str) -> Result<usize, MetaWorldError> {
        self.lookup(MjtObjBase::mjOBJ_BODY, "body", name)
    }

    pub fn geom(&self, name: &str) -> Result<usize, MetaWorldError> {
        self.lookup(MjtObjBase::mjOBJ_GEOM, "geom", name)
    }

    pub fn site(&self, name: &str) -> Result<usize, MetaWorldError> {
        self.lookup(MjtObjBase::mjOBJ_SITE, "site", name)
    }

    pub fn joint(&self, name: &str) -> Result<usize, MetaWorldError> {
        self.lookup(MjtObjBase::mjOBJ_JOINT, "joint", name)
    }
}

/// Ids of the robot parts the base class reads by name.
#[derive(Debug, Clone, Copy)]
struct RobotIds {
    hand: usize,
    /// `body_mocapid[body("mocap").id]`: the row of `mocap_pos` that drives the hand.
    mocap: usize,
    right_claw: usize,
    left_claw: usize,
    left_pad: usize,
    right_pad: usize,
    right_end_effector: usize,
    left_end_effector: usize,
    left_pad_geom: usize,
    right_pad_geom: usize,
}

impl RobotIds {
    fn resolve(names: &ModelNames) -> Result<Self, MetaWorldError> {
        let mocap_body = names.body("mocap")?;
        let mocap = usize::try_from(names.model().body_mocapid()[mocap_body]).map_err(|_| {
            MetaWorldError::MissingElement {
                xml: names.xml,
                kind: "mocap body",
                name: "mocap".into(),
            }
        })?;
        Ok(Self {
            hand: names.body("hand")?,
            mocap,
            right_claw: names.body("rightclaw")?,
            left_claw: names.body("leftclaw")?,
            left_pad: names.body("leftpad")?,
            right_pad: names.body("rightpad")?,
            right_end_effector: names.site("rightEndEffector")?,
            left_end_effector: names.site("leftEndEffector")?,
            left_pad_geom: names.geom("leftpad_geom")?,
            right_pad_geom: names.geom("rightpad_geom")?,
        })
    }
}

/// Where `_get_state_rand_vec` takes its vector from.
#[derive(Debug, Clone)]
enum RandVecSource {
    /// `_freeze_rand_vec = True` with `_last_rand_vec` given; `handed_out` tracks whether
    /// this reset already took it (a second request means the task's placement loop
    /// rejected it).
    Frozen { handed_out: bool },
    /// Draw uniformly from the random reset space, from the env's seeded RNG.
    Random,
}

/// `_gripper_caging_reward`'s `high_density`/`medium_density` flags (Python rejects both at once).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CagingDensity {
    Low,
    High,
    Medium,
}

/// The keyword arguments of `_gripper_caging_reward`.
#[derive(Debug, Clone, Copy)]
pub struct CagingParams {
    pub obj_radius: f64,
    pub pad_success_thresh: f64,
    pub object_reach_radius: f64,
    pub xz_thresh: f64,
    pub desired_gripper_effort: f64,
    pub density: CagingDensity,
}

/// The simulation and the base-class state a task works with (Python's `self` inside
/// `SawyerXYZEnv`).
pub struct SawyerBase {
    physics: Physics,
    spec: &'static TaskSpec,
    robot: RobotIds,
    mocap_low: Vec3,
    mocap_high: Vec3,
    /// Python `hand_init_pos`.
    pub hand_init_pos: Vec3,
    /// Python `_target_pos`: the goal, observed in the last 3 observation values.
    pub target_pos: Vec3,
    /// Python `obj_init_pos`.
    pub obj_init_pos: Vec3,
    /// Python `init_tcp`, set by [`reset_hand`](Self::reset_hand).
    pub init_tcp: Vec3,
    rand_source: RandVecSource,
    last_rand_vec: Vec<f64>,
    rng: ChaCha8Rng,
    /// Whether `mj_forward` has run for the current state. After a step only
    /// `mj_kinematics` runs (see [`SawyerXyzEnv::step_info`]); contact forces and the other
    /// later pipeline stages are computed on demand by [`forward`](Self::forward).
    forward_is_current: bool,
    /// Run the full `mj_forward` after every step as Python does, instead of on demand.
    /// Only for the test that checks both give the same trajectory.
    always_forward: bool,
}

impl SawyerBase {
    /// The MuJoCo model and data, for reading whatever the helpers below do not cover.
    pub fn physics(&self) -> &Physics {
        &self.physics
    }

    pub fn model(&self) -> &MjModel {
        self.physics.model()
    }

    pub fn spec(&self) -> &'static TaskSpec {
        self.spec
    }

    /// Python `get_body_com(name)`: despite the name, the body frame position `xpos`.
    pub fn get_body_com(&self, body: usize) -> Vec3 {
        self.physics.xpos()[body]
    }

    /// Python `_get_site_pos(name)`.
    pub fn get_site_pos(&self, site: usize) -> Vec3 {
        self.physics.site_xpos()[site]
    }

    pub fn geom_xpos(&self, geom: usize) -> Vec3 {
        self.physics.geom_xpos()[geom]
    }

    pub fn geom_xmat(&self, geom: usize) -> &[f64; 9] {
        &self.physics.geom_xmat()[geom]
    }

    pub fn site_xmat(&self, site: usize) -> &[f64; 9] {
        &self.physics.site_xmat()[site]
    }

    pub fn body_xquat(&self, body: usize) -> Quat {
        self.physics.xquat()[body]
    }

    /// Python `get_endeff_pos()`.
    pub fn get_endeff_pos(&self) -> Vec3 {
        self.get_body_com(self.robot.hand)
    }

    /// Python `tcp_center`: midway between the two fingertip sites.
    pub fn tcp_center(&self) -> Vec3 {
        let right = self.get_site_pos(self.robot.right_end_effector);
        let left = self.get_site_pos(self.robot.left_end_effector);
        [0, 1, 2].map(|i| (right[i] + left[i]) / 2.0)
    }

    /// `get_body_com("leftpad")`.
    pub fn left_pad(&self) -> Vec3 {
        self.get_body_com(self.robot.left_pad)
    }

    /// `get_body_com("rightpad")`.
    pub fn right_pad(&self) -> Vec3 {
        self.get_body_com(self.robot.right_pad)
    }

    /// `mj_forward`, if it has not run for the current state yet.
    pub fn forward(&mut self) {
        if !self.forward_is_current {
            self.physics.forward();
            self.forward_is_current = true;
        }
    }

    /// gymnasium `MujocoEnv.set_state(qpos, qvel)`: `edit` changes qpos/qvel in place (Python
    /// copies them out and back), then `mj_forward`.
    pub fn set_state(&mut self, edit: impl FnOnce(&mut [f64], &mut [f64])) {
        // qpos and qvel cannot be borrowed mutably at once; resets only, so a copy is fine.
        let mut qvel = self.physics.qvel().to_vec();
        edit(self.physics.qpos_mut(), &mut qvel);
        self.physics.qvel_mut().copy_from_slice(&qvel);
        self.physics.forward();
        self.forward_is_current = true;
    }

    /// Python `_set_obj_xyz(pos)`: the object's free joint at qpos[9:12], at rest.
    pub fn set_obj_xyz(&mut self, pos: Vec3) {
        self.set_state(|qpos, qvel| {
            qpos[9..12].copy_from_slice(&pos);
            qvel[9..15].fill(0.0);
        });
    }

    /// Python `self.model.site(name).pos = pos` (a model edit; it persists across resets).
    pub fn set_model_site_pos(&mut self, site: usize, pos: Vec3) {
        // SAFETY: only a value in `site_pos` changes; sizes, addresses and the model object
        // itself stay as they are, which is all `model_mut` asks.
        unsafe { self.physics.model_mut() }.site_pos_mut()[site] = pos;
    }

    /// Python `self.model.body(name).pos = pos` (a model edit; it persists across resets).
    pub fn set_model_body_pos(&mut self, body: usize, pos: Vec3) {
        // SAFETY: as in `set_model_site_pos`, a value edit only.
        unsafe { self.physics.model_mut() }.body_pos_mut()[body] = pos;
    }

    /// gymnasium `do_simulation(ctrl, n_frames)`: set the two finger controls and step.
    /// gymnasium then calls `mj_rnePostConstraint`, which only fills `cacc`/`cfrc_*`, read by
    /// nothing here, so it is left out.
    pub fn do_simulation(&mut self, ctrl: [f64; 2], n_frames: usize) {
        self.physics.ctrl_mut().copy_from_slice(&ctrl);
        for _ in 0..n_frames {
            self.physics.step();
        }
        self.forward_is_current = false;
    }

    /// Python `_reset_hand(steps=50)`: hold the mocap at `hand_init_pos` with the gripper
    /// open, then record `init_tcp`. No `mj_forward` follows in Python either, so positions
    /// read right after this are those of the last substep's start, as there.
    pub fn reset_hand(&mut self) {
        let mocap = self.robot.mocap;
        for _ in 0..RESET_HAND_STEPS {
            self.physics.mocap_pos_mut()[mocap] = self.hand_init_pos;
            self.physics.mocap_quat_mut()[mocap] = MOCAP_QUAT;
            self.do_simulation([-1.0, 1.0], FRAME_SKIP);
        }
        self.init_tcp = self.tcp_center();
    }

    /// Python `set_xyz_action(action[:3])`.
    fn set_xyz_action(&mut self, action: &[f64]) {
        let delta = [0, 1, 2].map(|i| action[i].clamp(-1.0, 1.0) * self.spec.action_scale);
        let (low, high) = (self.mocap_low, self.mocap_high);
        for (row, pos) in self.physics.mocap_pos_mut().iter_mut().enumerate() {
            for i in 0..3 {
                pos[i] += delta[i];
                if row == 0 {
                    pos[i] = pos[i].clamp(low[i], high[i]);
                }
            }
        }
        self.physics.mocap_quat_mut().fill(MOCAP_QUAT);
    }

    /// Python `_get_state_rand_vec()`: the frozen `rand_vec` of this reset, or a fresh draw
    /// from the random reset space. With a frozen vector a second request means the task's
    /// placement loop rejected it, where Python would spin forever: that is an error here.
    pub fn state_rand_vec(&mut self) -> Result<Vec<f64>, MetaWorldError> {
        match &mut self.rand_source {
            RandVecSource::Frozen { handed_out } => {
                if *handed_out {
                    return Err(MetaWorldError::RandVecRejected {
                        task: self.spec.name,
                        rand_vec: self.last_rand_vec.clone(),
                    });
                }
                *handed_out = true;
            }
            RandVecSource::Random => {
                // numpy's uniform(low, high): low + (high - low) * U[0, 1).
                let spec = self.spec;
                self.last_rand_vec = spec
                    .random_reset_low
                    .iter()
                    .zip(spec.random_reset_high)
                    .map(|(&low, &high)| low + (high - low) * self.rng.random::<f64>())
                    .collect();
            }
        }
        Ok(self.last_rand_vec.clone())
    }

    /// Python `touching_object(geom_id)`: both finger pads press on the geom (positive summed
    /// normal force over their contacts with it).
    pub fn touching_object(&mut self, object_geom: usize) -> bool {
        self.forward();
        let (left, right) = (
            self.robot.left_pad_geom as i32,
            self.robot.right_pad_geom as i32,
        );
        let object = object_geom as i32;
        // SAFETY: `forward` above ran the constraint stage for the current state.
        let efc_force = unsafe { self.physics.efc_force() };
        let force_on = |pad: i32| -> f64 {
            self.physics
                .contact()
                .iter()
                .filter(|c| {
                    (c.geom1 == pad || c.geom2 == pad) && (c.geom1 == object || c.geom2 == object)
                })
                .map(|c| {
                    // numpy indexing: an excluded contact's efc_address of -1 reads the last
                    // element, as `efc_force[x.efc_address]` does in Python.
                    let index = if c.efc_address < 0 {
                        efc_force.len() as i64 + c.efc_address as i64
                    } else {
                        c.efc_address as i64
                    };
                    usize::try_from(index)
                        .ok()
                        .and_then(|i| efc_force.get(i))
                        .copied()
                        .unwrap_or(0.0)
                })
                .fold(0.0, |sum, f| sum + f)
        };
        0.0 < force_on(left) && 0.0 < force_on(right)
    }

    /// Python `SawyerXYZEnv._gripper_caging_reward` (the base version; pick-place overrides it).
    pub fn gripper_caging_reward(
        &self,
        action: &[f64; ACTION_DIM],
        obj_pos: Vec3,
        p: CagingParams,
    ) -> f64 {
        let left_pad = self.left_pad();
        let right_pad = self.right_pad();
        let obj_init_pos = self.obj_init_pos;

        // Left/right caging (Y axis).
        let pad_y_lr = [left_pad[1], right_pad[1]];
        let pad_to_obj_lr = pad_y_lr.map(|y| (y - obj_pos[1]).abs());
        let pad_to_objinit_lr = pad_y_lr.map(|y| (y - obj_init_pos[1]).abs());
        let caging_lr_margin = pad_to_objinit_lr.map(|d| (d - p.pad_success_thresh).abs());
        let caging_lr = [0, 1].map(|i| {
            tolerance(
                pad_to_obj_lr[i],
                (p.obj_radius, p.pad_success_thresh),
                caging_lr_margin[i],
                Sigmoid::LongTail,
            )
        });
        let caging_y = hamacher_product(caging_lr[0], caging_lr[1]);

        // X-Z caging.
        let tcp = self.tcp_center();
        let caging_xz_margin = norm2([
            obj_init_pos[0] - self.init_tcp[0],
            obj_init_pos[2] - self.init_tcp[2],
        ]) - p.xz_thresh;
        let caging_xz = tolerance(
            norm2([tcp[0] - obj_pos[0], tcp[2] - obj_pos[2]]),
            (0.0, p.xz_thresh),
            caging_xz_margin,
            Sigmoid::LongTail,
        );

        // Closed extent of the gripper: Python's min(max(0, a), effort) / effort.
        let gripper_closed =
            action[3].max(0.0).min(p.desired_gripper_effort) / p.desired_gripper_effort;

        let caging = hamacher_product(caging_y, caging_xz);
        let gripping = if caging > 0.97 { gripper_closed } else { 0.0 };
        let mut caging_and_gripping = hamacher_product(caging, gripping);
        match p.density {
            CagingDensity::Low => {}
            CagingDensity::High => caging_and_gripping = (caging_and_gripping + caging) / 2.0,
            CagingDensity::Medium => {
                let tcp_to_obj = norm3(sub3(obj_pos, tcp));
                let tcp_to_obj_init = norm3(sub3(obj_init_pos, self.init_tcp));
                let reach_margin = (tcp_to_obj_init - p.object_reach_radius).abs();
                let reach = tolerance(
                    tcp_to_obj,
                    (0.0, p.object_reach_radius),
                    reach_margin,
                    Sigmoid::LongTail,
                );
                caging_and_gripping = (caging_and_gripping + reach) / 2.0;
            }
        }
        caging_and_gripping
    }
}

/// `a - b`.
pub fn sub3(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// `np.linalg.norm` of a 3-vector.
pub fn norm3(v: Vec3) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// `np.linalg.norm((a - b) * scaling)`, the wall tasks' distance to their midpoint.
pub fn scaled_dist(a: Vec3, b: Vec3, scaling: Vec3) -> f64 {
    let d = sub3(a, b);
    norm3([d[0] * scaling[0], d[1] * scaling[1], d[2] * scaling[2]])
}

/// `np.linalg.norm` of a 2-vector.
pub fn norm2(v: [f64; 2]) -> f64 {
    (v[0] * v[0] + v[1] * v[1]).sqrt()
}

/// The directory of the `metaworld` Python package whose assets the port loads: the
/// `IOB_METAWORLD_DIR` environment variable at run time, else its value at build time.
pub fn metaworld_dir() -> Option<PathBuf> {
    std::env::var_os("IOB_METAWORLD_DIR")
        .map(PathBuf::from)
        .or_else(|| option_env!("IOB_METAWORLD_DIR").map(PathBuf::from))
}

/// Python `full_V3_path_for(xml)`.
pub fn asset_path(xml: &str) -> Result<PathBuf, MetaWorldError> {
    asset_path_in(&metaworld_dir().ok_or(MetaWorldError::NoAssetDir)?, xml)
}

/// [`asset_path`] under an explicit `metaworld` package directory.
pub fn asset_path_in(metaworld_dir: &Path, xml: &str) -> Result<PathBuf, MetaWorldError> {
    let path = metaworld_dir.join("assets").join(xml);
    if path.is_file() {
        Ok(path)
    } else {
        Err(MetaWorldError::MissingAsset { path })
    }
}

fn load_model(path: &Path) -> Result<MjModel, MetaWorldError> {
    MjModel::from_xml(path).map_err(|err| MetaWorldError::ModelLoad {
        path: path.to_owned(),
        message: err.to_string(),
    })
}

/// Builds a task's [`Task`] object from its loaded model (a registry entry's constructor).
pub type TaskBuilder = fn(&ModelNames) -> Result<Box<dyn Task>, MetaWorldError>;

/// Python `SawyerXYZEnv` with one task, with the goal observable (as the MT benchmarks set
/// `partially_observable=False`).
pub struct SawyerXyzEnv {
    base: SawyerBase,
    task: Box<dyn Task>,
    /// Python `_prev_obs`: the previous frame, stacked into the next observation.
    prev_obs: [f64; FRAME_LEN],
    /// The observation last returned (by a reset or a step).
    obs: [f64; OBS_DIM],
    /// `sawyer_observation_space` bounds that `step` clips to.
    obs_low: [f64; OBS_DIM],
    obs_high: [f64; OBS_DIM],
    curr_path_length: usize,
    /// False until a reset succeeds; a failed reset leaves the episode unusable.
    episode_live: bool,
}

/// What [`SawyerXyzEnv::step_info`] returns besides the observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepInfo {
    pub reward: f64,
    pub truncated: bool,
    pub info: Info,
}

impl SawyerXyzEnv {
    /// Loads `spec.xml` and builds the task: Python's `__init__` (model load,
    /// `reset_mocap_welds`, `mj_forward`). Call a reset before stepping.
    pub fn with_task(spec: &'static TaskSpec, build: TaskBuilder) -> Result<Self, MetaWorldError> {
        let path = asset_path(spec.xml)?;
        let mut model = Box::new(load_model(&path)?);
        reset_mocap_welds(&mut model);
        let names = ModelNames {
            model: &model,
            xml: spec.xml,
        };
        let robot = RobotIds::resolve(&names)?;
        let task = build(&names)?;
        debug_assert_eq!(task.spec().name, spec.name);
        assert!(
            spec.num_objects <= MAX_OBJECTS,
            "{} reports more than {MAX_OBJECTS} objects",
            spec.name
        );
        assert_eq!(
            spec.random_reset_low.len(),
            spec.random_reset_high.len(),
            "{}: reset space bounds",
            spec.name
        );

        let mut physics = MjData::new(model);
        physics.forward();
        let (obs_low, obs_high) = observation_space(spec);
        let base = SawyerBase {
            physics,
            spec,
            robot,
            mocap_low: spec.mocap_low.unwrap_or(spec.hand_low),
            mocap_high: spec.mocap_high.unwrap_or(spec.hand_high),
            hand_init_pos: spec.hand_init_pos,
            target_pos: [0.0; 3],
            obj_init_pos: [0.0; 3],
            init_tcp: [0.0; 3],
            rand_source: RandVecSource::Random,
            last_rand_vec: Vec::new(),
            rng: ChaCha8Rng::seed_from_u64(0),
            forward_is_current: true,
            always_forward: false,
        };
        Ok(Self {
            base,
            task,
            prev_obs: [0.0; FRAME_LEN],
            obs: [0.0; OBS_DIM],
            obs_low,
            obs_high,
            curr_path_length: 0,
            episode_live: false,
        })
    }

    pub fn spec(&self) -> &'static TaskSpec {
        self.base.spec
    }

    /// The observation last returned by a reset or step.
    pub fn obs(&self) -> &[f64; OBS_DIM] {
        &self.obs
    }

    /// Python `_last_rand_vec`: resetting with it reproduces the current episode.
    pub fn last_rand_vec(&self) -> &[f64] {
        &self.base.last_rand_vec
    }

    /// Steps taken in the current episode (Python `curr_path_length`).
    pub fn curr_path_length(&self) -> usize {
        self.curr_path_length
    }

    pub fn base(&self) -> &SawyerBase {
        &self.base
    }

    /// The base, to move the simulation by hand (e.g. [`SawyerBase::set_state`]).
    pub fn base_mut(&mut self) -> &mut SawyerBase {
        &mut self.base
    }

    pub(crate) fn physics_mut(&mut self) -> &mut Physics {
        &mut self.base.physics
    }

    /// Writes an action's mocap target and finger controls as `step` does, without
    /// stepping: for measuring bare physics on the same trajectory.
    pub(crate) fn set_controls(&mut self, action: &[f64; ACTION_DIM]) {
        self.base.set_xyz_action(&action[..3]);
        self.base
            .physics
            .ctrl_mut()
            .copy_from_slice(&[action[3], -action[3]]);
    }

    #[cfg(test)]
    pub(crate) fn set_always_forward(&mut self, on: bool) {
        self.base.always_forward = on;
    }

    /// Starts an episode from an explicit `rand_vec` (Python: `_freeze_rand_vec = True`,
    /// `_last_rand_vec = rand_vec`, then `reset()`), so any episode can be replayed.
    pub fn reset_with_rand_vec(
        &mut self,
        rand_vec: &[f64],
    ) -> Result<&[f64; OBS_DIM], MetaWorldError> {
        let spec = self.base.spec;
        if rand_vec.len() != spec.rand_vec_len() {
            return Err(MetaWorldError::RandVecLength {
                task: spec.name,
                expected: spec.rand_vec_len(),
                got: rand_vec.len(),
            });
        }
        if let Some((index, &value)) = rand_vec.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(MetaWorldError::NonFiniteRandVec { index, value });
        }
        self.base.last_rand_vec = rand_vec.to_vec();
        self.reset_from(RandVecSource::Frozen { handed_out: false })
    }

    /// Starts an episode with object and goal positions drawn from the task's random reset
    /// space by the env's seeded RNG (the random-goal setting).
    pub fn reset_random(&mut self) -> Result<&[f64; OBS_DIM], MetaWorldError> {
        self.reset_from(RandVecSource::Random)
    }

    /// Python `SawyerXYZEnv.reset` + gymnasium `MujocoEnv.reset`.
    fn reset_from(&mut self, source: RandVecSource) -> Result<&[f64; OBS_DIM], MetaWorldError> {
        self.episode_live = false;
        self.curr_path_length = 0;
        self.base.rand_source = source;
        self.base.physics.reset();
        self.base.forward_is_current = false;
        self.task.reset_model(&mut self.base)?;
        let mut obs = self.get_obs();
        // The first observation stacks the current frame twice.
        self.prev_obs.copy_from_slice(&obs[..FRAME_LEN]);
        obs[FRAME_LEN..2 * FRAME_LEN].copy_from_slice(&self.prev_obs);
        self.obs = obs;
        self.episode_live = true;
        Ok(&self.obs)
    }

    /// Python `SawyerXYZEnv.step`; the observation is then [`obs`](Self::obs).
    ///
    /// Actions are f64, and the port matches Python stepped with float64 arrays. (Given a
    /// float32 array, as its float32 action space samples, numpy computes the mocap
    /// displacement `action * action_scale` in float32; that is Python's rounding, not
    /// different dynamics.)
    ///
    /// Python's step ends with `mj_forward`. That call does not change the state the next
    /// step integrates from (MuJoCo keeps the solver warm start in `mj_step`'s integrator,
    /// not in `mj_forward`; checked bit for bit in Python and by a test here), so the port runs
    /// only `mj_kinematics`, which computes every position the observation and rewards read,
    /// and defers the full `mj_forward` until a task reads contacts
    /// ([`SawyerBase::touching_object`]). That keeps the per-step cost at the five `mj_step`s.
    ///
    /// Python's step also has a branch returning the last stable observation after a
    /// simulation exception, but v3 never sets `_did_see_sim_exception`; on divergence
    /// MuJoCo's own `mj_step` resets the data (warning `mjWARN_BADQACC`) and the episode
    /// goes on from there, in both.
    pub fn step_info(&mut self, action: &[f64]) -> Result<StepInfo, EnvError> {
        check_action(action, ACTION_DIM)?;
        if !self.episode_live || self.curr_path_length >= self.base.spec.max_path_length {
            return Err(EnvError::EpisodeOver);
        }
        let action: [f64; ACTION_DIM] = [action[0], action[1], action[2], action[3]];
        self.base.set_xyz_action(&action[..3]);
        self.base.do_simulation([action[3], -action[3]], FRAME_SKIP);
        self.curr_path_length += 1;
        if self.base.always_forward {
            self.base.forward();
        } else {
            self.base.physics.kinematics();
        }
        // Python re-writes the goal site's `xpos` here (`_set_pos_site`), then its `mj_forward`
        // recomputes it from the model, so that write has no effect and is left out.

        let mut obs = self.get_obs();
        for ((o, &low), &high) in obs.iter_mut().zip(&self.obs_low).zip(&self.obs_high) {
            *o = o.clamp(low, high);
        }
        self.obs = obs;
        let (reward, info) = self.task.evaluate_state(&mut self.base, &self.obs, &action);
        let truncated = self.curr_path_length == self.base.spec.max_path_length;
        Ok(StepInfo {
            reward,
            truncated,
            info,
        })
    }

    /// Python `_get_curr_obs_combined_no_goal`.
    fn curr_obs_combined_no_goal(&self) -> [f64; FRAME_LEN] {
        let base = &self.base;
        let mut frame = [0.0; FRAME_LEN];
        frame[..3].copy_from_slice(&base.get_endeff_pos());
        let right = base.get_body_com(base.robot.right_claw);
        let left = base.get_body_com(base.robot.left_claw);
        // The fingers open to about 0.1 m; normalise and clip the small excess MuJoCo allows.
        frame[3] = (norm3(sub3(right, left)) / 0.1).clamp(0.0, 1.0);

        let n = base.spec.num_objects;
        let mut pos = [[0.0; 3]; MAX_OBJECTS];
        let mut quat = [[0.0; 4]; MAX_OBJECTS];
        self.task.get_pos_objects(base, &mut pos[..n]);
        self.task.get_quat_objects(base, &mut quat[..n]);
        for i in 0..n {
            let at = 4 + 7 * i;
            frame[at..at + 3].copy_from_slice(&pos[i]);
            frame[at + 3..at + 7].copy_from_slice(&quat[i]);
        }
        frame
    }

    /// Python `_get_obs`: current frame, previous frame, goal; updates `_prev_obs`.
    fn get_obs(&mut self) -> [f64; OBS_DIM] {
        let curr = self.curr_obs_combined_no_goal();
        let mut obs = [0.0; OBS_DIM];
        obs[..FRAME_LEN].copy_from_slice(&curr);
        obs[FRAME_LEN..2 * FRAME_LEN].copy_from_slice(&self.prev_obs);
        obs[2 * FRAME_LEN..].copy_from_slice(&self.base.target_pos);
        self.prev_obs = curr;
        obs
    }
}

/// Python `reset_mocap_welds` on MuJoCo 3.17 (see [`MOCAP_WELD_EQ_DATA`]).
fn reset_mocap_welds(model: &mut MjModel) {
    if model.ffi().nmocap == 0 {
        return;
    }
    let welds: Vec<usize> = model
        .eq_type()
        .iter()
        .enumerate()
        .filter(|(_, t)| **t == MjtEq::mjEQ_WELD)
        .map(|(i, _)| i)
        .collect();
    // SAFETY: only values of `eq_data` rows change, not their number or any address.
    let eq_data = unsafe { model.eq_data_mut() };
    for i in welds {
        eq_data[i][..MOCAP_WELD_EQ_DATA.len()].copy_from_slice(&MOCAP_WELD_EQ_DATA);
    }
}

/// Python `sawyer_observation_space` with the goal observable.
fn observation_space(spec: &TaskSpec) -> ([f64; OBS_DIM], [f64; OBS_DIM]) {
    let mut low = [f64::NEG_INFINITY; OBS_DIM];
    let mut high = [f64::INFINITY; OBS_DIM];
    for frame in 0..2 {
        let at = frame * FRAME_LEN;
        low[at..at + 3].copy_from_slice(&HAND_SPACE_LOW);
        high[at..at + 3].copy_from_slice(&HAND_SPACE_HIGH);
        low[at + 3] = -1.0;
        high[at + 3] = 1.0;
    }
    low[2 * FRAME_LEN..].copy_from_slice(&spec.goal_low);
    high[2 * FRAME_LEN..].copy_from_slice(&spec.goal_high);
    (low, high)
}

impl Environment for SawyerXyzEnv {
    fn name(&self) -> &str {
        self.base.spec.name
    }

    fn obs_dim(&self) -> usize {
        OBS_DIM
    }

    fn action_dim(&self) -> usize {
        ACTION_DIM
    }

    fn max_episode_steps(&self) -> usize {
        self.base.spec.max_path_length
    }

    fn seed(&mut self, seed: u64) {
        self.base.rng = ChaCha8Rng::seed_from_u64(seed);
    }

    fn reset(&mut self) -> Result<Vec<f64>, EnvError> {
        Ok(self.reset_random()?.to_vec())
    }

    fn step(&mut self, action: &[f64]) -> Result<Step, EnvError> {
        let step = self.step_info(action)?;
        Ok(Step {
            obs: self.obs.to_vec(),
            reward: step.reward,
            terminated: false,
            truncated: step.truncated,
            success: step.info.success > 0.0,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_assets_name_the_file_and_the_fix() {
        let dir = std::env::temp_dir().join("iob-metaworld-no-assets");
        let err = asset_path_in(&dir, "sawyer_xyz/sawyer_push_v3.xml").unwrap_err();
        let message = err.to_string();
        assert!(
            message.contains("sawyer_xyz/sawyer_push_v3.xml") && message.contains("make setup"),
            "{message}"
        );
    }
}
