//! A 2-D point that must reach a random goal: small enough that SAC solves it in a few
//! thousand steps on one core, so learning tests run in seconds without MuJoCo.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{EnvError, Environment, Step, check_action};

/// Point-mass reaching task.
///
/// Observation `[x, y, goal_x, goal_y]` in `[-1, 1]^4`; action `[dx, dy]` in `[-1, 1]^2`,
/// moving the point by `0.1 * action` (clamped to the arena). Reward is the negative
/// distance to the goal; success is being within [`PointReach::SUCCESS_RADIUS`].
#[derive(Debug, Clone)]
pub struct PointReach {
    pos: [f64; 2],
    goal: [f64; 2],
    steps: usize,
    max_steps: usize,
    done: bool,
    rng: ChaCha8Rng,
}

impl PointReach {
    pub const SUCCESS_RADIUS: f64 = 0.05;
    pub const STEP_SCALE: f64 = 0.1;

    pub fn new(seed: u64) -> Self {
        Self::with_horizon(seed, 50)
    }

    pub fn with_horizon(seed: u64, max_steps: usize) -> Self {
        Self {
            pos: [0.0; 2],
            goal: [0.0; 2],
            steps: 0,
            max_steps,
            done: true,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// The current goal, e.g. for an oracle source policy in tests.
    pub fn goal(&self) -> [f64; 2] {
        self.goal
    }

    fn obs(&self) -> Vec<f64> {
        vec![self.pos[0], self.pos[1], self.goal[0], self.goal[1]]
    }

    fn distance(&self) -> f64 {
        ((self.pos[0] - self.goal[0]).powi(2) + (self.pos[1] - self.goal[1]).powi(2)).sqrt()
    }
}

impl Environment for PointReach {
    fn name(&self) -> &str {
        "point-reach"
    }
    fn obs_dim(&self) -> usize {
        4
    }
    fn action_dim(&self) -> usize {
        2
    }
    fn max_episode_steps(&self) -> usize {
        self.max_steps
    }
    fn seed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }
    fn reset(&mut self) -> Result<Vec<f64>, EnvError> {
        for i in 0..2 {
            self.pos[i] = self.rng.random_range(-1.0..1.0);
            self.goal[i] = self.rng.random_range(-1.0..1.0);
        }
        self.steps = 0;
        self.done = false;
        Ok(self.obs())
    }
    fn step(&mut self, action: &[f64]) -> Result<Step, EnvError> {
        check_action(action, 2)?;
        if self.done {
            return Err(EnvError::EpisodeOver);
        }
        for (p, a) in self.pos.iter_mut().zip(action) {
            *p = (*p + Self::STEP_SCALE * a.clamp(-1.0, 1.0)).clamp(-1.0, 1.0);
        }
        self.steps += 1;
        let distance = self.distance();
        let truncated = self.steps >= self.max_steps;
        self.done = truncated;
        Ok(Step {
            obs: self.obs(),
            reward: -distance,
            terminated: false,
            truncated,
            success: distance < Self::SUCCESS_RADIUS,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moving_straight_to_the_goal_succeeds() {
        let mut env = PointReach::new(3);
        let mut obs = env.reset().unwrap();
        let mut succeeded = false;
        for _ in 0..env.max_episode_steps() {
            let d = [obs[2] - obs[0], obs[3] - obs[1]];
            let a: Vec<f64> = d
                .iter()
                .map(|x| (x / PointReach::STEP_SCALE).clamp(-1.0, 1.0))
                .collect();
            let step = env.step(&a).unwrap();
            succeeded |= step.success;
            obs = step.obs;
            if step.truncated {
                break;
            }
        }
        assert!(succeeded);
    }

    #[test]
    fn bad_actions_are_refused_with_the_offending_value() {
        let mut env = PointReach::new(0);
        env.reset().unwrap();
        assert!(matches!(
            env.step(&[0.0]),
            Err(EnvError::ActionLength {
                expected: 2,
                got: 1
            })
        ));
        let err = env.step(&[0.0, f64::NAN]).unwrap_err();
        assert!(err.to_string().contains("action value 1 is NaN"), "{err}");
    }

    #[test]
    fn same_seed_same_episodes() {
        let (mut a, mut b) = (PointReach::new(7), PointReach::new(7));
        assert_eq!(a.reset().unwrap(), b.reset().unwrap());
        let mut c = PointReach::new(8);
        assert_ne!(a.reset().unwrap(), c.reset().unwrap());
    }

    #[test]
    fn episode_truncates_at_the_horizon() {
        let mut env = PointReach::with_horizon(0, 3);
        env.reset().unwrap();
        assert!(!env.step(&[0.0, 0.0]).unwrap().truncated);
        assert!(!env.step(&[0.0, 0.0]).unwrap().truncated);
        assert!(env.step(&[0.0, 0.0]).unwrap().truncated);
        assert!(matches!(env.step(&[0.0, 0.0]), Err(EnvError::EpisodeOver)));
    }
}
