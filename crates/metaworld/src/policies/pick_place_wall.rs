//! `metaworld/policies/sawyer_pick_place_wall_v3_policy.py`.

use super::{
    ACTION_DIM, ScriptedPolicy, action, add, assert_fully_parsed, r#move, norm_diff, xy, xyz,
};

/// Like pick-place, but lifts the puck over the wall before carrying it to the goal.
pub struct SawyerPickPlaceWallV3Policy;

/// `SawyerPickPlaceWallV3Policy._parse_obs`, keeping the fields the policy reads.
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

impl ScriptedPolicy for SawyerPickPlaceWallV3Policy {
    fn task(&self) -> &'static str {
        "pick-place-wall-v3"
    }

    /// `SawyerPickPlaceWallV3Policy.get_action`.
    fn raw_action(&self, obs: &[f64]) -> [f64; ACTION_DIM] {
        let o_d = parse_obs(obs);
        action(
            r#move(o_d.hand_pos, desired_pos(&o_d), 10.0),
            grab_effort(&o_d),
        )
    }
}

/// `SawyerPickPlaceWallV3Policy._desired_pos`.
fn desired_pos(o_d: &Obs) -> [f64; 3] {
    let pos_curr = o_d.hand_pos;
    let pos_puck = add(o_d.puck_pos, [-0.005, 0.0, 0.0]);
    let pos_goal = o_d.goal_pos;
    let over_wall_xy =
        (-0.15..=0.35).contains(&pos_curr[0]) && (0.60..=0.80).contains(&pos_curr[1]);

    // Far from the puck in XY: go above it.
    if norm_diff(xy(pos_curr), xy(pos_puck)) > 0.015 {
        add(pos_puck, [0.0, 0.0, 0.1])
    // Above it (and it still rests on the table): drop down onto it.
    } else if (pos_curr[2] - pos_puck[2]).abs() > 0.04 && pos_puck[2] < 0.03 {
        add(pos_puck, [0.0, 0.0, 0.03])
    // The arm would hit the wall: straight up.
    } else if over_wall_xy && pos_curr[2] < 0.25 {
        add(pos_curr, [0.0, 0.0, 1.0])
    // Toward the goal while staying above the wall.
    } else if over_wall_xy && pos_curr[2] < 0.35 {
        [pos_goal[0], pos_goal[1], pos_curr[2]]
    // Not at the goal's height: move to it.
    } else if (pos_curr[2] - pos_goal[2]).abs() > 0.01 {
        [pos_curr[0], pos_curr[1], pos_goal[2]]
    } else {
        pos_goal
    }
}

/// `SawyerPickPlaceWallV3Policy._grab_effort`: close while descending onto the puck.
fn grab_effort(o_d: &Obs) -> f64 {
    let pos_curr = o_d.hand_pos;
    let pos_puck = o_d.puck_pos;

    if norm_diff(xy(pos_curr), xy(pos_puck)) > 0.015 || (pos_curr[2] - pos_puck[2]).abs() > 0.1 {
        0.0
    } else {
        0.9
    }
}
