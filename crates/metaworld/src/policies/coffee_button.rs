//! `metaworld/policies/sawyer_coffee_button_v3_policy.py`.

use super::{
    ACTION_DIM, ScriptedPolicy, action, add, assert_fully_parsed, r#move, norm_diff, xyz, xz,
};

/// Lines up with the coffee machine's button in x-z, then presses it along +y.
pub struct SawyerCoffeeButtonV3Policy;

/// `SawyerCoffeeButtonV3Policy._parse_obs`, keeping the fields the policy reads.
struct Obs {
    hand_pos: [f64; 3],
    button_pos: [f64; 3],
}

fn parse_obs(obs: &[f64]) -> Obs {
    assert_fully_parsed(obs);
    Obs {
        hand_pos: xyz(obs, 0),
        button_pos: xyz(obs, 4),
    }
}

impl ScriptedPolicy for SawyerCoffeeButtonV3Policy {
    fn task(&self) -> &'static str {
        "coffee-button-v3"
    }

    /// `SawyerCoffeeButtonV3Policy.get_action`.
    fn raw_action(&self, obs: &[f64]) -> [f64; ACTION_DIM] {
        let o_d = parse_obs(obs);
        action(r#move(o_d.hand_pos, desired_pos(&o_d), 10.0), -1.0)
    }
}

/// `SawyerCoffeeButtonV3Policy._desired_pos`.
fn desired_pos(o_d: &Obs) -> [f64; 3] {
    let pos_curr = o_d.hand_pos;
    let pos_button = add(o_d.button_pos, [0.0, 0.0, -0.07]);

    if norm_diff(xz(pos_curr), xz(pos_button)) > 0.02 {
        [pos_button[0], pos_curr[1], pos_button[2]]
    } else {
        add(pos_button, [0.0, 0.2, 0.0])
    }
}
