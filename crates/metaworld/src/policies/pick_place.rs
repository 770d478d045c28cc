//! `metaworld/policies/sawyer_pick_place_v3_policy.py`.

use super::{
    ACTION_DIM, ScriptedPolicy, action, add, assert_fully_parsed, r#move, norm_diff, xy, xyz,
};

/// Hovers over the puck, drops onto it, grasps, waits for the grip, carries it to the goal.
pub struct SawyerPickPlaceV3Policy;

/// `SawyerPickPlaceV3Policy._parse_obs`, keeping the fields the policy reads.
struct Obs {
    hand_pos: [f64; 3],
    gripper_distance_apart: f64,
    puck_pos: [f64; 3],
    goal_pos: [f64; 3],
}

fn parse_obs(obs: &[f64]) -> Obs {
    assert_fully_parsed(obs);
    Obs {
        hand_pos: xyz(obs, 0),
        gripper_distance_apart: obs[3],
        puck_pos: xyz(obs, 4),
        goal_pos: xyz(obs, 36),
    }
}

impl ScriptedPolicy for SawyerPickPlaceV3Policy {
    fn task(&self) -> &'static str {
        "pick-place-v3"
    }

    /// `SawyerPickPlaceV3Policy.get_action`.
    fn raw_action(&self, obs: &[f64]) -> [f64; ACTION_DIM] {
        let o_d = parse_obs(obs);
        action(
            r#move(o_d.hand_pos, desired_pos(&o_d), 10.0),
            grab_effort(&o_d),
        )
    }
}

/// `SawyerPickPlaceV3Policy._desired_pos`.
fn desired_pos(o_d: &Obs) -> [f64; 3] {
    let pos_curr = o_d.hand_pos;
    let pos_puck = add(o_d.puck_pos, [-0.005, 0.0, 0.0]);
    let pos_goal = o_d.goal_pos;
    let gripper_separation = o_d.gripper_distance_apart;

    // Far from the puck in XY: go above it.
    if norm_diff(xy(pos_curr), xy(pos_puck)) > 0.02 {
        add(pos_puck, [0.0, 0.0, 0.1])
    // Above it (and it still rests on the table): drop down onto it.
    } else if (pos_curr[2] - pos_puck[2]).abs() > 0.05 && pos_puck[2] < 0.04 {
        add(pos_puck, [0.0, 0.0, 0.03])
    // Wait for the gripper to close before moving on.
    } else if gripper_separation > 0.73 {
        pos_curr
    } else {
        pos_goal
    }
}

/// `SawyerPickPlaceV3Policy._grab_effort`.
fn grab_effort(o_d: &Obs) -> f64 {
    if norm_diff(o_d.hand_pos, o_d.puck_pos) < 0.07 {
        1.0
    } else {
        0.0
    }
}
