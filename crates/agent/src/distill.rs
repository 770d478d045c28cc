//! Behaviour cloning: fits an [`Actor`] to an expert's (observation, executed action) pairs
//! by maximum likelihood under its tanh-Gaussian, so a scripted controller becomes a source
//! policy with a learned σ, the form of the paper's SAC-trained sources (`iob sources
//! distill`). The result is written like an agent's exported actor and loads as a
//! `kind = "checkpoint"` source.

use std::path::Path;

use iob_config::AgentConfig;
use rand::seq::SliceRandom;
use tch::{Device, Kind, Tensor};

use crate::adam::Adam;
use crate::checkpoint;
use crate::error::{AgentError, Result};
use crate::nets::Actor;
use crate::policy::log1m_tanh_sq;
use crate::rng::rng_for;
use crate::weights::actor_params_mut;

const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

/// Observation/action pairs, row-major `f32`, actions in `[-1, 1]`.
#[derive(Debug, Clone, Default)]
pub struct Demonstrations {
    pub obs_dim: usize,
    pub act_dim: usize,
    pub obs: Vec<f32>,
    pub actions: Vec<f32>,
}

impl Demonstrations {
    pub fn new(obs_dim: usize, act_dim: usize) -> Self {
        Self {
            obs_dim,
            act_dim,
            ..Self::default()
        }
    }

    pub fn push(&mut self, obs: &[f64], action: &[f64]) {
        assert_eq!(obs.len(), self.obs_dim, "observation size");
        assert_eq!(action.len(), self.act_dim, "action size");
        self.obs.extend(obs.iter().map(|&x| x as f32));
        self.actions.extend(action.iter().map(|&x| x as f32));
    }

    pub fn len(&self) -> usize {
        self.actions.len() / self.act_dim.max(1)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn tensors(&self, device: Device) -> (Tensor, Tensor) {
        let n = self.len() as i64;
        (
            Tensor::from_slice(&self.obs)
                .view([n, self.obs_dim as i64])
                .to_device(device),
            Tensor::from_slice(&self.actions)
                .view([n, self.act_dim as i64])
                .to_device(device),
        )
    }
}

/// How to fit.
#[derive(Debug, Clone)]
pub struct DistillOptions {
    pub hidden: Vec<usize>,
    pub epochs: usize,
    pub batch_size: usize,
    pub learning_rate: f64,
    /// Targets are clipped to `±clip` before `atanh` (an executed action is often exactly ±1).
    pub clip: f64,
    /// Floor of the learned pre-tanh σ (the actor's `log_std_min` is its log). Needed: where
    /// a script saturates, every executed action clips to the same value, and the
    /// likelihood of identical targets grows without bound as σ shrinks.
    pub min_sigma: f64,
    pub seed: u64,
    pub device: Device,
}

/// A fitted actor, the agent config its file records, and the fit's log-likelihoods.
pub struct Distilled {
    pub actor: Actor,
    pub config: AgentConfig,
    /// Mean `log π(a|s)` of the demonstrations before and after fitting (nats per state).
    pub initial_log_likelihood: f64,
    pub final_log_likelihood: f64,
}

impl Distilled {
    /// Writes the actor as an exported actor (`kind = "checkpoint"` loads it).
    pub fn export(&self, obs_dim: usize, path: &Path) -> Result<()> {
        checkpoint::export_actor_file(&self.actor, obs_dim, &self.config, path)
    }
}

/// `log π(a|s)` per row of the tanh-Gaussian `(mean, log_std)` at actions `a` clipped to
/// `±clip`: `log N(atanh(a); mean, σ) - Σ log(1 - a²)`.
fn log_likelihood(actor: &Actor, obs: &Tensor, actions: &Tensor, clip: f64) -> Tensor {
    let d = actor.forward(obs);
    let u = actions.clamp(-clip, clip).atanh();
    let z = (&u - &d.mean) * (-&d.log_std).exp();
    let gaussian =
        (z.square() * -0.5 - &d.log_std - HALF_LN_2PI).sum_dim_intlist(-1, false, Kind::Float);
    gaussian - log1m_tanh_sq(&u).sum_dim_intlist(-1, false, Kind::Float)
}

/// Mean `log π(a|s)` of `data` under `actor` (no gradient).
pub fn mean_log_likelihood(
    actor: &Actor,
    data: &Demonstrations,
    clip: f64,
    device: Device,
) -> Result<f64> {
    let (obs, actions) = data.tensors(device);
    let ll = tch::no_grad(|| log_likelihood(actor, &obs, &actions, clip).mean(Kind::Float));
    Ok(f64::try_from(ll)?)
}

/// Fits a fresh actor (`opts.hidden` layers, log-std in `[ln min_sigma, 2]`) to `data` with Adam
/// on shuffled minibatches of the negative log-likelihood.
pub fn distill(data: &Demonstrations, opts: &DistillOptions) -> Result<Distilled> {
    if data.is_empty() || opts.batch_size == 0 || opts.epochs == 0 {
        return Err(AgentError::Invalid(format!(
            "distilling needs data, epochs and a batch size: {} pairs, {} epochs, batch {}",
            data.len(),
            opts.epochs,
            opts.batch_size
        )));
    }
    if !(opts.clip > 0.0 && opts.clip < 1.0) {
        return Err(AgentError::Invalid(format!(
            "the atanh clip must be in (0, 1), got {}",
            opts.clip
        )));
    }
    let defaults = AgentConfig::default();
    if !(opts.min_sigma > 0.0 && opts.min_sigma.ln() < defaults.log_std_max) {
        return Err(AgentError::Invalid(format!(
            "the minimum sigma must be in (0, {:.2}), got {}",
            defaults.log_std_max.exp(),
            opts.min_sigma
        )));
    }
    let config = AgentConfig {
        actor_hidden: opts.hidden.clone(),
        learning_rate: opts.learning_rate,
        log_std_min: opts.min_sigma.ln(),
        ..defaults
    };
    let mut actor = Actor::new(
        data.obs_dim,
        data.act_dim,
        &config.actor_hidden,
        (config.log_std_min, config.log_std_max),
        &mut rng_for(opts.seed, 0),
        opts.device,
    );
    let initial_log_likelihood = mean_log_likelihood(&actor, data, opts.clip, opts.device)?;
    let mut adam = Adam::new(&actor.params(), opts.learning_rate);
    let (obs, actions) = data.tensors(opts.device);
    let mut shuffle = rng_for(opts.seed, 1);
    let mut order: Vec<i64> = (0..data.len() as i64).collect();
    for _ in 0..opts.epochs {
        order.shuffle(&mut shuffle);
        for batch in order.chunks(opts.batch_size) {
            let index = Tensor::from_slice(batch).to_device(opts.device);
            let loss = -log_likelihood(
                &actor,
                &obs.index_select(0, &index),
                &actions.index_select(0, &index),
                opts.clip,
            )
            .mean(Kind::Float);
            let grads = Tensor::run_backward(&[&loss], &actor.params(), false, false);
            adam.step(&mut actor_params_mut(&mut actor), &grads);
        }
    }
    let final_log_likelihood = mean_log_likelihood(&actor, data, opts.clip, opts.device)?;
    Ok(Distilled {
        actor,
        config,
        initial_log_likelihood,
        final_log_likelihood,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A linear expert `a = tanh(0.8 x0 - 0.5 x1)` plus Gaussian pre-tanh noise of σ = 0.2:
    /// the fit must find the mean and learn σ near 0.2.
    #[test]
    fn recovers_a_noisy_linear_expert_and_its_noise() {
        use rand::Rng;
        use rand_distr::{Distribution, StandardNormal};
        let mut rng = rng_for(7, 0);
        let mut data = Demonstrations::new(2, 1);
        for _ in 0..4000 {
            let x = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
            let noise: f64 = StandardNormal.sample(&mut rng);
            data.push(&x, &[(0.8 * x[0] - 0.5 * x[1] + 0.2 * noise).tanh()]);
        }
        let opts = DistillOptions {
            hidden: vec![32],
            epochs: 30,
            batch_size: 128,
            learning_rate: 3e-3,
            clip: 0.999,
            min_sigma: 0.05,
            seed: 0,
            device: Device::Cpu,
        };
        let fit = distill(&data, &opts).unwrap();
        assert!(
            fit.final_log_likelihood > fit.initial_log_likelihood + 1.0,
            "{} -> {}",
            fit.initial_log_likelihood,
            fit.final_log_likelihood
        );
        let probe = Tensor::from_slice(&[0.5f32, -0.5, -0.25, 0.75]).view([2, 2]);
        let d = tch::no_grad(|| fit.actor.forward(&probe));
        let mean: Vec<f32> = Vec::try_from(d.mean.view([-1])).unwrap();
        let sigma: Vec<f32> = Vec::try_from(d.log_std.exp().view([-1])).unwrap();
        for (m, want) in mean.iter().zip([0.65, -0.575]) {
            assert!((m - want).abs() < 0.08, "mean {mean:?}");
        }
        for s in sigma {
            assert!((s - 0.2).abs() < 0.05, "sigma {s}");
        }
    }

    #[test]
    fn refuses_empty_data_and_bad_clips() {
        let opts = DistillOptions {
            hidden: vec![4],
            epochs: 1,
            batch_size: 4,
            learning_rate: 1e-3,
            clip: 1.0,
            min_sigma: 0.05,
            seed: 0,
            device: Device::Cpu,
        };
        let err = distill(&Demonstrations::new(2, 1), &opts).err().unwrap();
        assert!(err.to_string().contains("0 pairs"), "{err}");
        let mut data = Demonstrations::new(2, 1);
        data.push(&[0.0, 0.0], &[1.0]);
        let err = distill(&data, &opts).err().unwrap();
        assert!(err.to_string().contains("clip"), "{err}");
    }
}
