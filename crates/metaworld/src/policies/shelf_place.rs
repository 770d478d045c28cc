//! `metaworld/policies/sawyer_shelf_place_v3_policy.py`.

use super::{
    ACTION_DIM, ScriptedPolicy, action, add, assert_fully_parsed, r#move, norm_diff, xy, xyz,
};

/// Grasps the block, lines up with the shelf in x, lifts, then slides it forward onto it.
pub struct SawyerShelfPlaceV3Policy;

/// `SawyerShelfPlaceV3Policy._parse_obs`, keeping the fields the policy reads.
struct Obs {
    hand_pos: [f64; 3],
    block_pos: [f64; 3],
    shelf_x: f64,
}

fn parse_obs(obs: &[f64]) -> Obs {
    assert_fully_parsed(obs);
    Obs {
        hand_pos: xyz(obs, 0),
        block_pos: xyz(obs, 4),
        shelf_x: obs[36],
    }
}

impl ScriptedPolicy for SawyerShelfPlaceV3Policy {
    fn task(&self) -> &'static str {
        "shelf-place-v3"
    }

    /// `SawyerShelfPlaceV3Policy.get_action`.
    fn raw_action(&self, obs: &[f64]) -> [f64; ACTION_DIM] {
        let o_d = parse_obs(obs);
        action(
            r#move(o_d.hand_pos, desired_pos(&o_d), 25.0),
            grab_effort(&o_d),
        )
    }
}

/// `SawyerShelfPlaceV3Policy._desired_pos`.
fn desired_pos(o_d: &Obs) -> [f64; 3] {
    let pos_curr = o_d.hand_pos;
    let pos_block = add(o_d.block_pos, [-0.005, 0.0, 0.015]);
    let pos_shelf_x = o_d.shelf_x;

    // Position over the block.
    if norm_diff(xy(pos_curr), xy(pos_block)) > 0.04 {
        add(pos_block, [0.0, 0.0, 0.3])
    // Grab it.
    } else if (pos_curr[2] - pos_block[2]).abs() > 0.04 {
        pos_block
    // Center on the shelf in x.
    } else if (pos_curr[0] - pos_shelf_x).abs() > 0.02 {
        [pos_shelf_x, pos_curr[1], 0.3]
    // Up to the shelf's height.
    } else if pos_curr[2] < 0.30 {
        add(pos_curr, [0.0, 0.0, 0.30])
    // Forward onto the shelf.
    } else {
        add(pos_curr, [0.0, 0.05, 0.0])
    }
}

/// `SawyerShelfPlaceV3Policy._grab_effort`: open wide until at the block.
fn grab_effort(o_d: &Obs) -> f64 {
    let pos_curr = o_d.hand_pos;
    let pos_block = o_d.block_pos;

    if norm_diff(xy(pos_curr), xy(pos_block)) > 0.04 || (pos_curr[2] - pos_block[2]).abs() > 0.15 {
        -1.0
    } else {
        0.7
    }
}
