//! V independent copies of one environment, stepped in lock-step by one actor.

use crate::{EnvError, Environment, Step};

/// A vector of environments with independent seeds; a finished episode resets at once, so
/// every `step` returns one transition per environment.
pub struct VecEnv<E: Environment> {
    envs: Vec<E>,
    obs: Vec<Vec<f64>>,
}

/// One environment's transition from [`VecEnv::step`].
#[derive(Debug, Clone)]
pub struct VecStep {
    /// The step as the environment returned it (its `obs` is the true next observation).
    pub step: Step,
    /// The observation the next action acts on: `step.obs`, or the reset one after an end.
    pub next_obs: Vec<f64>,
}

impl<E: Environment> VecEnv<E> {
    /// Seeds environment `i` with `seed + i` and resets them all.
    pub fn new(mut envs: Vec<E>, seed: u64) -> Result<Self, EnvError> {
        assert!(!envs.is_empty(), "VecEnv needs at least one environment");
        let mut obs = Vec::with_capacity(envs.len());
        for (i, env) in envs.iter_mut().enumerate() {
            env.seed(seed.wrapping_add(i as u64));
            obs.push(env.reset()?);
        }
        Ok(Self { envs, obs })
    }

    /// Reseeds environment `i` with `seed + i` and resets them all, exactly as [`VecEnv::new`]
    /// does; trainers call it at checkpoint boundaries so a resumed run sees the same episodes.
    pub fn reseed(&mut self, seed: u64) -> Result<(), EnvError> {
        for (i, (env, obs)) in self.envs.iter_mut().zip(&mut self.obs).enumerate() {
            env.seed(seed.wrapping_add(i as u64));
            *obs = env.reset()?;
        }
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.envs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// The current observation of each environment.
    pub fn observations(&self) -> &[Vec<f64>] {
        &self.obs
    }

    pub fn envs(&self) -> &[E] {
        &self.envs
    }

    /// Steps environment `i` with `actions[i]`; environments whose episode ended are reset.
    pub fn step(&mut self, actions: &[Vec<f64>]) -> Result<Vec<VecStep>, EnvError> {
        if actions.len() != self.envs.len() {
            return Err(EnvError::Other(format!(
                "{} actions for {} environments",
                actions.len(),
                self.envs.len()
            )));
        }
        let mut out = Vec::with_capacity(self.envs.len());
        for ((env, obs), action) in self.envs.iter_mut().zip(&mut self.obs).zip(actions) {
            let step = env.step(action)?;
            let next_obs = if step.terminated || step.truncated {
                env.reset()?
            } else {
                step.obs.clone()
            };
            *obs = next_obs.clone();
            out.push(VecStep { step, next_obs });
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::PointReach;

    #[test]
    fn environments_get_independent_seeds_and_reset_at_the_end() {
        let envs = (0..3).map(|_| PointReach::with_horizon(0, 2)).collect();
        let mut v = VecEnv::new(envs, 10).unwrap();
        let o = v.observations().to_vec();
        assert_ne!(o[0], o[1]);
        let zero = vec![vec![0.0, 0.0]; 3];
        v.step(&zero).unwrap();
        let s = v.step(&zero).unwrap();
        assert!(s.iter().all(|t| t.step.truncated));
        assert_ne!(s[0].next_obs, s[0].step.obs, "reset after truncation");
        assert!(v.step(&zero[..2]).is_err());

        let fresh =
            VecEnv::new((0..3).map(|_| PointReach::with_horizon(0, 2)).collect(), 99).unwrap();
        v.reseed(99).unwrap();
        assert_eq!(v.observations(), fresh.observations());
    }
}
