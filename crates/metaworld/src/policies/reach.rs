//! `metaworld/policies/sawyer_reach_v3_policy.py`.

use super::{ACTION_DIM, ScriptedPolicy, action, assert_fully_parsed, r#move, xyz};

/// Moves the hand straight to the goal, gripper open.
pub struct SawyerReachV3Policy;

/// `SawyerReachV3Policy._parse_obs`, keeping the fields the policy reads.
struct Obs {
    hand_pos: [f64; 3],
    goal_pos: [f64; 3],
}

fn parse_obs(obs: &[f64]) -> Obs {
    assert_fully_parsed(obs);
    Obs {
        hand_pos: xyz(obs, 0),
        goal_pos: xyz(obs, 36),
    }
}

impl ScriptedPolicy for SawyerReachV3Policy {
    fn task(&self) -> &'static str {
        "reach-v3"
    }

    /// `SawyerReachV3Policy.get_action`.
    fn raw_action(&self, obs: &[f64]) -> [f64; ACTION_DIM] {
        let o_d = parse_obs(obs);
        action(r#move(o_d.hand_pos, o_d.goal_pos, 5.0), 0.0)
    }
}
