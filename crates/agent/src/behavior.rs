//! Behavior-π (Algorithm 1): with probability ε act from the guidance policy chosen at this
//! state by the current critics (eq. 6 on that state, M samples), otherwise from the target
//! policy.
//!
//! The behaviour role is [`Behavior`]: the source policies, the act RNG stream and
//! Algorithm 1 itself, run on whichever networks it is given. Beside the learner in one
//! process (`iob train`) it acts on the [`crate::Agent`]'s current networks at every step
//! ([`Behavior::act`], written in `learner`, which lends them: no copies); in an actor
//! process, [`BehaviorPolicy`] is a [`Behavior`] with its own copy of the networks, loaded
//! from the weights the learner broadcasts. Both run the same code (`Behavior::act_on`),
//! so they act alike float for float. For MULTIPOLAR the policy itself is built on the
//! sources' outputs computed here ([`crate::multipolar`]), and ε is 0. For HAAR the
//! behaviour role also holds each environment's option block ([`crate::haar`]): the option
//! chosen at a block's first state acts until the block closes, and the block's steps are
//! handed out for replay then ([`Behavior::record`]). With `agent.guidance_hold = k > 1`
//! (a departure) IOB's guidance choice is held likewise: the candidate eq. 6 picks when
//! the coin comes up acts for k steps of that environment, or to its episode's end.

use iob_config::{AgentConfig, Warmup};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use tch::{Device, Tensor};

use crate::ensemble::Ensemble;
use crate::error::{AgentError, Result};
use crate::gating::check_setup;
use crate::guidance::{self, Precision};
use crate::haar::{self, OptionBlocks};
use crate::host::to_vec;
use crate::multipolar;
use crate::nets::{Actor, Mlp};
use crate::policy::TanhGaussian;
use crate::replay::Transition;
use crate::rng::{normal, rng_for, stream};
use crate::sources::{SourcePolicy, query_sources};
use crate::weights::Weights;

pub use crate::act::Act;
pub use crate::gating::guidance_active;

/// How to act.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Training: uniform random actions for the first `random_steps`, then Behavior-π.
    Explore,
    /// Evaluation: `tanh(mean)` of the target policy.
    Deterministic,
}

/// The networks and settings one call of Behavior-π reads: a borrowed view of the
/// learner's networks, or of a [`BehaviorPolicy`]'s copies.
pub(crate) struct Acting<'a> {
    pub cfg: &'a AgentConfig,
    pub actor: &'a Actor,
    pub critics: Option<&'a Ensemble>,
    pub alpha: f64,
    pub device: Device,
    pub precision: Precision,
    /// HAAR's high-level policy network.
    pub high: Option<&'a Mlp>,
}

/// The behaviour role (Algorithm 1): the source policies queried at every state (their
/// outputs go into replay with each transition), the act RNG stream (random warm-up
/// actions, the ε coin, eq. 6's samples, the behaviour action's noise) and the code that
/// acts, on networks it borrows.
pub struct Behavior {
    sources: Vec<Box<dyn SourcePolicy>>,
    obs_dim: usize,
    act_dim: usize,
    rng: ChaCha8Rng,
    /// HAAR's option block per environment (`None` for the other algorithms).
    blocks: Option<OptionBlocks>,
    /// The guidance choice each environment still follows (`agent.guidance_hold > 1`).
    holds: Vec<Option<Hold>>,
}

/// A guidance choice held over the next steps of one environment.
#[derive(Debug, Clone, Copy)]
struct Hold {
    /// The candidate eq. 6 picked: a source's index, or `n` for the target policy.
    candidate: usize,
    /// Steps it still acts for.
    left: u64,
}

impl Behavior {
    /// Checks that `cfg`, the sizes and `sources` fit together (see `gating::check_setup`);
    /// the act stream starts from `seed` (the run's seed, as the learner's streams do).
    pub fn new(
        cfg: &AgentConfig,
        obs_dim: usize,
        act_dim: usize,
        sources: Vec<Box<dyn SourcePolicy>>,
        seed: u64,
    ) -> Result<Self> {
        check_setup(cfg, obs_dim, act_dim, &sources)?;
        Ok(Self {
            sources,
            obs_dim,
            act_dim,
            rng: rng_for(seed, stream::ACT),
            blocks: cfg
                .algorithm
                .is_hierarchical()
                .then(|| OptionBlocks::new(cfg.haar_interval)),
            holds: Vec::new(),
        })
    }

    /// Takes environment `env`'s step `t` (acted by this behaviour) and returns what is
    /// ready for replay: `t` itself, or for HAAR nothing until its option block closes,
    /// then the block's steps, each with its block ([`haar::BlockInfo`]) as `extra`.
    pub fn record(&mut self, env: usize, t: Transition) -> Result<Vec<Transition>> {
        if t.terminated || t.truncated {
            // A held guidance choice ends with its episode.
            if let Some(hold) = self.holds.get_mut(env) {
                *hold = None;
            }
        }
        match &mut self.blocks {
            None => Ok(vec![t]),
            Some(blocks) => blocks.record(env, t),
        }
    }

    /// HAAR: closes every open block where it stands (it bootstraps, as at a time limit)
    /// and returns its steps, for a run that ends mid-episode; nothing otherwise.
    pub fn flush_blocks(&mut self) -> Vec<Transition> {
        self.blocks
            .as_mut()
            .map(OptionBlocks::flush)
            .unwrap_or_default()
    }

    /// Whether no step taken is still held back in an open block (always, but for HAAR).
    pub fn blocks_idle(&self) -> bool {
        self.blocks.as_ref().is_none_or(OptionBlocks::is_idle)
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// The number of source policies.
    pub fn source_count(&self) -> usize {
        self.sources.len()
    }

    /// The sources' names, each its own: a name two sources share gets `_1`, `_2`, ... (CSV
    /// columns and the status reply's map are keyed by them).
    pub fn source_names(&self) -> Vec<String> {
        distinct(self.sources.iter().map(|s| s.name().to_owned()).collect())
    }

    /// The act RNG stream (a full checkpoint stores its position).
    pub(crate) fn rng(&self) -> &ChaCha8Rng {
        &self.rng
    }

    pub(crate) fn set_rng(&mut self, rng: ChaCha8Rng) {
        self.rng = rng;
    }

    /// Algorithm 1 at a batch of states, on the networks of `nets`.
    pub(crate) fn act_on(
        &mut self,
        nets: &Acting<'_>,
        obs: &[Vec<f64>],
        mode: Mode,
        env_step: u64,
    ) -> Result<Vec<Act>> {
        let Acting {
            cfg,
            actor,
            critics,
            alpha,
            device,
            precision,
            high,
        } = *nets;
        let (sources, rng) = (&self.sources, &mut self.rng);
        let (batch, a) = (obs.len(), actor.act_dim);
        if batch == 0 {
            return Ok(Vec::new());
        }
        let obs_dim = obs[0].len();
        let flat: Vec<f32> = obs
            .iter()
            .flat_map(|o| o.iter().map(|&x| x as f32))
            .collect();
        if flat.len() != batch * obs_dim {
            return Err(AgentError::Invalid(
                "observations of different sizes in one batch".into(),
            ));
        }
        // Cached with the transition whatever the behaviour (implementation details).
        let (src_mean, src_log_std) = query_sources(sources, &flat, batch)?;
        let mut out: Vec<Act> = (0..batch)
            .map(|i| Act {
                action: Vec::new(),
                source_mean: src_mean[i].clone(),
                source_log_std: src_log_std[i].clone(),
                guided: None,
                option: None,
            })
            .collect();
        if let Some(blocks) = &mut self.blocks {
            let high = high.ok_or_else(|| {
                AgentError::Invalid("HAAR acts with its high-level policy: none was given".into())
            })?;
            let random_phase = mode == Mode::Explore && env_step < cfg.random_steps;
            haar::act_options(
                blocks,
                rng,
                high,
                sources.len(),
                a,
                device,
                obs,
                &flat,
                &mut out,
                mode == Mode::Explore,
                random_phase,
                cfg.haar_finetune
                    .then_some((actor, (cfg.log_std_min, cfg.log_std_max))),
            )?;
            return Ok(out);
        }
        if mode == Mode::Explore && env_step < cfg.random_steps {
            let n = sources.len() as u64;
            if cfg.warmup == Warmup::Sources && n > 0 {
                // The departure `warmup = "sources"`: source (t / block) mod n acts, sampled
                // from its own Gaussian, so whole warm-up episodes follow one source.
                let c = ((env_step / cfg.warmup_block) % n) as usize;
                for o in out.iter_mut() {
                    let (mean, log_std) = (
                        &o.source_mean[c * a..(c + 1) * a],
                        &o.source_log_std[c * a..(c + 1) * a],
                    );
                    o.action = mean
                        .iter()
                        .zip(log_std)
                        .map(|(&m, &ls)| {
                            let z: f64 = rng.sample(rand_distr::StandardNormal);
                            (m as f64 + (ls as f64).exp() * z).tanh()
                        })
                        .collect();
                }
            } else {
                for o in out.iter_mut() {
                    o.action = (0..a).map(|_| rng.random_range(-1.0..1.0)).collect();
                }
            }
            return Ok(out);
        }
        let x = Tensor::from_slice(&flat)
            .view([batch as i64, obs_dim as i64])
            .to_device(device);
        // MULTIPOLAR's policy aggregates the sources' outputs just computed for replay.
        let means = cfg
            .algorithm
            .aggregates_sources()
            .then(|| multipolar::source_means_from_rows(&src_mean, sources.len(), a, device));
        let pi = tch::no_grad(|| multipolar::policy(actor, &x, means.as_ref()))?;
        if mode == Mode::Deterministic {
            let actions = to_vec(&pi.mode())?;
            for (i, o) in out.iter_mut().enumerate() {
                o.action = actions[i * a..(i + 1) * a]
                    .iter()
                    .map(|&v| v as f64)
                    .collect();
            }
            return Ok(out);
        }
        // Algorithm 1 line 1: a coin per state, guidance with probability ε. With
        // `guidance_hold = k > 1` an environment still following a choice throws none, and
        // the others throw it with probability ε / k (k = 1 is Algorithm 1 exactly).
        let epsilon = if guidance_active(cfg, sources.len(), env_step) {
            cfg.effective_epsilon()
        } else {
            0.0
        };
        let hold = cfg.guidance_hold.max(1);
        let holds = &mut self.holds;
        if holds.len() < batch {
            holds.resize(batch, None);
        }
        // The candidate each environment still follows at this step; its hold counts down.
        let held: Vec<Option<usize>> = holds[..batch]
            .iter_mut()
            .map(|h| {
                let candidate = h.map(|h| h.candidate);
                *h = h.filter(|h| h.left > 1).map(|h| Hold {
                    left: h.left - 1,
                    ..h
                });
                candidate
            })
            .collect();
        let coin = epsilon / hold as f64;
        let guided: Vec<bool> = (0..batch)
            .map(|i| held[i].is_none() && epsilon > 0.0 && rng.random::<f64>() < coin)
            .collect();
        let mut behaviour = TanhGaussian {
            mean: pi.mean.copy(),
            log_std: pi.log_std.copy(),
        };
        // Held choices act again: a source's Gaussian at this state (the target policy's
        // is already there).
        let n_sources = sources.len();
        let mut held_sources: Vec<(usize, usize)> = Vec::new();
        for (i, &candidate) in held.iter().enumerate() {
            if let Some(c) = candidate {
                out[i].guided = Some(c);
                if c < n_sources {
                    held_sources.push((i, c));
                }
            }
        }
        if !held_sources.is_empty() {
            let rows: Vec<i64> = held_sources.iter().map(|&(i, _)| i as i64).collect();
            let idx = Tensor::from_slice(&rows).to_device(device);
            let gather = |v: &[Vec<f32>]| {
                let data: Vec<f32> = held_sources
                    .iter()
                    .flat_map(|&(i, c)| v[i][c * a..(c + 1) * a].iter().copied())
                    .collect();
                Tensor::from_slice(&data)
                    .view([rows.len() as i64, a as i64])
                    .to_device(device)
            };
            let _ = behaviour.mean.index_copy_(0, &idx, &gather(&src_mean));
            let _ = behaviour
                .log_std
                .index_copy_(0, &idx, &gather(&src_log_std));
        }
        let rows: Vec<i64> = (0..batch as i64).filter(|&i| guided[i as usize]).collect();
        if !rows.is_empty() {
            let critics = critics.ok_or_else(|| {
                AgentError::Invalid(
                    "Behavior-π needs the critics for ε > 0; load weights that include them".into(),
                )
            })?;
            // Algorithm 1 line 2: eq. 6 at these states with the current critics.
            let idx = Tensor::from_slice(&rows).to_device(device);
            let n = sources.len() as i64;
            let pick = |v: &[Vec<f32>]| {
                let data: Vec<f32> = rows
                    .iter()
                    .flat_map(|&i| v[i as usize].iter().copied())
                    .collect();
                Tensor::from_slice(&data)
                    .view([rows.len() as i64, n, a as i64])
                    .permute([1, 0, 2])
                    .to_device(device)
            };
            let here = TanhGaussian {
                mean: pi.mean.index_select(0, &idx),
                log_std: pi.log_std.index_select(0, &idx),
            };
            let cands = guidance::candidate_set(&pick(&src_mean), &pick(&src_log_std), &here);
            let m = cfg.guidance_samples as i64;
            let noise = normal(rng, &[n + 1, m, rows.len() as i64, a as i64], device);
            let g = guidance::select(
                critics,
                &x.index_select(0, &idx),
                &cands,
                &noise,
                alpha,
                precision,
                cfg.guidance_margin,
            );
            let choice: Vec<i64> = Vec::try_from(g.choice.to_device(Device::Cpu))?;
            for (j, &i) in rows.iter().enumerate() {
                out[i as usize].guided = Some(choice[j] as usize);
                if hold > 1 {
                    holds[i as usize] = Some(Hold {
                        candidate: choice[j] as usize,
                        left: hold - 1,
                    });
                }
            }
            let _ = behaviour.mean.index_copy_(0, &idx, &g.policy.mean);
            let _ = behaviour.log_std.index_copy_(0, &idx, &g.policy.log_std);
        }
        // Algorithm 1 line 7: a_t ~ π_b(·|s_t).
        let noise = normal(rng, &[batch as i64, a as i64], device);
        let actions = to_vec(&tch::no_grad(|| behaviour.sample(&noise).action))?;
        for (i, o) in out.iter_mut().enumerate() {
            o.action = actions[i * a..(i + 1) * a]
                .iter()
                .map(|&v| v as f64)
                .collect();
        }
        Ok(out)
    }
}

/// Behavior-π for an actor process: a [`Behavior`] (its own source policies and act
/// stream) acting on its own copy of the target policy and critics, loaded from broadcast
/// [`Weights`].
pub struct BehaviorPolicy {
    cfg: AgentConfig,
    actor: Actor,
    critics: Ensemble,
    has_critics: bool,
    alpha: f64,
    behavior: Behavior,
    device: Device,
    version: Option<u64>,
    precision: Precision,
    /// HAAR's high-level policy network.
    high: Option<Mlp>,
}

impl BehaviorPolicy {
    /// With the learner's seed the networks start equal to the learner's initial ones, so
    /// an actor can act before the first broadcast arrives.
    pub fn new(
        cfg: &AgentConfig,
        obs_dim: usize,
        act_dim: usize,
        sources: Vec<Box<dyn SourcePolicy>>,
        device: Device,
        seed: u64,
    ) -> Result<Self> {
        let behavior = Behavior::new(cfg, obs_dim, act_dim, sources, seed)?;
        let mut init = rng_for(seed, stream::INIT);
        let actor = multipolar::build_actor(
            cfg,
            obs_dim,
            act_dim,
            behavior.source_count(),
            &mut init,
            device,
        );
        let critics = Ensemble::new(
            cfg.critics,
            haar::low_level_obs_dim(cfg, obs_dim, behavior.source_count()),
            act_dim,
            &cfg.critic_hidden,
            &mut init,
            device,
        );
        // Drawn where the learner draws its own (after the critics), so they start equal.
        let high = cfg
            .algorithm
            .is_hierarchical()
            .then(|| haar::policy_net(cfg, obs_dim, behavior.source_count(), &mut init, device));
        Ok(Self {
            high,
            cfg: cfg.clone(),
            actor,
            critics,
            has_critics: true,
            alpha: cfg.init_alpha,
            behavior,
            device,
            version: None,
            precision: guidance::resolve(cfg.guidance_precision, device),
        })
    }

    /// Replaces the networks with broadcast weights; refuses a blob of another shape.
    pub fn load_weights(&mut self, weights: &Weights) -> Result<()> {
        if let Some(high) = &mut self.high {
            weights.load_named(haar::policy_named_mut(high))?;
        }
        weights.load_into(
            &mut self.actor,
            Some(&mut self.critics),
            &mut self.alpha,
            &mut self.has_critics,
        )?;
        self.version = Some(weights.version);
        Ok(())
    }

    /// The version of the last loaded weights (`None`: still the random initialisation).
    pub fn version(&self) -> Option<u64> {
        self.version
    }

    pub fn set_precision(&mut self, precision: Precision) {
        self.precision = guidance::resolve(precision, self.device);
    }

    /// Algorithm 1 at a batch of states; `env_step` gates random steps and guidance.
    pub fn act(&mut self, obs: &[Vec<f64>], mode: Mode, env_step: u64) -> Result<Vec<Act>> {
        let nets = Acting {
            cfg: &self.cfg,
            actor: &self.actor,
            critics: self.has_critics.then_some(&self.critics),
            alpha: self.alpha,
            device: self.device,
            precision: self.precision,
            high: self.high.as_ref(),
        };
        self.behavior.act_on(&nets, obs, mode, env_step)
    }

    /// [`Behavior::record`] of this actor's behaviour.
    pub fn record(&mut self, env: usize, t: Transition) -> Result<Vec<Transition>> {
        self.behavior.record(env, t)
    }
}

/// The names, with `_1`, `_2`, ... appended to each one that occurs more than once (in
/// order), so that each source keeps a name of its own.
fn distinct(names: Vec<String>) -> Vec<String> {
    let count = |n: &String| names.iter().filter(|m| *m == n).count();
    let mut seen = std::collections::HashMap::<&str, usize>::new();
    names
        .iter()
        .map(|n| {
            if count(n) == 1 {
                return n.clone();
            }
            let k = seen.entry(n.as_str()).or_default();
            *k += 1;
            format!("{n}_{k}")
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn repeated_source_names_are_told_apart() {
        let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        assert_eq!(
            distinct(names(&["a", "b", "a", "c", "a"])),
            names(&["a_1", "b", "a_2", "c", "a_3"])
        );
        assert_eq!(
            distinct(names(&["reach", "push"])),
            names(&["reach", "push"])
        );
    }
}
