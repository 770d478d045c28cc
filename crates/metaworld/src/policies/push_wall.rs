//! `metaworld/policies/sawyer_push_wall_v3_policy.py`.

use super::{
    ACTION_DIM, ScriptedPolicy, action, add, assert_fully_parsed, r#move, norm_diff, xy, xyz,
};

/// Like push, but steers the object around the wall between it and the goal.
pub struct SawyerPushWallV3Policy;

/// `SawyerPushWallV3Policy._parse_obs`, keeping the fields the policy reads.
struct Obs {
    hand_pos: [f64; 3],
    obj_pos: [f64; 3],
    goal_pos: [f64; 3],
}

fn parse_obs(obs: &[f64]) -> Obs {
    assert_fully_parsed(obs);
    Obs {
        hand_pos: xyz(obs, 0),
        obj_pos: xyz(obs, 4),
        goal_pos: xyz(obs, 36),
    }
}

impl ScriptedPolicy for SawyerPushWallV3Policy {
    fn task(&self) -> &'static str {
        "push-wall-v3"
    }

    /// `SawyerPushWallV3Policy.get_action`.
    fn raw_action(&self, obs: &[f64]) -> [f64; ACTION_DIM] {
        let o_d = parse_obs(obs);
        action(
            r#move(o_d.hand_pos, desired_pos(&o_d), 10.0),
            grab_effort(&o_d),
        )
    }
}

/// `SawyerPushWallV3Policy._desired_pos`.
fn desired_pos(o_d: &Obs) -> [f64; 3] {
    let pos_curr = o_d.hand_pos;
    let pos_obj = add(o_d.obj_pos, [-0.005, 0.0, 0.0]);

    // Far from the object in XY: go above it.
    if norm_diff(xy(pos_curr), xy(pos_obj)) > 0.02 {
        add(pos_obj, [0.0, 0.0, 0.2])
    // Above it: drop down onto it.
    } else if (pos_curr[2] - pos_obj[2]).abs() > 0.04 {
        add(pos_obj, [0.0, 0.0, 0.03])
    // The wall is between the object and the goal: go around it (-x, then +y).
    } else if (-0.1..=0.3).contains(&pos_obj[0]) && (0.65..=0.75).contains(&pos_obj[1]) {
        add(pos_curr, [-1.0, 0.0, 0.0])
    } else if ((-0.15 < pos_obj[0] && pos_obj[0] < 0.05)
        || (0.15 < pos_obj[0] && pos_obj[0] < 0.35))
        && (0.695..=0.755).contains(&pos_obj[1])
    {
        add(pos_curr, [0.0, 1.0, 0.0])
    } else {
        o_d.goal_pos
    }
}

/// `SawyerPushWallV3Policy._grab_effort`: start closing while descending onto the object.
fn grab_effort(o_d: &Obs) -> f64 {
    let pos_curr = o_d.hand_pos;
    let pos_obj = o_d.obj_pos;

    if norm_diff(xy(pos_curr), xy(pos_obj)) > 0.02 || (pos_curr[2] - pos_obj[2]).abs() > 0.1 {
        0.0
    } else {
        0.6
    }
}
