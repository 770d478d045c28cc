//! The learner role: SAC with a K-critic ensemble (eq. 2, eq. 8), plus IOB's guidance
//! regularisation (eq. 6, eq. 7), one gradient step at a time (Algorithm 2, lines 12-21).
//!
//! [`Agent`] owns the networks, the optimisers, α and the update, with the RNG stream it
//! draws from and the update count. It does not act: the behaviour role
//! ([`crate::Behavior`]: the sources and the act stream) acts on a borrowed view of its
//! current networks ([`Behavior::act`], defined here, where the networks are). It does not
//! own the replay buffer either: whoever runs the learner (the trainer, the
//! distributed learner) keeps a [`ReplayBuffer`] beside it, inserts into it, and lends it
//! to [`Agent::update`], which draws its minibatches from the agent's update stream. The
//! env step, which gates the random phase and the guidance, is the replay's count of
//! inserted transitions, passed in by the caller.

use iob_config::{AgentConfig, BetaMode, KlForm};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use crate::adam::Adam;
use crate::behavior::{Act, Acting, Behavior, Mode};
use crate::ensemble::Ensemble;
use crate::error::{AgentError, Result};
use crate::gating::{check_config, guidance_active};
use crate::guidance::{self, Precision};
use crate::haar::{self, EvalOption, HighLevel};
use crate::host::to_vec;
use crate::mamba::{self, SourceValues, ValueSample};
use crate::multipolar;
use crate::nets::Actor;
use crate::packnet::{PackNet, Released};
use crate::phases::{Laps, PhaseSeconds};
use crate::replay::{Batch, ReplayBuffer};
use crate::rng::{normal, rng_for, stream};
use crate::sources::{SourceOutput, SourcePolicy};
use crate::weights::{Weights, actor_params_mut};

mod state;

/// The critics' step of one update, kept for its metrics: each member's TD error, Q on the
/// critics' minibatches (detached) and the TD targets.
struct CriticStep {
    per_member: Tensor,
    q: Tensor,
    target: Tensor,
}

/// α's step of one update, kept for its metrics: its loss and the actor minibatch's log π.
struct EntropyStep {
    loss: Tensor,
    log_prob: Tensor,
}

/// What one `update()` did (logged per update; `guidance_fractions` is Figure 5's data).
/// The default is an update with no guidance and no MAMBA values, all figures 0.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateMetrics {
    /// Updates done so far, this one included.
    pub update: u64,
    /// Mean over the K members of each member's TD mean squared error.
    pub critic_loss: f64,
    /// eq. 7: SAC actor loss + β · KL.
    pub actor_loss: f64,
    /// SAC's `E[α log π - min_k Q]` alone.
    pub sac_actor_loss: f64,
    /// `E_s[KL(π_tar || π_g)]`, when guidance is active.
    pub kl: Option<f64>,
    pub alpha: f64,
    pub alpha_loss: f64,
    /// `-E[log π(a|s)]` on the actor minibatch.
    pub entropy: f64,
    /// Statistics of `Q_θk(s, a)` on the critics' minibatches, all members.
    pub q_mean: f64,
    pub q_min: f64,
    pub q_max: f64,
    /// Mean TD target `r + γ (1 - term) V̄(s')`.
    pub target_mean: f64,
    /// Fraction of actor-minibatch states whose guidance was each candidate: sources in
    /// order, then the target policy; empty while guidance is off.
    pub guidance_fractions: Vec<f64>,
    /// MAMBA: the mean least-squares loss of the V^k fitted in this update (`None` for
    /// the other algorithms, and while no V^k has a minibatch of samples).
    #[serde(default)]
    pub value_loss: Option<f64>,
    /// MAMBA: the mean f^max(s') of the critics' minibatches, once it is defined.
    #[serde(default)]
    pub f_max_mean: Option<f64>,
    /// HAAR: the high level's mean probability of each option (the sources, in order) over
    /// its minibatch's block-start states; empty for the other algorithms.
    #[serde(default)]
    pub option_probs: Vec<f64>,
    /// HAAR: the high level's α_h (with fine-tuned skills `alpha` is the low level's).
    #[serde(default)]
    pub high_alpha: Option<f64>,
    /// Mean over states of β_s / β (1 with `beta_mode = "constant"`), when guidance is active.
    pub beta_weight: Option<f64>,
    /// Share of states with β_s > 0, when guidance is active.
    pub beta_active_share: Option<f64>,
    /// Mean best-minus-second eq. 6 score margin, when guidance is active.
    pub score_margin: Option<f64>,
}

/// The critics' TD target at some transitions ([`Agent::critic_target`]), per transition.
#[derive(Debug, Clone, PartialEq)]
pub struct CriticTarget {
    /// y, as the critics regress on it.
    pub target: Vec<f32>,
    /// `min_k Q̄_k(s', a') - α log π(a'|s')`.
    pub soft_bootstrap: Vec<f32>,
    /// MAMBA's `f^max(s')`, where defined.
    pub f_max: Option<Vec<f32>>,
}

/// The learning state of one run: networks, optimisers, α, the update RNG stream and the
/// update count (the replay buffer it learns from is its caller's, and acting is the
/// behaviour role's, see the module comment).
pub struct Agent {
    cfg: AgentConfig,
    obs_dim: usize,
    act_dim: usize,
    device: Device,
    seed: u64,
    actor: Actor,
    critics: Ensemble,
    targets: Ensemble,
    log_alpha: Tensor,
    actor_opt: Adam,
    critic_opt: Adam,
    alpha_opt: Adam,
    /// The number of source policies whose outputs replay caches per transition (the
    /// candidates of eq. 5 are these and the target policy).
    sources: usize,
    /// The source policies themselves, for MULTIPOLAR only ([`Self::attach_sources`]): its
    /// policy at the TD target's next states, which replay holds no source outputs for,
    /// and at the states it is evaluated at. Empty otherwise.
    source_policies: Vec<Box<dyn SourcePolicy>>,
    /// MAMBA's V^k of the sources, their optimisers and samples ([`crate::mamba`]); `None`
    /// for the other algorithms.
    values: Option<SourceValues>,
    /// Draws the minibatch indices and the noise of every update, in a fixed order.
    update_rng: ChaCha8Rng,
    updates: u64,
    precision: Precision,
    /// Precision of the target critics in the TD target (`agent.td_target_precision`).
    td_precision: Precision,
    /// HAAR's high level (`None` for the other algorithms), which its updates train.
    pub(crate) haar: Option<HighLevel>,
    /// HAAR's option held while evaluating (a deterministic episode in progress).
    eval_option: EvalOption,
    /// The owner masks of the actor's weights when it learns a task sequence with PackNet
    /// ([`Self::enable_packnet`]); `None` otherwise.
    packnet: Option<PackNet>,
    /// The phases' wall time summed over updates while timing is on ([`Self::time_phases`]).
    phase_seconds: Option<PhaseSeconds>,
}

/// eq. 6 at chosen states ([`Agent::guidance_scores_at`]), `[C][B]` each, the target
/// policy last.
#[derive(Debug, Clone, PartialEq)]
pub struct GuidanceScores {
    /// `mean_m [min_k Q_θk(s, a_m) − α log π(a_m|s)]`, the score the guidance maximises.
    pub score: Vec<Vec<f64>>,
    /// `mean_m min_k Q_θk(s, a_m)` with the same actions: the score without its entropy
    /// term, so that `score − q` is what `−α log π` adds.
    pub q: Vec<Vec<f64>>,
    /// `mean_m mean_k Q_θk(s, a_m)` with the same actions: the ensemble's mean where eq. 8
    /// takes its minimum, so that `q_mean − q` is the members' disagreement.
    pub q_mean: Vec<Vec<f64>>,
}

impl Agent {
    /// A fresh agent (Algorithm 2, lines 2-4) learning from transitions that cache the
    /// outputs of `sources` source policies (the policies themselves are the behaviour
    /// role's, [`Behavior::new`], which checks them against the task). All initial weights
    /// come from `seed`.
    pub fn new(
        cfg: &AgentConfig,
        obs_dim: usize,
        act_dim: usize,
        sources: usize,
        device: Device,
        seed: u64,
    ) -> Result<Self> {
        check_config(cfg, obs_dim, act_dim, sources)?;
        let mut init = rng_for(seed, stream::INIT);
        let actor = multipolar::build_actor(cfg, obs_dim, act_dim, sources, &mut init, device);
        // Each Q_θk is drawn independently; Q_θ̄k ← Q_θk (line 3).
        let critics = Ensemble::new(
            cfg.critics,
            haar::low_level_obs_dim(cfg, obs_dim, sources),
            act_dim,
            &cfg.critic_hidden,
            &mut init,
            device,
        );
        let targets = critics.deep_copy();
        // HAAR's high level, drawn after everything SAC draws.
        let haar = cfg
            .algorithm
            .is_hierarchical()
            .then(|| HighLevel::new(cfg, obs_dim, sources, &mut init, device));
        let values = cfg
            .algorithm
            .rolls_out_sources()
            .then(|| SourceValues::new(cfg, obs_dim, sources, seed, device));
        let log_alpha = Tensor::from_slice(&[cfg.init_alpha.ln() as f32])
            .to_device(device)
            .set_requires_grad(true);
        let lr = cfg.learning_rate;
        Ok(Self {
            actor_opt: Adam::new(&actor.params(), lr),
            critic_opt: Adam::new(&critics.params(), lr),
            alpha_opt: Adam::new(&[&log_alpha], cfg.alpha_learning_rate.unwrap_or(lr)),
            cfg: cfg.clone(),
            obs_dim,
            act_dim,
            device,
            seed,
            actor,
            critics,
            targets,
            log_alpha,
            sources,
            source_policies: Vec::new(),
            values,
            update_rng: rng_for(seed, stream::UPDATE),
            updates: 0,
            precision: guidance::resolve(cfg.guidance_precision, device),
            td_precision: guidance::resolve(cfg.td_target_precision, device),
            haar,
            eval_option: EvalOption::default(),
            packnet: None,
            phase_seconds: None,
        })
    }

    /// Turns the timing of [`Self::update`]'s phases on (from zero) or off. Off by default:
    /// on CUDA each phase boundary waits for the device.
    pub fn time_phases(&mut self, on: bool) {
        self.phase_seconds = on.then(PhaseSeconds::default);
    }

    /// The phases' seconds summed over the updates since timing was turned on.
    pub fn phase_seconds(&self) -> Option<PhaseSeconds> {
        self.phase_seconds
    }

    /// HAAR's high level (`None` for the other algorithms).
    pub fn high_level(&self) -> Option<&HighLevel> {
        self.haar.as_ref()
    }

    pub fn config(&self) -> &AgentConfig {
        &self.cfg
    }
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }
    pub fn device(&self) -> Device {
        self.device
    }
    /// Gradient updates done.
    pub fn updates(&self) -> u64 {
        self.updates
    }
    /// An empty replay buffer for this agent's transitions: `agent.replay_capacity` rows of
    /// its observation, action and source sizes.
    pub fn new_replay(&self) -> ReplayBuffer {
        ReplayBuffer::new(
            self.cfg.replay_capacity,
            self.obs_dim,
            self.act_dim,
            self.sources,
        )
        .with_extra(haar::extra_dim(&self.cfg, self.obs_dim))
    }
    /// The number of source policies whose outputs the agent's transitions cache.
    pub fn source_count(&self) -> usize {
        self.sources
    }

    /// Hands the learner its own instances of the source policies, in the behaviour role's
    /// order. MULTIPOLAR's policy is built on their actions, and the learner needs them
    /// where replay has no cached outputs: the TD target's next states, and evaluation.
    /// The other algorithms never query them (attach none). Refuses sources that do not
    /// fit the agent.
    pub fn attach_sources(&mut self, sources: Vec<Box<dyn SourcePolicy>>) -> Result<()> {
        multipolar::check_sources(&sources, self.sources, self.obs_dim, self.act_dim)?;
        self.source_policies = sources;
        Ok(())
    }

    /// The sources' pre-tanh means at `obs [B, D]` (`[n, B, A]`), for MULTIPOLAR; `None`
    /// for the algorithms whose policy does not take them.
    fn source_means_at(&self, obs: &Tensor) -> Result<Option<Tensor>> {
        if !self.cfg.algorithm.aggregates_sources() {
            return Ok(None);
        }
        if self.source_policies.is_empty() {
            return Err(AgentError::Invalid(
                "MULTIPOLAR's learner needs its own source policies (Agent::attach_sources) \
                 to act at states replay holds no source outputs for"
                    .into(),
            ));
        }
        multipolar::source_means_at(&self.source_policies, obs, self.device).map(Some)
    }

    /// MAMBA's value functions of the sources (`None` for the other algorithms).
    pub fn source_values(&self) -> Option<&SourceValues> {
        self.values.as_ref()
    }

    /// One least-squares step of each MAMBA V^k that has a minibatch of samples (what every
    /// [`Self::update`] does first), drawn from the update stream; the mean loss, `None`
    /// while none has (and for the other algorithms).
    pub fn fit_source_values(&mut self) -> Option<f64> {
        let values = self.values.as_mut()?;
        values.fit(&mut self.update_rng)
    }

    /// Adds MAMBA's Monte-Carlo samples of the sources' values (from [`mamba::Rollouts`]);
    /// refused for the other algorithms, and for samples that do not fit.
    pub fn add_value_samples(&mut self, samples: &[ValueSample]) -> Result<()> {
        let values = self.values.as_mut().ok_or_else(|| {
            AgentError::Invalid(format!(
                "value samples of the sources are MAMBA's; this agent is {:?}",
                self.cfg.algorithm
            ))
        })?;
        samples.iter().try_for_each(|s| values.push(s))
    }

    /// The soft bootstrap `min_k Q̄_k(s', a') - α log π(a'|s')`, `a' = π`'s sample with
    /// `noise`, at next states `next_obs [N, D]`: `[N]`.
    fn soft_bootstrap(&self, next_obs: &Tensor, noise: &Tensor, alpha: f64) -> Result<Tensor> {
        // MULTIPOLAR's π(·|s') is built on the sources' actions at s', which replay does not
        // cache (it holds them at s): the attached sources give them.
        let next_sources = self.source_means_at(next_obs)?;
        let next_pi =
            tch::no_grad(|| multipolar::policy(&self.actor, next_obs, next_sources.as_ref()))?;
        Ok(tch::no_grad(|| {
            let next = next_pi.sample(noise);
            // In bf16 only the critics' matmuls are rounded: a' and log π(a'|s') stay fp32,
            // and the min over members comes back as f32.
            let low;
            let targets = match self.td_precision {
                Precision::Bf16 => {
                    low = self.targets.to_kind(Kind::BFloat16);
                    &low
                }
                Precision::Fp32 | Precision::Auto => &self.targets,
            };
            let state_part = targets.state_part(next_obs);
            let q_next =
                targets.min_q_chunked(&state_part, &next.action.unsqueeze(0), guidance::CHUNK_ROWS);
            q_next.view([-1]) - next.log_prob * alpha
        }))
    }

    /// The critics' TD target at given transitions, as [`Self::update`] computes it, with
    /// the noise of a' drawn from `noise_seed` (diagnostics and tests): the target, the soft
    /// bootstrap it is built on, and MAMBA's f^max(s') where defined.
    pub fn critic_target(
        &self,
        reward: &[f32],
        next_obs: &[Vec<f32>],
        terminated: &[bool],
        noise_seed: u64,
    ) -> Result<CriticTarget> {
        let n = reward.len();
        if next_obs.len() != n
            || terminated.len() != n
            || next_obs.iter().any(|o| o.len() != self.obs_dim)
        {
            return Err(AgentError::Invalid(
                "critic_target needs one next state of the observation size and one terminal \
                 flag per reward"
                    .into(),
            ));
        }
        let dev = self.device;
        let flat: Vec<f32> = next_obs.iter().flatten().copied().collect();
        let next = Tensor::from_slice(&flat)
            .view([n as i64, self.obs_dim as i64])
            .to_device(dev);
        let r = Tensor::from_slice(reward).to_device(dev);
        let d: Vec<f32> = terminated.iter().map(|&t| f32::from(u8::from(t))).collect();
        let d = Tensor::from_slice(&d).to_device(dev);
        let mut rng = rng_for(noise_seed, stream::UPDATE);
        let noise = normal(&mut rng, &[n as i64, self.act_dim as i64], dev);
        let soft = self.soft_bootstrap(&next, &noise, self.alpha())?;
        let f_max = tch::no_grad(|| self.values.as_ref().and_then(|v| v.f_max(&next)));
        let target = tch::no_grad(|| {
            mamba::td_target(
                &r,
                &d,
                &soft,
                f_max.as_ref(),
                self.cfg.mamba_lambda,
                self.cfg.gamma,
            )
        });
        Ok(CriticTarget {
            target: to_vec(&target)?,
            soft_bootstrap: to_vec(&soft)?,
            f_max: f_max.as_ref().map(to_vec).transpose()?,
        })
    }

    /// The source policies attached for MULTIPOLAR (empty otherwise).
    pub(crate) fn source_policies(&self) -> &[Box<dyn SourcePolicy>] {
        &self.source_policies
    }
    pub fn alpha(&self) -> f64 {
        self.log_alpha.double_value(&[0]).exp()
    }
    /// Precision of the no-grad guidance scoring (fp32 by default; `Auto` is resolved
    /// for this agent's device).
    pub fn set_guidance_precision(&mut self, precision: Precision) {
        self.precision = guidance::resolve(precision, self.device);
    }

    /// The precision the guidance scoring runs in (never `Auto`).
    pub fn guidance_precision(&self) -> Precision {
        self.precision
    }

    /// Precision of the target critics' forward in the TD target (fp32 by default; `Auto`
    /// is resolved for this agent's device).
    pub fn set_td_target_precision(&mut self, precision: Precision) {
        self.td_precision = guidance::resolve(precision, self.device);
    }

    /// The precision the TD target's critics run in (never `Auto`).
    pub fn td_target_precision(&self) -> Precision {
        self.td_precision
    }

    /// The target entropy H̄: the configured value, or −|A|.
    pub fn target_entropy(&self) -> f64 {
        self.cfg.target_entropy.unwrap_or(-(self.act_dim as f64))
    }

    /// Whether `update()` has data in `replay`: a full batch, and the random-action phase
    /// over (counted in transitions ever inserted).
    pub fn ready_to_update(&self, replay: &ReplayBuffer) -> bool {
        self.ready_with(replay.len(), replay.inserted())
    }

    /// [`Self::ready_to_update`] for a replay that holds `stored` transitions of the
    /// `inserted` ever put in (to judge a batch row by row before inserting it whole).
    pub fn ready_with(&self, stored: usize, inserted: u64) -> bool {
        stored >= self.cfg.batch_size && inserted >= self.cfg.random_steps
    }

    /// Refuses a replay buffer whose rows are not this agent's transitions.
    fn check_replay(&self, replay: &ReplayBuffer) -> Result<()> {
        let theirs = (
            replay.obs_dim(),
            replay.act_dim(),
            replay.sources(),
            replay.extra_dim(),
        );
        let ours = (
            self.obs_dim,
            self.act_dim,
            self.sources,
            haar::extra_dim(&self.cfg, self.obs_dim),
        );
        if theirs != ours {
            return Err(AgentError::Invalid(format!(
                "the replay buffer holds transitions of (obs, action, sources, extra) sizes \
                 {theirs:?}, this agent's are {ours:?}"
            )));
        }
        Ok(())
    }

    /// A view of the current networks for Behavior-π (no copies).
    pub(crate) fn acting(&self) -> Acting<'_> {
        Acting {
            cfg: &self.cfg,
            actor: &self.actor,
            critics: Some(&self.critics),
            alpha: self.alpha(),
            device: self.device,
            precision: self.precision,
            high: self.haar.as_ref().map(|h| &h.policy),
        }
    }

    /// The target policy's pre-tanh mean and log-std at a batch of states (row-major).
    pub fn policy_at(&self, obs: &[Vec<f64>]) -> Result<SourceOutput> {
        let flat: Vec<f32> = obs
            .iter()
            .flat_map(|o| o.iter().map(|&x| x as f32))
            .collect();
        if flat.len() != obs.len() * self.obs_dim {
            return Err(AgentError::Invalid(format!(
                "observations must have {} values each",
                self.obs_dim
            )));
        }
        let x = Tensor::from_slice(&flat)
            .view([obs.len() as i64, self.obs_dim as i64])
            .to_device(self.device);
        let means = self.source_means_at(&x)?;
        let d = tch::no_grad(|| multipolar::policy(&self.actor, &x, means.as_ref()))?;
        Ok(SourceOutput {
            mean: to_vec(&d.mean)?,
            log_std: to_vec(&d.log_std)?,
        })
    }

    /// One gradient step (Algorithm 2 lines 13-20) on minibatches of `replay`; `env_step`
    /// gates the guidance.
    pub fn update(&mut self, replay: &ReplayBuffer, env_step: u64) -> Result<UpdateMetrics> {
        self.check_replay(replay)?;
        if replay.is_empty() {
            return Err(AgentError::Invalid(
                "update() called with an empty replay buffer".into(),
            ));
        }
        if self.haar.is_some() {
            return self.update_high_level(replay);
        }
        let (k, b, a) = (
            self.cfg.critics as i64,
            self.cfg.batch_size as i64,
            self.act_dim as i64,
        );
        let d = self.obs_dim as i64;
        let (gamma, alpha) = (self.cfg.gamma, self.alpha());
        let dev = self.device;
        let mut laps = Laps::new(self.phase_seconds.is_some(), dev);

        // MAMBA: first one least-squares step of each V^k on its Monte-Carlo returns.
        let value_loss = self.fit_source_values();
        if self.values.is_some() {
            laps.lap(|p| &mut p.values);
        }
        // Line 13: K minibatches, one per critic.
        let cb = replay.sample((k * b) as usize, &mut self.update_rng, dev);
        laps.lap(|p| &mut p.replay);
        let next_noise = normal(&mut self.update_rng, &[k * b, a], dev);
        // y = r + γ (1 - terminated) (min_k Q_θ̄k(s', a') - α log π(a'|s')), a' ~ π(·|s');
        // MAMBA mixes f^max(s') into the bracket with weight 1 - λ (crate::mamba).
        // Truncated transitions are not terminal and bootstrap.
        let v_next = self.soft_bootstrap(&cb.next_obs, &next_noise, alpha)?;
        let f_max = tch::no_grad(|| self.values.as_ref().and_then(|v| v.f_max(&cb.next_obs)));
        let target = tch::no_grad(|| {
            mamba::td_target(
                &cb.reward,
                &cb.terminated,
                &v_next,
                f_max.as_ref(),
                self.cfg.mamba_lambda,
                gamma,
            )
            .view([k, b])
        });
        laps.lap(|p| &mut p.td_target);
        let q = self
            .critics
            .forward_each(&cb.obs.view([k, b, d]), &cb.action.view([k, b, a]));
        let critic = self.critic_step(q, target);
        laps.lap(|p| &mut p.critics);

        // Line 15: a minibatch for π_tar and α.
        let ab = replay.sample(b as usize, &mut self.update_rng, dev);
        laps.lap(|p| &mut p.replay);
        // MULTIPOLAR's policy at s aggregates the sources' outputs replay cached there.
        let pi = multipolar::policy(&self.actor, &ab.obs, Some(&ab.source_mean))?;
        let noise = normal(&mut self.update_rng, &[b, a], dev);
        let sample = pi.sample(&noise);
        let frozen = self.critics.detached();
        let q_pi = frozen
            .forward_shared(&frozen.state_part(&ab.obs), &sample.action.unsqueeze(0))
            .amin(0, false)
            .view([-1]);
        let sac_loss = (&sample.log_prob * alpha - q_pi).mean(Kind::Float);

        // Lines 16-17: candidates Π^s (eq. 5) from the cached source outputs and the target
        // policy; π_g by eq. 6 with the critics just updated. The hard copy π̄_tar of the
        // target policy is synchronised after every actor update (line 20), so at this
        // point it equals π_tar: we use π_tar's own (detached) outputs as that candidate
        // instead of storing a second network.
        let mut fractions = Vec::new();
        let (mut kl_value, mut beta_weight, mut beta_active_share, mut margin) =
            (None, None, None, None);
        let mut actor_loss = sac_loss.shallow_clone();
        laps.lap(|p| &mut p.actor);
        if guidance_active(&self.cfg, self.sources, env_step) {
            let cands = guidance::candidate_set(&ab.source_mean, &ab.source_log_std, &pi);
            let c = self.sources as i64 + 1;
            let m = self.cfg.guidance_samples as i64;
            let g_noise = normal(&mut self.update_rng, &[c, m, b, a], dev);
            let g = guidance::select(
                &self.critics,
                &ab.obs,
                &cands,
                &g_noise,
                alpha,
                self.precision,
                self.cfg.guidance_margin,
            );
            fractions = guidance::selection_fractions(&g.choice, c as usize);
            margin = Some(guidance::score_margin(&g.score));
            // eq. 7: L_actor + E_s[β_s KL(π_tar(·|s) || π_g(·|s))].
            let kl = match self.cfg.kl_form {
                KlForm::Full => pi.kl(&g.policy),
                KlForm::Mean => pi.kl_mean_term(&g.policy),
            };
            kl_value = Some(kl.mean(Kind::Float).double_value(&[]));
            let regulariser = match self.cfg.beta_mode {
                BetaMode::Constant => {
                    (beta_weight, beta_active_share) = (Some(1.0), Some(1.0));
                    kl.mean(Kind::Float)
                }
                BetaMode::Advantage => {
                    let w = guidance::advantage_weight(&g.score, &g.choice, self.cfg.beta_cap);
                    beta_weight = Some(w.mean(Kind::Float).double_value(&[]));
                    beta_active_share = Some(
                        w.gt(0.0)
                            .to_kind(Kind::Float)
                            .mean(Kind::Float)
                            .double_value(&[]),
                    );
                    // The KL per action dimension, as the authors' code averages it.
                    (w * kl / a as f64).mean(Kind::Float)
                }
            };
            // Not `+=`: tch adds in place, and `actor_loss` shares `sac_loss`'s storage,
            // so the logged SAC part would take on the regulariser.
            actor_loss = &actor_loss + regulariser * self.cfg.beta;
            laps.lap(|p| &mut p.guidance);
        }
        // Line 18.
        let mut actor_grads =
            Tensor::run_backward(&[&actor_loss], &self.actor.params(), false, false);
        if let Some(packnet) = &self.packnet {
            // Only the current task's weights learn; the others keep their values exactly.
            packnet.mask_gradients(&mut actor_grads)?;
        }
        self.actor_opt
            .step(&mut actor_params_mut(&mut self.actor), &actor_grads);
        if let Some(packnet) = &self.packnet {
            packnet.enforce(&mut actor_params_mut(&mut self.actor))?;
        }
        // Line 19.
        let entropy = self.alpha_step(&sample.log_prob);
        // Line 20 is implicit: the target-policy candidate is read from π_tar itself.
        self.updates += 1;
        laps.lap(|p| &mut p.actor);
        if let Some(total) = self.phase_seconds.as_mut() {
            total.add(&laps.seconds);
        }

        Ok(UpdateMetrics {
            sac_actor_loss: sac_loss.double_value(&[]),
            kl: kl_value,
            guidance_fractions: fractions,
            value_loss,
            f_max_mean: f_max
                .as_ref()
                .map(|f| f.mean(Kind::Float).double_value(&[])),
            beta_weight,
            beta_active_share,
            score_margin: margin,
            ..self.sac_step_metrics(&critic, &actor_loss, &entropy)
        })
    }

    /// Lines 13-14 after the TD targets: one Adam step of the K critics on their TD errors
    /// (member k's loss depends only on θ_k, so the sum trains them independently), then
    /// Polyak averaging of every target critic.
    fn critic_step(&mut self, q: Tensor, target: Tensor) -> CriticStep {
        let per_member = (&q - &target).square().mean_dim(1, false, Kind::Float);
        let critic_loss = per_member.sum(Kind::Float);
        let grads = Tensor::run_backward(&[&critic_loss], &self.critics.params(), false, false);
        self.critic_opt.step(&mut self.critics.params_mut(), &grads);
        self.targets.polyak_from(&self.critics, self.cfg.tau);
        CriticStep {
            per_member,
            q: q.detach(),
            target,
        }
    }

    /// Line 19: one Adam step on L_entropy(α) = E[-α log π(a|s) - α H̄] (eq. 2), α = exp(log α),
    /// from the actor minibatch's log-probabilities.
    fn alpha_step(&mut self, log_prob: &Tensor) -> EntropyStep {
        let log_prob = log_prob.detach();
        let loss = (self.log_alpha.exp() * (-&log_prob - self.target_entropy())).mean(Kind::Float);
        let grad = Tensor::run_backward(&[&loss], &[&self.log_alpha], false, false);
        self.alpha_opt.step(&mut [&mut self.log_alpha], &grad);
        EntropyStep { loss, log_prob }
    }

    /// What every SAC-style step reports: the members' TD errors, Q on the critics'
    /// minibatch and the TD targets, the actor loss (also as the SAC loss), α's loss and the
    /// policy's entropy; the guidance and MAMBA fields empty, for the caller to fill.
    fn sac_step_metrics(
        &self,
        critic: &CriticStep,
        actor_loss: &Tensor,
        entropy: &EntropyStep,
    ) -> UpdateMetrics {
        let actor_loss = actor_loss.double_value(&[]);
        UpdateMetrics {
            update: self.updates,
            critic_loss: critic.per_member.mean(Kind::Float).double_value(&[]),
            actor_loss,
            sac_actor_loss: actor_loss,
            alpha: self.alpha(),
            alpha_loss: entropy.loss.double_value(&[]),
            entropy: -entropy.log_prob.mean(Kind::Float).double_value(&[]),
            q_mean: critic.q.mean(Kind::Float).double_value(&[]),
            q_min: critic.q.min().double_value(&[]),
            q_max: critic.q.max().double_value(&[]),
            target_mean: critic.target.mean(Kind::Float).double_value(&[]),
            ..UpdateMetrics::default()
        }
    }

    /// HAAR's update: one discrete-SAC step of the high level ([`crate::haar`]) on a
    /// minibatch of closed blocks, drawn from the update stream. The low level is frozen.
    fn update_high_level(&mut self, replay: &ReplayBuffer) -> Result<UpdateMetrics> {
        let batch = replay
            .sample_where(
                self.cfg.batch_size,
                &mut self.update_rng,
                self.device,
                haar::closes_block,
            )
            .ok_or_else(|| {
                AgentError::Invalid("HAAR: replay holds no closed option block yet".into())
            })?;
        let h = self.haar.as_mut().expect("HAAR's high level");
        let m = h.update(&self.cfg, &batch);
        let high_alpha = Some(h.alpha());
        if self.cfg.haar_finetune {
            // The low level learns from the auxiliary reward of the high level just updated.
            let low = self.update_low_level(replay)?;
            return Ok(UpdateMetrics {
                option_probs: m.option_probs,
                high_alpha,
                ..low
            });
        }
        self.updates += 1;
        let h = self.haar.as_ref().expect("HAAR's high level");
        Ok(UpdateMetrics {
            update: self.updates,
            critic_loss: m.critic_loss,
            actor_loss: m.policy_loss,
            sac_actor_loss: m.policy_loss,
            kl: None,
            alpha: h.alpha(),
            alpha_loss: m.alpha_loss,
            entropy: m.entropy,
            q_mean: m.q.mean(Kind::Float).double_value(&[]),
            q_min: m.q.min().double_value(&[]),
            q_max: m.q.max().double_value(&[]),
            target_mean: m.target_mean,
            option_probs: m.option_probs,
            high_alpha,
            ..UpdateMetrics::default()
        })
    }

    /// HAAR's low-level step (`agent.haar_finetune`): SAC on the advantage-based auxiliary
    /// reward ([`haar::auxiliary_reward`], from the high level's soft values at each step's
    /// block ends) for the option-conditioned policies ([`haar::low_level_policy`]: each
    /// source plus the shared residual, the actor) and the shared option-conditioned
    /// critics Q(s, o, a). The next state keeps the step's option (Q of the option held).
    /// Counts one update; reports the low level's SAC metrics.
    fn update_low_level(&mut self, replay: &ReplayBuffer) -> Result<UpdateMetrics> {
        let (k, b, a) = (
            self.cfg.critics as i64,
            self.cfg.batch_size as i64,
            self.act_dim as i64,
        );
        let n = self.sources;
        let d = haar::low_level_obs_dim(&self.cfg, self.obs_dim, n) as i64;
        let (gamma, alpha, dev) = (self.cfg.gamma, self.alpha(), self.device);
        let bounds = (self.cfg.log_std_min, self.cfg.log_std_max);
        if self.source_policies.is_empty() {
            return Err(AgentError::Invalid(
                "HAAR's fine-tuning needs the learner's own source policies \
                 (Agent::attach_sources) at next states"
                    .into(),
            ));
        }
        let h = self.haar.as_ref().expect("HAAR's high level");
        let cb = replay.sample((k * b) as usize, &mut self.update_rng, dev);
        let [option, reward_h, steps, term_h, start, end] = h.block_columns(&cb);
        let r_aux = haar::auxiliary_reward(
            &reward_h,
            &steps,
            &term_h,
            &h.soft_value(&start),
            &h.soft_value(&end),
            gamma,
        );
        let (next_mean, next_log_std) =
            haar::source_gaussians_at(&self.source_policies, &cb.next_obs, dev)?;
        let next_noise = normal(&mut self.update_rng, &[k * b, a], dev);
        let next_in = haar::with_option(&cb.next_obs, &option, n);
        let target = tch::no_grad(|| {
            let next_pi = haar::low_level_policy(
                &self.actor,
                &cb.next_obs,
                &option,
                n,
                &haar::pick_option(&next_mean, &option),
                &haar::pick_option(&next_log_std, &option),
                bounds,
            );
            let next = next_pi.sample(&next_noise);
            let state_part = self.targets.state_part(&next_in);
            let q_next = self.targets.min_q_chunked(
                &state_part,
                &next.action.unsqueeze(0),
                guidance::CHUNK_ROWS,
            );
            let v_next = q_next.view([-1]) - next.log_prob * alpha;
            let not_done = cb.terminated.ones_like() - &cb.terminated;
            (&r_aux + not_done * v_next * gamma).view([k, b])
        });
        let obs_in = haar::with_option(&cb.obs, &option, n);
        let q = self
            .critics
            .forward_each(&obs_in.view([k, b, d]), &cb.action.view([k, b, a]));
        let critic = self.critic_step(q, target);

        let ab = replay.sample(b as usize, &mut self.update_rng, dev);
        let h = self.haar.as_ref().expect("HAAR's high level");
        let [option, ..] = h.block_columns(&ab);
        let pi = haar::low_level_policy(
            &self.actor,
            &ab.obs,
            &option,
            n,
            &haar::pick_option(&ab.source_mean, &option),
            &haar::pick_option(&ab.source_log_std, &option),
            bounds,
        );
        let noise = normal(&mut self.update_rng, &[b, a], dev);
        let sample = pi.sample(&noise);
        let frozen = self.critics.detached();
        let q_pi = frozen
            .forward_shared(
                &frozen.state_part(&haar::with_option(&ab.obs, &option, n)),
                &sample.action.unsqueeze(0),
            )
            .amin(0, false)
            .view([-1]);
        let actor_loss = (&sample.log_prob * alpha - q_pi).mean(Kind::Float);
        let actor_grads = Tensor::run_backward(&[&actor_loss], &self.actor.params(), false, false);
        self.actor_opt
            .step(&mut actor_params_mut(&mut self.actor), &actor_grads);
        let entropy = self.alpha_step(&sample.log_prob);
        self.updates += 1;
        Ok(self.sac_step_metrics(&critic, &actor_loss, &entropy))
    }

    /// The weights actor processes need: actor, α, for ε > 0 the critics (Algorithm 1
    /// scores candidates with them), and HAAR's high-level policy. Versioned by the update
    /// count.
    pub fn weights(&self) -> Result<Weights> {
        let mut named = self.actor.named_params();
        if self.cfg.effective_epsilon() > 0.0 {
            named.extend(self.critics.named_params("critic"));
        }
        named.push(("log_alpha".into(), &self.log_alpha));
        if let Some(h) = &self.haar {
            named.extend(h.named_policy());
        }
        Weights::collect(self.updates, &named)
    }

    /// The actor's weights alone (what an evaluator needs; for HAAR with its high-level
    /// policy), versioned by the update count.
    pub fn actor_weights(&self) -> Result<Weights> {
        let mut named = self.actor.named_params();
        if let Some(h) = &self.haar {
            named.extend(h.named_policy());
        }
        Weights::collect(self.updates, &named)
    }

    /// HAAR's deterministic action at `obs` (the option held for k steps of the episode);
    /// `None` for the other algorithms.
    pub(crate) fn hierarchical_action(&mut self, obs: &[f64]) -> Option<Result<Vec<f64>>> {
        let h = self.haar.as_ref()?;
        let low = self
            .cfg
            .haar_finetune
            .then_some((&self.actor, (self.cfg.log_std_min, self.cfg.log_std_max)));
        Some(self.eval_option.action(
            &h.policy,
            &self.source_policies,
            self.cfg.haar_interval,
            obs,
            self.device,
            low,
        ))
    }

    /// A new evaluation episode (HAAR chooses an option at its first state).
    pub(crate) fn start_eval_episode(&mut self) {
        self.eval_option.reset();
    }

    /// Overwrites actor (and critics, α where present) with broadcast weights.
    pub fn load_weights(&mut self, weights: &Weights) -> Result<()> {
        if let Some(h) = &mut self.haar {
            weights.load_named(haar::policy_named_mut(&mut h.policy))?;
        }
        let mut alpha = self.alpha();
        let mut has_critics = false;
        weights.load_into(
            &mut self.actor,
            Some(&mut self.critics),
            &mut alpha,
            &mut has_critics,
        )?;
        tch::no_grad(|| {
            self.log_alpha
                .copy_(&Tensor::from_slice(&[alpha.ln() as f32]).to_device(self.device))
        });
        Ok(())
    }

    /// Starts learning a sequence of `tasks` tasks with PackNet ([`crate::packnet`]): from
    /// now on, updates train only the current task's actor weights. The agent is at task 0.
    /// MULTIPOLAR's actor (built on its sources) is refused.
    pub fn enable_packnet(&mut self, tasks: usize) -> Result<()> {
        if self.actor.aggregation.is_some() {
            return Err(AgentError::Invalid(
                "PackNet packs a plain actor, not MULTIPOLAR's".into(),
            ));
        }
        self.packnet = Some(PackNet::new(&self.actor.params(), tasks)?);
        Ok(())
    }

    /// The PackNet masks, when the agent learns with PackNet.
    pub fn packnet(&self) -> Option<&PackNet> {
        self.packnet.as_ref()
    }

    fn packnet_mut(&mut self) -> Result<&mut PackNet> {
        self.packnet
            .as_mut()
            .ok_or_else(|| AgentError::Invalid("this agent does not learn with PackNet".into()))
    }

    /// Prunes the current task's actor weights ([`PackNet::prune`]) and resets the
    /// optimisers, so that retraining starts from fresh moments. Returns what each weight
    /// matrix released.
    pub fn packnet_prune(&mut self) -> Result<Vec<Released>> {
        let packnet = self
            .packnet
            .as_mut()
            .ok_or_else(|| AgentError::Invalid("this agent does not learn with PackNet".into()))?;
        let released = packnet.prune(&mut actor_params_mut(&mut self.actor))?;
        self.reset_optimisers();
        Ok(released)
    }

    /// Freezes the current (pruned) task and moves PackNet to the next one.
    pub fn packnet_next_task(&mut self) -> Result<()> {
        let params: Vec<Tensor> = self
            .actor
            .params()
            .iter()
            .map(|p| p.shallow_clone())
            .collect();
        let refs: Vec<&Tensor> = params.iter().collect();
        self.packnet_mut()?.next_task(&refs)
    }

    /// The actor's weights as task `j` sees them (PackNet's view: the weights owned by
    /// tasks `≤ j`, the others zero); the actor as it stands without PackNet.
    pub fn task_actor_weights(&self, j: usize) -> Result<Weights> {
        let Some(packnet) = &self.packnet else {
            return self.actor_weights();
        };
        let named = self.actor.named_params();
        let params: Vec<&Tensor> = named.iter().map(|(_, t)| *t).collect();
        let view = packnet.view(&params, j)?;
        let named_view: Vec<(String, &Tensor)> = named
            .iter()
            .map(|(n, _)| n.clone())
            .zip(view.iter())
            .collect();
        Weights::collect(self.updates, &named_view)
    }

    /// Fresh Adam states (moments and step counts) for the actor, the critics and α, as at
    /// construction.
    pub fn reset_optimisers(&mut self) {
        let lr = self.cfg.learning_rate;
        self.actor_opt = Adam::new(&self.actor.params(), lr);
        self.critic_opt = Adam::new(&self.critics.params(), lr);
        self.alpha_opt = Adam::new(
            &[&self.log_alpha],
            self.cfg.alpha_learning_rate.unwrap_or(lr),
        );
    }

    /// Member-wise distance between two critics of the ensemble, `mean |θ_i - θ_j|` over
    /// all their parameters (diagnostics; tests check members stay different).
    pub fn critic_member_distance(&self, i: usize, j: usize) -> f64 {
        let mut total = 0.0;
        let mut count = 0.0;
        for p in self.critics.params() {
            let diff = (p.get(i as i64) - p.get(j as i64)).abs();
            total += diff.sum(Kind::Double).double_value(&[]);
            count += diff.numel() as f64;
        }
        total / count
    }

    /// eq. 6's score of every candidate at each state of `obs`, `[C][B]` (the policies of
    /// `sources` in order, the target policy last), with this agent's critics, α and
    /// `agent.guidance_samples` actions per candidate drawn from a stream of `seed`: which
    /// policy the guidance would pick at states the caller chose (`iob sources probe`).
    /// The agent's own RNG streams are left as they are. With `target_critics` the scores
    /// use the slowly moving target critics Q_θ̄k instead of the critics eq. 6 uses in the
    /// update (what the authors' CUP code scores with; a diagnostic here).
    pub fn guidance_scores_at(
        &self,
        sources: &[Box<dyn SourcePolicy>],
        obs: &[Vec<f64>],
        seed: u64,
        target_critics: bool,
    ) -> Result<GuidanceScores> {
        if !self.cfg.algorithm.uses_guidance() {
            return Err(AgentError::Invalid(format!(
                "eq. 6 scores are IOB's and CUP's; this agent is {:?}",
                self.cfg.algorithm
            )));
        }
        if sources.len() != self.sources {
            return Err(AgentError::Invalid(format!(
                "the agent was trained with {} sources, {} given",
                self.sources,
                sources.len()
            )));
        }
        let (b, d, a) = (obs.len(), self.obs_dim, self.act_dim);
        if let Some(bad) = obs.iter().find(|o| o.len() != d) {
            return Err(AgentError::Invalid(format!(
                "observations must have {d} values each, got {}",
                bad.len()
            )));
        }
        if b == 0 {
            let empty = vec![Vec::new(); self.sources + 1];
            return Ok(GuidanceScores {
                score: empty.clone(),
                q: empty.clone(),
                q_mean: empty,
            });
        }
        let flat: Vec<f32> = obs.iter().flatten().map(|&x| x as f32).collect();
        let obs = Tensor::from_slice(&flat)
            .view([b as i64, d as i64])
            .to_device(self.device);
        let (mean, log_std) = haar::source_gaussians_at(sources, &obs, self.device)?;
        let (score, q, q_mean) = tch::no_grad(|| {
            let pi = self.actor.forward(&obs);
            let candidates = guidance::candidate_set(&mean, &log_std, &pi);
            let c = sources.len() as i64 + 1;
            let m = self.cfg.guidance_samples as i64;
            let mut rng = rng_for(seed, stream::UPDATE);
            let noise = normal(&mut rng, &[c, m, b as i64, a as i64], self.device);
            let critics = if target_critics {
                &self.targets
            } else {
                &self.critics
            };
            let with_alpha =
                |alpha| guidance::scores(critics, &obs, &candidates, &noise, alpha, self.precision);
            // The same actions with α = 0: the critics' part of each score alone.
            (
                with_alpha(self.alpha()),
                with_alpha(0.0),
                guidance::mean_q(critics, &obs, &candidates, &noise),
            )
        });
        let rows = |t: &Tensor| -> Result<Vec<Vec<f64>>> {
            (0..=sources.len())
                .map(|i| {
                    Ok(to_vec(&t.get(i as i64))?
                        .into_iter()
                        .map(f64::from)
                        .collect())
                })
                .collect()
        };
        Ok(GuidanceScores {
            score: rows(&score)?,
            q: rows(&q)?,
            q_mean: rows(&q_mean)?,
        })
    }

    pub(crate) fn update_rng(&self) -> &ChaCha8Rng {
        &self.update_rng
    }

    /// The target policy's network (crate diagnostics: [`crate::bench::guidance_agreement`]).
    pub(crate) fn actor_net(&self) -> &Actor {
        &self.actor
    }

    /// The critic ensemble (crate diagnostics: [`crate::bench::guidance_agreement`]).
    pub(crate) fn critic_nets(&self) -> &Ensemble {
        &self.critics
    }

    /// A minibatch of `batch` rows of `replay` drawn from the update RNG stream, on the
    /// agent's device (crate diagnostics: [`crate::bench::guidance_agreement`]).
    pub(crate) fn sample_update_batch(&mut self, replay: &ReplayBuffer, batch: usize) -> Batch {
        replay.sample(batch, &mut self.update_rng, self.device)
    }

    /// Standard normal noise of `shape` drawn from the update RNG stream, on the agent's
    /// device (crate diagnostics: [`crate::bench::guidance_agreement`]).
    pub(crate) fn update_noise(&mut self, shape: &[i64]) -> Tensor {
        normal(&mut self.update_rng, shape, self.device)
    }
}

/// The behaviour role acting beside the learner in one process: on the learner's networks
/// as they stand (Behavior-π, Algorithm 1; [`crate::behavior`] holds the code).
impl Behavior {
    /// Refuses a learner whose transitions are not this behaviour's: other observation or
    /// action sizes, or another number of sources.
    pub(crate) fn check_agent(&self, agent: &Agent) -> Result<()> {
        let theirs = (agent.obs_dim, agent.act_dim, agent.sources);
        let ours = (self.obs_dim(), self.act_dim(), self.source_count());
        if theirs != ours {
            return Err(AgentError::Invalid(format!(
                "the agent learns from transitions of (obs, action, sources) sizes {theirs:?}, \
                 this behaviour policy makes {ours:?}"
            )));
        }
        Ok(())
    }

    /// Behavior-π at a batch of states with `agent`'s current networks (the single-process
    /// trainer, every step); `env_step` (the transitions inserted so far) gates the random
    /// phase and the guidance, as in [`crate::BehaviorPolicy::act`]. Returns what to cache
    /// with each transition.
    pub fn act(
        &mut self,
        agent: &Agent,
        obs: &[Vec<f64>],
        mode: Mode,
        env_step: u64,
    ) -> Result<Vec<Act>> {
        self.check_agent(agent)?;
        self.act_on(&agent.acting(), obs, mode, env_step)
    }
}
