//! `metaworld/policies/sawyer_drawer_close_v3_policy.py`.

use super::{ACTION_DIM, ScriptedPolicy, action, add, assert_fully_parsed, r#move, xyz};

/// Comes over the open drawer from above and in front, then pushes it shut.
pub struct SawyerDrawerCloseV3Policy;

/// `SawyerDrawerCloseV3Policy._parse_obs`, keeping the fields the policy reads.
struct Obs {
    hand_pos: [f64; 3],
    drwr_pos: [f64; 3],
}

fn parse_obs(obs: &[f64]) -> Obs {
    assert_fully_parsed(obs);
    Obs {
        hand_pos: xyz(obs, 0),
        drwr_pos: xyz(obs, 4),
    }
}

impl ScriptedPolicy for SawyerDrawerCloseV3Policy {
    fn task(&self) -> &'static str {
        "drawer-close-v3"
    }

    /// `SawyerDrawerCloseV3Policy.get_action`.
    fn raw_action(&self, obs: &[f64]) -> [f64; ACTION_DIM] {
        let o_d = parse_obs(obs);
        action(r#move(o_d.hand_pos, desired_pos(&o_d), 25.0), 1.0)
    }
}

/// `SawyerDrawerCloseV3Policy._desired_pos`.
fn desired_pos(o_d: &Obs) -> [f64; 3] {
    let pos_curr = o_d.hand_pos;
    let pos_drwr = add(o_d.drwr_pos, [0.0, 0.0, -0.02]);

    // Further forward than the handle: rise quickly, then come to its front edge, high up.
    if pos_curr[1] > pos_drwr[1] {
        if pos_curr[2] < pos_drwr[2] + 0.23 {
            [pos_curr[0], pos_curr[1], pos_drwr[2] + 0.5]
        } else {
            add(pos_drwr, [0.0, -0.075, 0.23])
        }
    // Drop down to the handle.
    } else if (pos_curr[2] - pos_drwr[2]).abs() > 0.04 {
        add(pos_drwr, [0.0, -0.075, 0.0])
    // Push toward the handle's centroid.
    } else {
        pos_drwr
    }
}
