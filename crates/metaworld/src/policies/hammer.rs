//! `metaworld/policies/sawyer_hammer_v3_policy.py`.

use super::{
    ACTION_DIM, ScriptedPolicy, action, add, assert_fully_parsed, r#move, norm_diff, xy, xyz, xz,
};

/// Grasps the hammer by its handle and swings it, in the x-z plane, into the nail.
pub struct SawyerHammerV3Policy;

/// `SawyerHammerV3Policy._parse_obs`, keeping the fields the policy reads.
struct Obs {
    hand_pos: [f64; 3],
    hammer_pos: [f64; 3],
}

fn parse_obs(obs: &[f64]) -> Obs {
    assert_fully_parsed(obs);
    Obs {
        hand_pos: xyz(obs, 0),
        hammer_pos: xyz(obs, 4),
    }
}

impl ScriptedPolicy for SawyerHammerV3Policy {
    fn task(&self) -> &'static str {
        "hammer-v3"
    }

    /// `SawyerHammerV3Policy.get_action`.
    fn raw_action(&self, obs: &[f64]) -> [f64; ACTION_DIM] {
        let o_d = parse_obs(obs);
        action(
            r#move(o_d.hand_pos, desired_pos(&o_d), 10.0),
            grab_effort(&o_d),
        )
    }
}

/// `SawyerHammerV3Policy._desired_pos`. The nail's position is fixed, not observed.
fn desired_pos(o_d: &Obs) -> [f64; 3] {
    let pos_curr = o_d.hand_pos;
    let pos_puck = add(o_d.hammer_pos, [-0.04, 0.0, -0.01]);
    let pos_goal = add([0.24, 0.71, 0.11], [-0.19, 0.0, 0.05]);

    // Far from the handle in XY: go above it.
    if norm_diff(xy(pos_curr), xy(pos_puck)) > 0.04 {
        add(pos_puck, [0.0, 0.0, 0.1])
    // Above it (and it still lies on the table): drop down onto it.
    } else if (pos_curr[2] - pos_puck[2]).abs() > 0.05 && pos_puck[2] < 0.03 {
        add(pos_puck, [0.0, 0.0, 0.03])
    // Not yet in the nail's x-z position: move there, keeping y.
    } else if norm_diff(xz(pos_curr), xz(pos_goal)) > 0.02 {
        [pos_goal[0], pos_curr[1], pos_goal[2]]
    } else {
        pos_goal
    }
}

/// `SawyerHammerV3Policy._grab_effort`: close while descending onto the handle.
fn grab_effort(o_d: &Obs) -> f64 {
    let pos_curr = o_d.hand_pos;
    let pos_puck = add(o_d.hammer_pos, [-0.04, 0.0, -0.01]);

    if norm_diff(xy(pos_curr), xy(pos_puck)) > 0.04 || (pos_curr[2] - pos_puck[2]).abs() > 0.1 {
        0.0
    } else {
        0.8
    }
}
