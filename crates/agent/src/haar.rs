//! HAAR, hierarchical RL with advantage-based auxiliary rewards (Li, Wang, Tang and Zhang,
//! "Hierarchical Reinforcement Learning with Advantage-Based Auxiliary Rewards", NeurIPS
//! 2019), re-implemented on this crate's SAC settings with the run's source policies as the
//! low-level skills (`agent.algorithm = "haar"`).
//!
//! The paper's pieces, and what they are here:
//!
//! * The low-level skills are the n source policies; an *option* is a source's index. The
//!   high-level policy π_h(o|s) chooses one at the first state s_t of a block and it acts
//!   for k = `agent.haar_interval` environment steps (the paper's fixed skill length k; its
//!   length annealing is not reproduced). An episode's end (terminal or time limit) closes
//!   the block early, after τ ≤ k steps. The option held across steps is the behaviour
//!   role's state ([`OptionBlocks`], one block per environment).
//! * The high level's semi-MDP transition (s_t, o, R_h, s_{t+τ}, done): R_h = Σ_{i<τ} r_{t+i},
//!   the *undiscounted* sum of the block's environment rewards, the paper's high-level
//!   reward r^h_t; done when the block ended on a terminal state. Its discount is
//!   γ_h = γ^τ, i.e. γ^k for a full block (the paper leaves γ_h a separate constant; tying
//!   it to γ keeps one discount per run). A block closed by the time limit bootstraps.
//! * The high level is discrete SAC, in the form of Christodoulou ("Soft Actor-Critic for
//!   Discrete Action Settings", 2019): soft Q-networks Q_k(s, ·) ∈ R^n (the run's
//!   `agent.critics` of them, min over members as in SAC's double-Q), a softmax policy
//!   π_h(·|s) over the n options, and expectations over the options in place of sampled
//!   actions:
//!   - target: y = R_h + (1 − done) γ^τ Σ_o' π_h(o'|s') [min_k Q̄_k(s', o') − α_h log π_h(o'|s')];
//!   - critics: L_Q = Σ_k E[(Q_k(s, o) − y)²];
//!   - policy: L_π = E_s Σ_o π_h(o|s) [α_h log π_h(o|s) − min_k Q_k(s, o)];
//!   - α_h: L_α = E_s [α_h (H(π_h(·|s)) − H̄)], H̄ = `agent.haar_entropy_fraction` · ln n.
//!
//!   The paper's high level is trained on-policy (TRPO/PPO); an off-policy SAC learner is
//!   the departure that keeps HAAR on this crate's backbone and sample accounting.
//! * The advantage-based auxiliary reward (the paper's A_h(s_t, o_t) = E[r^h_t + γ_h
//!   V_h(s_{t+k})] − V_h(s_t), spread over the block's k low-level steps as
//!   r^l = A_h / k): here [`auxiliary_reward`],
//!   r_aux = (R_h + (1 − done) γ^τ V_h(s_{t+τ}) − V_h(s_t)) / τ, with V_h(s) = Σ_o π_h(o|s) [min_k Q_k(s, o) − α_h log π_h(o|s)] the soft value of the
//!   current high level, and τ = k for every full block (a block an episode's end cut short
//!   spreads its advantage over its τ steps).
//! * The low level (`agent.haar_finetune = true`, the default): each option's policy starts
//!   as its source, exactly, and is fine-tuned by SAC on r_aux. It is the source's Gaussian
//!   shifted by one residual network shared by the options and conditioned on the option
//!   (the agent's actor, input [s, one-hot(o)], output layer initialised to zero):
//!   pre-tanh mean μ_o(s) + F_μ(s, o), log-std clamp(log σ_o(s) + F_σ(s, o))
//!   ([`low_level_policy`]). A residual rather than a copy of the source's weights, because
//!   scripted sources have none; the sources themselves never change. The critic is shared
//!   too, the agent's ensemble on (s, one-hot(o), a), and the target at s' keeps the step's
//!   option: y = r_aux + γ (1 − terminated) (min_k Q̄_k(s', o, a') − α log π_o(a'|s')),
//!   a' ~ π_o(·|s'), with SAC's α and target entropy. Each update is one high-level step
//!   then one low-level step (whose r_aux uses the high level just updated); the update
//!   metrics are then the low level's. With `agent.haar_finetune = false` the options act
//!   with the sources' own Gaussians (sampled while training, their means when
//!   evaluating), and only the high level learns.
//!
//! What moves where: every environment step's transition is stored, as for the other
//! algorithms (every step counts toward the budget), but only once its block has closed,
//! with the block ([`BlockInfo`]) in the replay's `extra` column; the high level samples
//! the rows that close a block, one per block.

use iob_config::AgentConfig;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor};

use crate::act::Act;
use crate::adam::Adam;
use crate::error::{AgentError, Result};
use crate::host::to_vec;
use crate::nets::{Actor, Mlp};
use crate::policy::TanhGaussian;
use crate::replay::{Batch, Transition};
use crate::rng::normal;
use crate::sources::SourcePolicy;

/// Fixed fields at the start of a row's `extra` values, before the two observations.
pub const BLOCK_FIELDS: usize = 5;
const OPTION: usize = 0;
const REWARD: usize = 1;
const STEPS: usize = 2;
const TERMINATED: usize = 3;
const LAST: usize = 4;

/// Names of the high level's tensors in weights and checkpoints.
pub const POLICY_PREFIX: &str = "haar.policy";
pub const CRITIC_PREFIX: &str = "haar.critic";
pub const TARGET_PREFIX: &str = "haar.target";
pub const LOG_ALPHA: &str = "haar.log_alpha";

/// Width of the replay's (and the wire's) `extra` column for `cfg`: HAAR's block
/// ([`BlockInfo`]), none for the other algorithms.
pub fn extra_dim(cfg: &AgentConfig, obs_dim: usize) -> usize {
    if cfg.algorithm.is_hierarchical() {
        BLOCK_FIELDS + 2 * obs_dim
    } else {
        0
    }
}

/// The block a stored step belongs to: its option, the high level's semi-MDP transition
/// (`start_obs`, `option`, `reward`, `end_obs`, `terminated`) and its length τ, and
/// whether this step is the block's last (the one row the high level samples it by).
#[derive(Debug, Clone, PartialEq)]
pub struct BlockInfo {
    pub option: usize,
    /// R_h: the undiscounted sum of the block's rewards.
    pub reward: f64,
    /// τ: its environment steps (k, or fewer when an episode's end closed it).
    pub steps: u64,
    /// The block ended on a terminal state: the high level does not bootstrap.
    pub terminated: bool,
    pub last: bool,
    /// s_t, where the option was chosen.
    pub start_obs: Vec<f64>,
    /// s_{t+τ}, where the next option is chosen.
    pub end_obs: Vec<f64>,
}

impl BlockInfo {
    /// The `extra` values of a row: option, R_h, τ, terminated, last, s_t, s_{t+τ}.
    pub fn encode(&self) -> Vec<f32> {
        let flag = |b: bool| f32::from(u8::from(b));
        [
            self.option as f32,
            self.reward as f32,
            self.steps as f32,
            flag(self.terminated),
            flag(self.last),
        ]
        .into_iter()
        .chain(self.start_obs.iter().map(|&x| x as f32))
        .chain(self.end_obs.iter().map(|&x| x as f32))
        .collect()
    }

    /// Reads back [`Self::encode`]'s values for observations of `obs_dim`.
    pub fn decode(extra: &[f32], obs_dim: usize) -> Result<Self> {
        if extra.len() != BLOCK_FIELDS + 2 * obs_dim {
            return Err(AgentError::Invalid(format!(
                "a HAAR block has {} values for observations of size {obs_dim}, got {}",
                BLOCK_FIELDS + 2 * obs_dim,
                extra.len()
            )));
        }
        let obs = |from: usize| {
            extra[from..from + obs_dim]
                .iter()
                .map(|&x| f64::from(x))
                .collect()
        };
        Ok(Self {
            option: extra[OPTION] as usize,
            reward: f64::from(extra[REWARD]),
            steps: extra[STEPS] as u64,
            terminated: extra[TERMINATED] > 0.5,
            last: extra[LAST] > 0.5,
            start_obs: obs(BLOCK_FIELDS),
            end_obs: obs(BLOCK_FIELDS + obs_dim),
        })
    }
}

/// The input size of the actor and critics: with fine-tuning (HAAR's low level), the
/// observation and the option one-hot; the observation otherwise.
pub fn low_level_obs_dim(cfg: &AgentConfig, obs_dim: usize, options: usize) -> usize {
    if cfg.algorithm.is_hierarchical() && cfg.haar_finetune {
        obs_dim + options
    } else {
        obs_dim
    }
}

/// Zeroes the actor's output layer, so that the fine-tuned low level starts as its sources
/// exactly (the residual is 0 in the mean and the log-std).
pub(crate) fn make_residual(actor: &mut Actor) {
    let (w, b) = actor
        .net
        .layers
        .last_mut()
        .expect("an actor has an output layer");
    tch::no_grad(|| {
        let _ = w.zero_();
        let _ = b.zero_();
    });
}

/// The rows of `per_source [n, B, A]` of each row's option (`option [B]`, int64): `[B, A]`.
pub fn pick_option(per_source: &Tensor, option: &Tensor) -> Tensor {
    let a = per_source.size()[2];
    let idx = option.view([1, -1, 1]).expand([1, -1, a], false);
    per_source.gather(0, &idx, false).squeeze_dim(0)
}

/// The fine-tuned low-level policy of each row's option at `obs [B, D]`: its source's
/// Gaussian (`src_mean`, `src_log_std` `[B, A]`, the option's) shifted by the shared
/// residual network F at (s, one-hot(o)), which starts at 0 ([`make_residual`]): pre-tanh
/// mean μ_o(s) + F_μ(s, o), log-std clamp(log σ_o(s) + F_σ(s, o), `log_std_min`,
/// `log_std_max`).
pub fn low_level_policy(
    actor: &Actor,
    obs: &Tensor,
    option: &Tensor,
    options: usize,
    src_mean: &Tensor,
    src_log_std: &Tensor,
    bounds: (f64, f64),
) -> TanhGaussian {
    let x = with_option(obs, option, options);
    let out = actor.net.forward(&x);
    let a = actor.act_dim as i64;
    TanhGaussian {
        mean: src_mean + out.narrow(1, 0, a),
        log_std: (src_log_std + out.narrow(1, a, a)).clamp(bounds.0, bounds.1),
    }
}

/// `[obs, one-hot(option)]`, the input of the low level's actor and critics.
pub fn with_option(obs: &Tensor, option: &Tensor, options: usize) -> Tensor {
    let onehot = option
        .one_hot(options as i64)
        .to_kind(Kind::Float)
        .to_device(obs.device());
    Tensor::cat(&[obs, &onehot], 1)
}

/// The sources' pre-tanh means and log-stds at `obs [B, D]`, `[n, B, A]` each on `device`
/// (the low level's next states, which replay holds no source outputs for).
pub(crate) fn source_gaussians_at(
    sources: &[Box<dyn SourcePolicy>],
    obs: &Tensor,
    device: Device,
) -> Result<(Tensor, Tensor)> {
    let batch = obs.size()[0] as usize;
    let flat = to_vec(obs)?;
    let (mut means, mut log_stds) = (Vec::new(), Vec::new());
    for s in sources {
        let out = s.gaussian(&flat, batch)?;
        let shape = [batch as i64, s.action_dim() as i64];
        means.push(Tensor::from_slice(&out.mean).view(shape));
        log_stds.push(Tensor::from_slice(&out.log_std).view(shape));
    }
    Ok((
        Tensor::stack(&means, 0).to_device(device),
        Tensor::stack(&log_stds, 0).to_device(device),
    ))
}

/// Whether a row's `extra` values close a block (the rows the high level samples).
pub fn closes_block(extra: &[f32]) -> bool {
    extra.get(LAST).is_some_and(|&v| v > 0.5)
}

/// One environment's open block: the option held, where it was chosen, its steps so far.
#[derive(Debug, Clone)]
struct OpenBlock {
    option: usize,
    start_obs: Vec<f64>,
    reward: f64,
    rows: Vec<Transition>,
}

/// The option each environment holds, and the steps of its open block, which are handed
/// out (with their [`BlockInfo`]) once the block closes: after `interval` steps, or at the
/// episode's end.
#[derive(Debug, Clone)]
pub struct OptionBlocks {
    interval: u64,
    slots: Vec<Option<OpenBlock>>,
}

impl OptionBlocks {
    pub fn new(interval: u64) -> Self {
        Self {
            interval: interval.max(1),
            slots: Vec::new(),
        }
    }

    /// The option environment `env` holds, if its block is open.
    pub fn held(&self, env: usize) -> Option<usize> {
        self.slots.get(env)?.as_ref().map(|b| b.option)
    }

    /// Opens a block of `option` for environment `env` at state `obs`.
    pub fn open(&mut self, env: usize, option: usize, obs: &[f64]) {
        if self.slots.len() <= env {
            self.slots.resize(env + 1, None);
        }
        self.slots[env] = Some(OpenBlock {
            option,
            start_obs: obs.to_vec(),
            reward: 0.0,
            rows: Vec::new(),
        });
    }

    /// No block open anywhere (every step taken has been handed out).
    pub fn is_idle(&self) -> bool {
        self.slots.iter().all(Option::is_none)
    }

    /// Adds environment `env`'s step `t` to its open block; returns the block's steps, each
    /// with its `extra` set, when this step closes it (otherwise nothing yet).
    pub fn record(&mut self, env: usize, t: Transition) -> Result<Vec<Transition>> {
        let block = self
            .slots
            .get_mut(env)
            .and_then(Option::as_mut)
            .ok_or_else(|| {
                AgentError::Invalid(format!(
                    "HAAR: a step of environment {env}, which holds no option (act first)"
                ))
            })?;
        block.reward += t.reward;
        let ended = t.terminated || t.truncated;
        block.rows.push(t);
        if ended || block.rows.len() as u64 >= self.interval {
            let block = self.slots[env].take().expect("open");
            let terminated = block.rows.last().is_some_and(|t| t.terminated);
            return Ok(close(block, terminated));
        }
        Ok(Vec::new())
    }

    /// Closes every open block where it stands (as a time limit would: it bootstraps), and
    /// returns their steps: the end of a run that stopped mid-episode.
    pub fn flush(&mut self) -> Vec<Transition> {
        self.slots
            .iter_mut()
            .filter_map(Option::take)
            .filter(|b| !b.rows.is_empty())
            .flat_map(|b| close(b, false))
            .collect()
    }
}

fn close(block: OpenBlock, terminated: bool) -> Vec<Transition> {
    let steps = block.rows.len();
    let end_obs = block.rows[steps - 1].next_obs.clone();
    let mut info = BlockInfo {
        option: block.option,
        reward: block.reward,
        steps: steps as u64,
        terminated,
        last: false,
        start_obs: block.start_obs,
        end_obs,
    };
    block
        .rows
        .into_iter()
        .enumerate()
        .map(|(i, mut t)| {
            info.last = i + 1 == steps;
            t.extra = info.encode();
            t
        })
        .collect()
}

/// r_aux = (R_h + (1 − done) γ^τ V_h(s_{t+τ}) − V_h(s_t)) / τ, per block (module comment),
/// from the high level's soft values at the block's two ends.
pub fn auxiliary_reward(
    reward: &Tensor,
    steps: &Tensor,
    terminated: &Tensor,
    v_start: &Tensor,
    v_end: &Tensor,
    gamma: f64,
) -> Tensor {
    let discount = (steps * gamma.ln()).exp();
    let not_done = terminated.ones_like() - terminated;
    (reward + not_done * discount * v_end - v_start) / steps
}

/// The high level's policy π_h(·|s) and log π_h(·|s), `[B, n]` each.
pub fn option_probs(policy: &Mlp, obs: &Tensor) -> (Tensor, Tensor) {
    let log_p = policy.forward(obs).log_softmax(-1, Kind::Float);
    (log_p.exp(), log_p)
}

/// `min_k Q_k(s, ·)`, `[B, n]`.
fn min_q(nets: &[Mlp], obs: &Tensor) -> Tensor {
    let each: Vec<Tensor> = nets.iter().map(|q| q.forward(obs)).collect();
    Tensor::stack(&each, 0).amin(0, false)
}

fn copy_mlp(mlp: &Mlp) -> Mlp {
    Mlp {
        layers: mlp
            .layers
            .iter()
            .map(|(w, b)| (w.detach().copy(), b.detach().copy()))
            .collect(),
    }
}

fn mlp_params(nets: &[Mlp]) -> Vec<&Tensor> {
    nets.iter()
        .flat_map(|m| m.layers.iter().flat_map(|(w, b)| [w, b]))
        .collect()
}

fn mlp_params_mut(nets: &mut [Mlp]) -> Vec<&mut Tensor> {
    nets.iter_mut()
        .flat_map(|m| m.layers.iter_mut().flat_map(|(w, b)| [w, b]))
        .collect()
}

fn named_mlps<'a>(prefix: &str, nets: &'a [Mlp]) -> Vec<(String, &'a Tensor)> {
    nets.iter()
        .enumerate()
        .flat_map(|(k, m)| m.named_params(&format!("{prefix}.{k}")))
        .collect()
}

/// The policy's parameter names, `haar.policy.{layer}.{weight|bias}`.
fn policy_names(policy: &Mlp) -> Vec<String> {
    policy
        .named_params(POLICY_PREFIX)
        .into_iter()
        .map(|(n, _)| n)
        .collect()
}

fn names_of(prefix: &str, nets: &[Mlp]) -> Vec<String> {
    named_mlps(prefix, nets)
        .into_iter()
        .map(|(n, _)| n)
        .collect()
}

/// The high level's policy network, `obs -> n` logits, drawn first from `init` (so that
/// an actor process, which needs only it, draws it as the learner did).
pub(crate) fn policy_net(
    cfg: &AgentConfig,
    obs_dim: usize,
    options: usize,
    init: &mut ChaCha8Rng,
    device: Device,
) -> Mlp {
    let sizes: Vec<usize> = std::iter::once(obs_dim)
        .chain(cfg.actor_hidden.iter().copied())
        .chain([options])
        .collect();
    Mlp::new(&sizes, init, device)
}

/// What one high-level update did.
pub(crate) struct HighMetrics {
    pub critic_loss: f64,
    pub policy_loss: f64,
    pub alpha_loss: f64,
    pub entropy: f64,
    pub q: Tensor,
    pub target_mean: f64,
    /// π_h's mean probability of each option over the minibatch's block-start states.
    pub option_probs: Vec<f64>,
}

/// The high level: π_h, the soft Q-networks and their targets, α_h and their optimisers.
pub struct HighLevel {
    pub(crate) policy: Mlp,
    pub(crate) critics: Vec<Mlp>,
    pub(crate) targets: Vec<Mlp>,
    pub(crate) log_alpha: Tensor,
    pub(crate) policy_opt: Adam,
    pub(crate) critic_opt: Adam,
    pub(crate) alpha_opt: Adam,
    options: usize,
    obs_dim: usize,
}

impl HighLevel {
    /// A fresh high level over `options` options: the policy, then each soft Q-network, from
    /// `init`; α_h starts at `agent.init_alpha`, the learning rates are the agent's.
    pub fn new(
        cfg: &AgentConfig,
        obs_dim: usize,
        options: usize,
        init: &mut ChaCha8Rng,
        device: Device,
    ) -> Self {
        let policy = policy_net(cfg, obs_dim, options, init, device);
        let sizes: Vec<usize> = std::iter::once(obs_dim)
            .chain(cfg.critic_hidden.iter().copied())
            .chain([options])
            .collect();
        let critics: Vec<Mlp> = (0..cfg.critics.max(1))
            .map(|_| Mlp::new(&sizes, init, device))
            .collect();
        let targets = critics.iter().map(copy_mlp).collect();
        let log_alpha = Tensor::from_slice(&[cfg.init_alpha.ln() as f32])
            .to_device(device)
            .set_requires_grad(true);
        let lr = cfg.learning_rate;
        Self {
            policy_opt: Adam::new(&mlp_params(std::slice::from_ref(&policy)), lr),
            critic_opt: Adam::new(&mlp_params(&critics), lr),
            alpha_opt: Adam::new(&[&log_alpha], cfg.alpha_learning_rate.unwrap_or(lr)),
            policy,
            critics,
            targets,
            log_alpha,
            options,
            obs_dim,
        }
    }

    pub fn options(&self) -> usize {
        self.options
    }

    /// π_h's network, `obs -> n` logits ([`option_probs`] gives the policy).
    pub fn policy_net(&self) -> &Mlp {
        &self.policy
    }

    pub fn alpha(&self) -> f64 {
        self.log_alpha.double_value(&[0]).exp()
    }

    /// H̄ = `haar_entropy_fraction` · ln n.
    pub fn target_entropy(&self, cfg: &AgentConfig) -> f64 {
        cfg.haar_entropy_fraction * (self.options as f64).ln()
    }

    /// V_h(s) = Σ_o π_h(o|s) [min_k Q_k(s, o) − α_h log π_h(o|s)], `[B]`, without gradient.
    pub fn soft_value(&self, obs: &Tensor) -> Tensor {
        tch::no_grad(|| self.value_with(&self.critics, obs))
    }

    fn value_with(&self, critics: &[Mlp], obs: &Tensor) -> Tensor {
        let (p, log_p) = option_probs(&self.policy, obs);
        (p * (min_q(critics, obs) - log_p * self.alpha())).sum_dim_intlist(-1, false, Kind::Float)
    }

    /// The block columns of a minibatch of block-closing rows: option `[B]` (int64), R_h,
    /// τ, terminated `[B]`, s_t and s_{t+τ} `[B, D]`.
    pub fn block_columns(&self, batch: &Batch) -> [Tensor; 6] {
        let (e, d) = (&batch.extra, self.obs_dim as i64);
        [
            e.select(1, OPTION as i64).to_kind(Kind::Int64),
            e.select(1, REWARD as i64),
            e.select(1, STEPS as i64),
            e.select(1, TERMINATED as i64),
            e.narrow(1, BLOCK_FIELDS as i64, d),
            e.narrow(1, BLOCK_FIELDS as i64 + d, d),
        ]
    }

    /// One discrete-SAC step (module comment) on a minibatch of block-closing rows.
    pub(crate) fn update(&mut self, cfg: &AgentConfig, batch: &Batch) -> HighMetrics {
        let [option, reward, steps, terminated, s, s_next] = self.block_columns(batch);
        let alpha = self.alpha();
        let target = tch::no_grad(|| {
            let v_next = self.value_with(&self.targets, &s_next);
            let discount = (&steps * cfg.gamma.ln()).exp();
            let not_done = terminated.ones_like() - &terminated;
            &reward + not_done * discount * v_next
        });
        let idx = option.unsqueeze(1);
        let q: Vec<Tensor> = self
            .critics
            .iter()
            .map(|c| c.forward(&s).gather(1, &idx, false).squeeze_dim(1))
            .collect();
        let per_member: Vec<Tensor> = q
            .iter()
            .map(|qk| (qk - &target).square().mean(Kind::Float))
            .collect();
        let critic_loss = Tensor::stack(&per_member, 0).sum(Kind::Float);
        let grads = Tensor::run_backward(&[&critic_loss], &mlp_params(&self.critics), false, false);
        self.critic_opt
            .step(&mut mlp_params_mut(&mut self.critics), &grads);
        tch::no_grad(|| {
            for (t, o) in mlp_params_mut(&mut self.targets)
                .into_iter()
                .zip(mlp_params(&self.critics))
            {
                let _ = t.g_mul_scalar_(1.0 - cfg.tau);
                let _ = t.g_add_(&(o * cfg.tau));
            }
        });

        let (p, log_p) = option_probs(&self.policy, &s);
        let q_now = tch::no_grad(|| min_q(&self.critics, &s));
        let policy_loss = (&p * (&log_p * alpha - q_now))
            .sum_dim_intlist(-1, false, Kind::Float)
            .mean(Kind::Float);
        let params = mlp_params(std::slice::from_ref(&self.policy));
        let grads = Tensor::run_backward(&[&policy_loss], &params, false, false);
        self.policy_opt.step(
            &mut mlp_params_mut(std::slice::from_mut(&mut self.policy)),
            &grads,
        );

        let entropy = -(p.detach() * log_p.detach()).sum_dim_intlist(-1, false, Kind::Float);
        let alpha_loss =
            (self.log_alpha.exp() * (&entropy - self.target_entropy(cfg))).mean(Kind::Float);
        let grad = Tensor::run_backward(&[&alpha_loss], &[&self.log_alpha], false, false);
        self.alpha_opt.step(&mut [&mut self.log_alpha], &grad);

        let n = per_member.len() as f64;
        HighMetrics {
            critic_loss: critic_loss.double_value(&[]) / n,
            policy_loss: policy_loss.double_value(&[]),
            alpha_loss: alpha_loss.double_value(&[]),
            entropy: entropy.mean(Kind::Float).double_value(&[]),
            q: Tensor::stack(&q, 0).detach(),
            target_mean: target.mean(Kind::Float).double_value(&[]),
            option_probs: Vec::<f64>::try_from(
                p.detach()
                    .mean_dim(0, false, Kind::Float)
                    .to_kind(Kind::Double),
            )
            .expect("a vector of option probabilities"),
        }
    }

    /// The policy's parameters, for the broadcast weights.
    pub(crate) fn named_policy(&self) -> Vec<(String, &Tensor)> {
        self.policy.named_params(POLICY_PREFIX)
    }

    /// Every tensor a checkpoint holds (networks, α_h), with their names.
    pub(crate) fn named_state(&self) -> Vec<(String, &Tensor)> {
        let mut named = self.named_policy();
        named.extend(named_mlps(CRITIC_PREFIX, &self.critics));
        named.extend(named_mlps(TARGET_PREFIX, &self.targets));
        named.push((LOG_ALPHA.to_owned(), &self.log_alpha));
        named
    }

    /// [`Self::named_state`], writable, in the same order, then the optimisers' moments.
    pub(crate) fn named_state_mut(&mut self) -> Vec<(String, &mut Tensor)> {
        let policy_names = policy_names(&self.policy);
        let critic_names = names_of(CRITIC_PREFIX, &self.critics);
        let target_names = names_of(TARGET_PREFIX, &self.targets);
        let mut named: Vec<(String, &mut Tensor)> = policy_names
            .into_iter()
            .zip(mlp_params_mut(std::slice::from_mut(&mut self.policy)))
            .collect();
        named.extend(
            critic_names
                .into_iter()
                .zip(mlp_params_mut(&mut self.critics)),
        );
        named.extend(
            target_names
                .into_iter()
                .zip(mlp_params_mut(&mut self.targets)),
        );
        named.push((LOG_ALPHA.to_owned(), &mut self.log_alpha));
        named.extend(crate::checkpoint::adam_named(
            "haar.adam.policy",
            &mut self.policy_opt,
        ));
        named.extend(crate::checkpoint::adam_named(
            "haar.adam.critic",
            &mut self.critic_opt,
        ));
        named.extend(crate::checkpoint::adam_named(
            "haar.adam.alpha",
            &mut self.alpha_opt,
        ));
        named
    }

    /// The optimisers' step counts (policy, critics, α_h).
    pub(crate) fn adam_steps(&self) -> Vec<u64> {
        vec![
            self.policy_opt.step,
            self.critic_opt.step,
            self.alpha_opt.step,
        ]
    }

    pub(crate) fn set_adam_steps(&mut self, steps: &[u64]) -> Result<()> {
        let [p, c, a] = steps else {
            return Err(AgentError::Invalid(format!(
                "a HAAR checkpoint has 3 high-level optimiser step counts, this one {}",
                steps.len()
            )));
        };
        (
            self.policy_opt.step,
            self.critic_opt.step,
            self.alpha_opt.step,
        ) = (*p, *c, *a);
        Ok(())
    }
}

/// The policy's parameters in [`Mlp::named_params`] order, writable (weights loading).
pub(crate) fn policy_named_mut(policy: &mut Mlp) -> Vec<(String, &mut Tensor)> {
    policy_names(policy)
        .into_iter()
        .zip(mlp_params_mut(std::slice::from_mut(policy)))
        .collect()
}

/// Picks an option from probabilities `probs` (`[n]`, on the host) with one uniform draw.
pub(crate) fn sample_option(probs: &[f32], rng: &mut ChaCha8Rng) -> usize {
    let u: f64 = rng.random();
    let mut acc = 0.0;
    for (o, &p) in probs.iter().enumerate() {
        acc += f64::from(p);
        if u < acc {
            return o;
        }
    }
    probs.len() - 1
}

/// HAAR's behaviour at a batch of states (one per environment): each environment without
/// an open block chooses an option (uniformly at random during the random phase, else from
/// π_h, sampled when `explore`, its most probable option otherwise) and opens a block there;
/// every environment then acts with its option's source, whose Gaussian at this state `out`
/// already holds: sampled when exploring, `tanh(mean)` otherwise.
#[allow(clippy::too_many_arguments)]
pub(crate) fn act_options(
    blocks: &mut OptionBlocks,
    rng: &mut ChaCha8Rng,
    high: &Mlp,
    options: usize,
    act_dim: usize,
    device: Device,
    obs: &[Vec<f64>],
    flat: &[f32],
    out: &mut [Act],
    explore: bool,
    random_phase: bool,
    low: Option<(&Actor, (f64, f64))>,
) -> Result<()> {
    let batch = obs.len();
    let choosing = (0..batch).any(|i| blocks.held(i).is_none());
    let probs = if choosing && !random_phase {
        Some(probs_at(high, flat, batch, device)?)
    } else {
        None
    };
    let a = act_dim;
    let mut chosen = Vec::with_capacity(batch);
    for (i, o) in out.iter_mut().enumerate() {
        let option = match blocks.held(i) {
            Some(option) => option,
            None => {
                let option = match &probs {
                    None => rng.random_range(0..options),
                    Some(p) if explore => sample_option(&p[i], rng),
                    Some(p) => best_option(&p[i]),
                };
                blocks.open(i, option, &obs[i]);
                option
            }
        };
        o.option = Some(option);
        chosen.push(option);
        if low.is_some() {
            continue;
        }
        let mean = &o.source_mean[option * a..(option + 1) * a];
        let log_std = &o.source_log_std[option * a..(option + 1) * a];
        o.action = if explore {
            mean.iter()
                .zip(log_std)
                .map(|(&m, &ls)| {
                    let z: f64 = rng.sample(rand_distr::StandardNormal);
                    (f64::from(m) + f64::from(ls).exp() * z).tanh()
                })
                .collect()
        } else {
            mean.iter().map(|&m| f64::from(m).tanh()).collect()
        };
    }
    if let Some((actor, bounds)) = low {
        // The fine-tuned low level: each option's source shifted by the residual.
        let pick = |v: &dyn Fn(&Act) -> &[f32]| {
            let data: Vec<f32> = out
                .iter()
                .zip(&chosen)
                .flat_map(|(o, &c)| v(o)[c * a..(c + 1) * a].iter().copied())
                .collect();
            Tensor::from_slice(&data)
                .view([batch as i64, a as i64])
                .to_device(device)
        };
        let (mean, log_std) = (pick(&|o| &o.source_mean), pick(&|o| &o.source_log_std));
        let d = flat.len() / batch.max(1);
        let x = Tensor::from_slice(flat)
            .view([batch as i64, d as i64])
            .to_device(device);
        let option = Tensor::from_slice(&chosen.iter().map(|&c| c as i64).collect::<Vec<_>>())
            .to_device(device);
        let pi =
            tch::no_grad(|| low_level_policy(actor, &x, &option, options, &mean, &log_std, bounds));
        let actions = if explore {
            let noise = normal(rng, &[batch as i64, a as i64], device);
            to_vec(&tch::no_grad(|| pi.sample(&noise).action))?
        } else {
            to_vec(&pi.mode())?
        };
        for (i, o) in out.iter_mut().enumerate() {
            o.action = actions[i * a..(i + 1) * a]
                .iter()
                .map(|&v| f64::from(v))
                .collect();
        }
    }
    Ok(())
}

/// The most probable option (the first of ties).
pub(crate) fn best_option(probs: &[f32]) -> usize {
    let mut best = 0;
    for (o, &p) in probs.iter().enumerate() {
        if p > probs[best] {
            best = o;
        }
    }
    best
}

/// The high level's probabilities at a batch of row-major states, `[B][n]` on the host.
pub(crate) fn probs_at(
    policy: &Mlp,
    flat: &[f32],
    batch: usize,
    device: Device,
) -> Result<Vec<Vec<f32>>> {
    let d = flat.len() / batch.max(1);
    let x = Tensor::from_slice(flat)
        .view([batch as i64, d as i64])
        .to_device(device);
    let (p, _) = tch::no_grad(|| option_probs(policy, &x));
    let n = p.size()[1] as usize;
    let v = to_vec(&p)?;
    Ok(v.chunks(n).map(<[f32]>::to_vec).collect())
}

/// The deterministic HAAR policy of an evaluation episode: the most probable option at the
/// first state of each block of k steps, and that source's `tanh(mean)` meanwhile.
#[derive(Debug, Clone, Default)]
pub(crate) struct EvalOption {
    held: Option<usize>,
    steps: u64,
}

impl EvalOption {
    /// A new episode: the next state chooses.
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    pub fn action(
        &mut self,
        policy: &Mlp,
        sources: &[Box<dyn SourcePolicy>],
        interval: u64,
        obs: &[f64],
        device: Device,
        low: Option<(&Actor, (f64, f64))>,
    ) -> Result<Vec<f64>> {
        if sources.is_empty() {
            return Err(AgentError::Invalid(
                "evaluating HAAR needs its source policies, its options: attach them to the \
                 agent (Agent::attach_sources) or build the EvalActor with them"
                    .into(),
            ));
        }
        let flat: Vec<f32> = obs.iter().map(|&x| x as f32).collect();
        let option = match self.held {
            Some(o) if self.steps < interval => o,
            _ => {
                let o = best_option(&probs_at(policy, &flat, 1, device)?[0]);
                (self.held, self.steps) = (Some(o), 0);
                o
            }
        };
        self.steps += 1;
        let source = sources.get(option).ok_or_else(|| {
            AgentError::Invalid(format!(
                "HAAR chose option {option} of {} sources",
                sources.len()
            ))
        })?;
        let out = source.gaussian(&flat, 1)?;
        let Some((actor, bounds)) = low else {
            return Ok(out.mean.iter().map(|&m| f64::from(m).tanh()).collect());
        };
        let a = out.mean.len() as i64;
        let x = Tensor::from_slice(&flat)
            .view([1, flat.len() as i64])
            .to_device(device);
        let pi = tch::no_grad(|| {
            low_level_policy(
                actor,
                &x,
                &Tensor::from_slice(&[option as i64]).to_device(device),
                sources.len(),
                &Tensor::from_slice(&out.mean).view([1, a]).to_device(device),
                &Tensor::from_slice(&out.log_std)
                    .view([1, a])
                    .to_device(device),
                bounds,
            )
        });
        Ok(to_vec(&pi.mode())?.into_iter().map(f64::from).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(i: usize, reward: f64, terminated: bool, truncated: bool) -> Transition {
        Transition {
            obs: vec![i as f64],
            action: vec![0.0],
            reward,
            next_obs: vec![i as f64 + 1.0],
            terminated,
            truncated,
            source_mean: Vec::new(),
            source_log_std: Vec::new(),
            extra: Vec::new(),
        }
    }

    #[test]
    fn a_block_encodes_and_decodes() {
        let b = BlockInfo {
            option: 2,
            reward: -1.5,
            steps: 7,
            terminated: true,
            last: false,
            start_obs: vec![0.5, 1.0],
            end_obs: vec![-2.0, 3.0],
        };
        let e = b.encode();
        assert_eq!(e.len(), BLOCK_FIELDS + 4);
        assert_eq!(BlockInfo::decode(&e, 2).unwrap(), b);
        assert!(!closes_block(&e));
        assert!(BlockInfo::decode(&e, 3).is_err());
    }

    #[test]
    fn blocks_close_after_k_steps_or_at_an_episode_end_and_flush_what_is_open() {
        let mut blocks = OptionBlocks::new(3);
        assert!(blocks.record(0, step(0, 1.0, false, false)).is_err());
        blocks.open(0, 1, &[0.0]);
        blocks.open(1, 0, &[10.0]);
        assert_eq!(
            (blocks.held(0), blocks.held(1), blocks.held(2)),
            (Some(1), Some(0), None)
        );
        assert!(
            blocks
                .record(0, step(0, 1.0, false, false))
                .unwrap()
                .is_empty()
        );
        assert!(
            blocks
                .record(0, step(1, 2.0, false, false))
                .unwrap()
                .is_empty()
        );
        let rows = blocks.record(0, step(2, 4.0, false, false)).unwrap();
        assert_eq!(rows.len(), 3);
        assert_eq!(blocks.held(0), None);
        for (i, r) in rows.iter().enumerate() {
            let b = BlockInfo::decode(&r.extra, 1).unwrap();
            assert_eq!(
                (b.option, b.reward, b.steps, b.terminated),
                (1, 7.0, 3, false)
            );
            assert_eq!(
                (b.start_obs.as_slice(), b.end_obs.as_slice()),
                (&[0.0][..], &[3.0][..])
            );
            assert_eq!(b.last, i == 2);
            assert_eq!(r.obs, vec![i as f64], "the steps keep their own transition");
        }
        // A terminal on the second step closes environment 1's block early, done.
        assert!(
            blocks
                .record(1, step(10, 0.5, false, false))
                .unwrap()
                .is_empty()
        );
        let rows = blocks.record(1, step(11, 0.25, true, false)).unwrap();
        let b = BlockInfo::decode(&rows[1].extra, 1).unwrap();
        assert_eq!(
            (b.option, b.reward, b.steps, b.terminated, b.last),
            (0, 0.75, 2, true, true)
        );
        // A time limit closes it early too, but bootstraps.
        blocks.open(1, 0, &[20.0]);
        let rows = blocks.record(1, step(20, 1.0, false, true)).unwrap();
        let b = BlockInfo::decode(&rows[0].extra, 1).unwrap();
        assert_eq!((b.steps, b.terminated, b.last), (1, false, true));
        // The end of a run hands out the open block's steps, bootstrapping.
        blocks.open(0, 2, &[5.0]);
        blocks.record(0, step(5, 3.0, false, false)).unwrap();
        assert!(!blocks.is_idle());
        let rows = blocks.flush();
        assert!(blocks.is_idle());
        let b = BlockInfo::decode(&rows[0].extra, 1).unwrap();
        assert_eq!(
            (b.option, b.reward, b.steps, b.terminated, b.last),
            (2, 3.0, 1, false, true)
        );
    }

    #[test]
    fn the_auxiliary_reward_is_the_block_advantage_spread_over_its_steps() {
        let t = |v: &[f32]| Tensor::from_slice(v);
        // Block 1: R_h = 2, τ = 10, V(s) = 1, V(s') = 3, γ = 0.9: (2 + 0.9^10 · 3 − 1) / 10.
        // Block 2: terminal, R_h = −1, τ = 4, V(s) = 0.5: (−1 − 0.5) / 4.
        let r = auxiliary_reward(
            &t(&[2.0, -1.0]),
            &t(&[10.0, 4.0]),
            &t(&[0.0, 1.0]),
            &t(&[1.0, 0.5]),
            &t(&[3.0, 100.0]),
            0.9,
        );
        let got: Vec<f32> = Vec::try_from(r).unwrap();
        let want = [
            (2.0 + 0.9f64.powi(10) * 3.0 - 1.0) / 10.0,
            (-1.0 - 0.5) / 4.0,
        ];
        for (g, w) in got.iter().zip(want) {
            assert!((f64::from(*g) - w).abs() < 1e-6, "{got:?} vs {want:?}");
        }
    }

    #[test]
    fn options_are_sampled_by_their_probabilities_and_the_best_is_the_mode() {
        let mut rng = crate::rng::rng_for(0, 0);
        let probs = [0.1f32, 0.6, 0.3];
        let mut counts = [0usize; 3];
        for _ in 0..10_000 {
            counts[sample_option(&probs, &mut rng)] += 1;
        }
        for (c, p) in counts.iter().zip(probs) {
            assert!(
                (*c as f64 / 10_000.0 - f64::from(p)).abs() < 0.02,
                "{counts:?}"
            );
        }
        assert_eq!(best_option(&probs), 1);
        assert_eq!(best_option(&[0.5, 0.5]), 0);
    }
}
