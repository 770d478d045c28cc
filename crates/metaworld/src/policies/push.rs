//! `metaworld/policies/sawyer_push_v3_policy.py`.

use super::{
    ACTION_DIM, ScriptedPolicy, action, add, assert_fully_parsed, r#move, norm_diff, xy, xyz,
};

/// Hovers over the puck, drops onto it, closes partly and pushes it to the goal.
pub struct SawyerPushV3Policy;

/// `SawyerPushV3Policy._parse_obs`, keeping the fields the policy reads.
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

impl ScriptedPolicy for SawyerPushV3Policy {
    fn task(&self) -> &'static str {
        "push-v3"
    }

    /// `SawyerPushV3Policy.get_action`.
    fn raw_action(&self, obs: &[f64]) -> [f64; ACTION_DIM] {
        let o_d = parse_obs(obs);
        action(
            r#move(o_d.hand_pos, desired_pos(&o_d), 10.0),
            grab_effort(&o_d),
        )
    }
}

/// `SawyerPushV3Policy._desired_pos`.
fn desired_pos(o_d: &Obs) -> [f64; 3] {
    let pos_curr = o_d.hand_pos;
    let pos_puck = add(o_d.puck_pos, [-0.005, 0.0, 0.0]);
    let pos_goal = o_d.goal_pos;

    // Far from the puck in XY: go above it.
    if norm_diff(xy(pos_curr), xy(pos_puck)) > 0.02 {
        add(pos_puck, [0.0, 0.0, 0.2])
    // Above it: drop down onto it.
    } else if (pos_curr[2] - pos_puck[2]).abs() > 0.04 {
        add(pos_puck, [0.0, 0.0, 0.03])
    } else {
        pos_goal
    }
}

/// `SawyerPushV3Policy._grab_effort`: start closing while descending onto the puck.
fn grab_effort(o_d: &Obs) -> f64 {
    let pos_curr = o_d.hand_pos;
    let pos_puck = o_d.puck_pos;

    if norm_diff(xy(pos_curr), xy(pos_puck)) > 0.02 || (pos_curr[2] - pos_puck[2]).abs() > 0.10 {
        0.0
    } else {
        0.6
    }
}
