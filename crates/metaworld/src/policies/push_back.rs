//! `metaworld/policies/sawyer_push_back_v3_policy.py`.

use super::{
    ACTION_DIM, ScriptedPolicy, action, add, assert_fully_parsed, r#move, norm_diff, xy, xyz,
};

/// Grasps the puck and drags it back (toward the robot) to the goal.
pub struct SawyerPushBackV3Policy;

/// `SawyerPushBackV3Policy._parse_obs`, keeping the fields the policy reads.
struct Obs {
    hand_pos: [f64; 3],
    puck_pos: [f64; 3],
    goal_pos: [f64; 3],
}

fn parse_obs(obs: &[f64]) -> Obs {
    assert_fully_parsed(obs);
    Obs {
        hand_pos: xyz(obs, 0),
        puck_pos: xyz(obs, 4),
        goal_pos: xyz(obs, 36),
    }
}

impl ScriptedPolicy for SawyerPushBackV3Policy {
    fn task(&self) -> &'static str {
        "push-back-v3"
    }

    /// `SawyerPushBackV3Policy.get_action`.
    fn raw_action(&self, obs: &[f64]) -> [f64; ACTION_DIM] {
        let o_d = parse_obs(obs);
        action(
            r#move(o_d.hand_pos, desired_pos(&o_d), 10.0),
            grab_effort(&o_d),
        )
    }
}

/// `SawyerPushBackV3Policy._desired_pos`.
fn desired_pos(o_d: &Obs) -> [f64; 3] {
    let pos_curr = o_d.hand_pos;
    let pos_puck = o_d.puck_pos;

    // Far from the puck in XY: go above it.
    if norm_diff(xy(pos_curr), xy(pos_puck)) > 0.04 {
        add(pos_puck, [0.0, 0.0, 0.3])
    // Above it: drop down onto it.
    } else if (pos_curr[2] - pos_puck[2]).abs() > 0.055 {
        pos_puck
    // Toward the goal; Python adds the hand's height to the goal's, kept as is.
    } else {
        add(o_d.goal_pos, [0.0, 0.0, pos_curr[2]])
    }
}

/// `SawyerPushBackV3Policy._grab_effort`: close once at the puck.
fn grab_effort(o_d: &Obs) -> f64 {
    let pos_curr = o_d.hand_pos;
    let pos_puck = o_d.puck_pos;

    if norm_diff(xy(pos_curr), xy(pos_puck)) > 0.04 || (pos_curr[2] - pos_puck[2]).abs() > 0.05 {
        0.0
    } else {
        0.9
    }
}
