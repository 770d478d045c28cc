//! `metaworld/policies/sawyer_peg_insertion_side_v3_policy.py` (task `peg-insert-side-v3`).

use super::{
    ACTION_DIM, ScriptedPolicy, action, add, assert_fully_parsed, r#move, norm_diff, xy, xyz, yz,
};

/// Grasps the peg, lines it up with the hole, then pushes it in along -x.
pub struct SawyerPegInsertionSideV3Policy;

/// `SawyerPegInsertionSideV3Policy._parse_obs`, keeping the fields the policy reads.
struct Obs {
    hand_pos: [f64; 3],
    peg_pos: [f64; 3],
    goal_pos: [f64; 3],
}

fn parse_obs(obs: &[f64]) -> Obs {
    assert_fully_parsed(obs);
    Obs {
        hand_pos: xyz(obs, 0),
        peg_pos: xyz(obs, 4),
        goal_pos: xyz(obs, 36),
    }
}

impl ScriptedPolicy for SawyerPegInsertionSideV3Policy {
    fn task(&self) -> &'static str {
        "peg-insert-side-v3"
    }

    /// `SawyerPegInsertionSideV3Policy.get_action`.
    fn raw_action(&self, obs: &[f64]) -> [f64; ACTION_DIM] {
        let o_d = parse_obs(obs);
        action(
            r#move(o_d.hand_pos, desired_pos(&o_d), 25.0),
            grab_effort(&o_d),
        )
    }
}

/// `SawyerPegInsertionSideV3Policy._desired_pos`.
fn desired_pos(o_d: &Obs) -> [f64; 3] {
    let pos_curr = o_d.hand_pos;
    let pos_peg = o_d.peg_pos;
    // The hole's y comes from the goal; x = -0.35 is the lowest reachable (overshooting is
    // harmless) and z is constant.
    let pos_hole = [-0.35, o_d.goal_pos[1], 0.16];

    if norm_diff(xy(pos_curr), xy(pos_peg)) > 0.04 {
        add(pos_peg, [0.0, 0.0, 0.3])
    } else if (pos_curr[2] - pos_peg[2]).abs() > 0.025 {
        pos_peg
    } else if norm_diff(yz(pos_peg), yz(pos_hole)) > 0.03 {
        add(pos_hole, [0.4, 0.0, 0.0])
    } else {
        pos_hole
    }
}

/// `SawyerPegInsertionSideV3Policy._grab_effort`: open wide until at the peg.
fn grab_effort(o_d: &Obs) -> f64 {
    let pos_curr = o_d.hand_pos;
    let pos_peg = o_d.peg_pos;

    if norm_diff(xy(pos_curr), xy(pos_peg)) > 0.04 || (pos_curr[2] - pos_peg[2]).abs() > 0.15 {
        -1.0
    } else {
        0.6
    }
}
