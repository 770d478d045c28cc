//! Typed run configuration: one TOML file (`configs/*.toml`) holds every hyper-parameter of
//! a run, parsed with serde into the structs below. Unknown keys and out-of-range values are
//! errors that name the key and the file. The defaults are the paper's Table 1.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

mod validate;

pub use validate::ConfigError;

/// A whole run: what to train on, how, with which sources, and how it is deployed.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    pub run: RunSection,
    pub env: EnvSection,
    pub agent: AgentConfig,
    /// Source policies for transfer; empty for plain SAC.
    pub sources: Vec<SourceConfig>,
    pub distributed: DistributedConfig,
    /// Set when this run is one task of a continual sequence (`iob continual run` writes
    /// it); absent from every other run's config.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub continual: Option<ContinualSection>,
}

/// How a sequence of tasks is learned in one network (`iob continual run`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ContinualMethod {
    /// One network trained on each task in turn, nothing protected.
    Finetune,
    /// PackNet (Mallya & Lazebnik 2018, as Continual World uses it): prune, retrain and
    /// freeze each task's actor weights; later tasks train only the released ones.
    Packnet,
    /// PackNet whose later tasks learn with IOB, the earlier tasks' PackNet policies their
    /// source policies (the paper's Algorithm 3).
    PacknetIob,
}

impl ContinualMethod {
    /// Whether the actor is packed with PackNet.
    pub fn packs(self) -> bool {
        matches!(self, Self::Packnet | Self::PacknetIob)
    }

    /// The name results folders and reports use.
    pub fn name(self) -> &'static str {
        match self {
            Self::Finetune => "finetune",
            Self::Packnet => "packnet",
            Self::PacknetIob => "packnet-iob",
        }
    }
}

/// One task of a continual sequence: which task of how many, and how it continues from the
/// task before. The task's one-hot id (`tasks` values) is appended to every observation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContinualSection {
    pub method: ContinualMethod,
    /// This run's task in the sequence, from 0.
    pub task_index: usize,
    /// Tasks in the sequence.
    pub tasks: usize,
    /// PackNet: the last this many environment steps of the task's budget retrain the
    /// weights it keeps after pruning (Continual World's `packnet_retrain_steps`).
    #[serde(default)]
    pub retrain_steps: u64,
    /// The final full checkpoint of the task before, whose networks (and PackNet masks)
    /// this task starts from; unset for the first task. With `packnet-iob`, source `k` of
    /// the run is task `k`'s policy, which sees its own task id.
    #[serde(default)]
    pub inherit: Option<PathBuf>,
    /// The tasks of the whole sequence, in order (for the curve below).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sequence: Vec<String>,
    /// At every evaluation, also evaluate every task of `sequence` (each through its
    /// PackNet view) on this many episodes, into `sequence.csv` (Figure 9's curve); 0: not.
    #[serde(default)]
    pub curve_episodes: usize,
}

/// Run-level settings: seed, budget, evaluation and checkpoint cadence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunSection {
    /// Name used for the run folder (`<out_dir>/<name>-<timestamp>`).
    pub name: String,
    pub seed: u64,
    /// Where run folders are created.
    pub out_dir: PathBuf,
    /// Environment steps to train for (all actors together).
    pub total_env_steps: u64,
    /// Evaluate the deterministic policy every this many environment steps (0: never).
    pub eval_every: u64,
    /// Episodes per evaluation (random goals; success = success at any step).
    pub eval_episodes: usize,
    /// Write a full checkpoint every this many environment steps (0: only at the end).
    pub checkpoint_every: u64,
    /// Also store the replay buffer in checkpoints (large, but makes resume exact).
    pub checkpoint_replay: bool,
    /// Write a row of training metrics every this many environment steps.
    pub log_every: u64,
    /// `cpu`, `cuda` or `cuda:N`.
    pub device: String,
    /// Intra-op threads for tch on CPU (0: leave libtorch's default).
    pub threads: usize,
    /// Stop `iob train` at the first evaluation whose success rate reaches this, in (0, 1]
    /// (unset: train for the whole budget). The summary says `stopped_at_success`. The
    /// distributed learner does not stop early. When set, the trainer waits for each
    /// evaluation's result before it trains on (also with `evaluator = "thread"`), so that
    /// the step it stops at does not depend on how fast the evaluation ran.
    pub stop_at_success: Option<f64>,
    /// Where evaluations run (see [`EvaluatorMode`]); either way `eval.csv`, the summary and
    /// checkpoints are the same, byte for byte.
    pub evaluator: EvaluatorMode,
}

/// Where the trainer and the learner run their evaluations.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EvaluatorMode {
    /// On an evaluator thread with its own environment and a copy of the actor taken at
    /// the evaluated step: training goes on meanwhile. Checkpoints and the end of the run
    /// wait for the evaluations submitted before them, so that the evaluation record saved
    /// with a checkpoint is complete.
    #[default]
    Thread,
    /// In the training loop, which waits for each evaluation (updates, and through
    /// backpressure the actors, stall meanwhile).
    Inline,
}

impl Default for RunSection {
    fn default() -> Self {
        Self {
            name: "run".into(),
            seed: 0,
            out_dir: "runs".into(),
            total_env_steps: 1_000_000,
            eval_every: 10_000,
            eval_episodes: 10,
            checkpoint_every: 100_000,
            checkpoint_replay: false,
            log_every: 1_000,
            device: "cpu".into(),
            threads: 0,
            stop_at_success: None,
            evaluator: EvaluatorMode::Thread,
        }
    }
}

/// Which environment the agent trains on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvSection {
    /// A Meta-World v3 task (`iob env list`) or `point-reach` (the tiny test task).
    pub task: String,
    /// Environments stepped by one actor (or by the single-process trainer).
    pub envs_per_actor: usize,
}

impl Default for EnvSection {
    fn default() -> Self {
        Self {
            task: "push-back-v3".into(),
            envs_per_actor: 1,
        }
    }
}

/// Which learning algorithm: SAC, CUP (= IOB with ε = 0), IOB, the MULTIPOLAR baseline
/// (Barekatain et al., IJCAI 2020: the frozen sources' actions aggregated with learned
/// weights, plus a learned residual, trained by SAC; `iob_agent::multipolar`), the HAAR
/// baseline (Li et al., NeurIPS 2019: a high-level discrete SAC policy choosing one source
/// as the option every `agent.haar_interval` steps, the low-level policies fine-tuned with
/// the advantage-based auxiliary reward; `iob_agent::haar`), or the MAMBA baseline (Cheng
/// et al., NeurIPS 2020: value functions of the sources learned from roll-in/roll-out
/// episodes, their state-wise maximum mixed into SAC's TD target with `mamba_lambda`;
/// `iob_agent::mamba`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algorithm {
    Sac,
    Cup,
    Iob,
    Multipolar,
    Haar,
    Mamba,
}

impl Algorithm {
    /// Whether the policy itself is built on the sources' actions (MULTIPOLAR), so that
    /// acting, evaluating and the TD target all need the source policies at hand.
    pub fn aggregates_sources(self) -> bool {
        self == Self::Multipolar
    }

    /// Whether the policy acts through the source policies (MULTIPOLAR, HAAR), so that the
    /// learner and the evaluator hold their own instances of them.
    pub fn acts_through_sources(self) -> bool {
        matches!(self, Self::Multipolar | Self::Haar)
    }

    /// Whether the policy is hierarchical (HAAR): an option held for `haar_interval` steps.
    pub fn is_hierarchical(self) -> bool {
        self == Self::Haar
    }

    /// Whether eq. 6 guidance (and eq. 7's KL) is part of the algorithm: CUP and IOB.
    pub fn uses_guidance(self) -> bool {
        matches!(self, Self::Cup | Self::Iob)
    }

    /// Whether the algorithm learns value functions of its sources from roll-in/roll-out
    /// episodes, whose roll-out steps the sources act (MAMBA).
    pub fn rolls_out_sources(self) -> bool {
        self == Self::Mamba
    }
}

/// Arithmetic of the no-grad guidance scoring (eq. 6). `Bf16` runs those critic
/// matmuls in bfloat16 (AMX on recent Xeons) and rescoring near-ties in fp32; everything
/// with gradients stays fp32. The test suite checks bf16 picks the same guidance as fp32 on
/// at least 99% of states. `Auto` is bf16 where the hardware has bf16 arithmetic (a CUDA
/// device, or a CPU with AVX512-BF16, which every AMX CPU has) and fp32 elsewhere: on a CPU
/// without it, bf16 is emulated and several times slower than fp32.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GuidancePrecision {
    #[default]
    Fp32,
    Bf16,
    Auto,
}

impl std::str::FromStr for GuidancePrecision {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "fp32" | "f32" => Ok(Self::Fp32),
            "bf16" => Ok(Self::Bf16),
            "auto" => Ok(Self::Auto),
            other => Err(format!(
                "unknown precision `{other}` (expected fp32, bf16 or auto)"
            )),
        }
    }
}

/// What the first `random_steps` environment steps act with.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Warmup {
    /// Uniformly random actions (SAC's and the paper's protocol).
    #[default]
    Random,
    /// The source policies, each for `warmup_block` consecutive steps in turn, sampled
    /// from their Gaussians. A departure from the paper (behaviour transfer before
    /// learning starts); it only applies to methods with sources, SAC stays random.
    Sources,
}

/// How β_s of eq. 7 depends on the state.
///
/// `Constant`: β_s = `beta` at every state, on the KL summed over action dimensions (the
/// paper's Table 1 read literally). `Advantage`: the form of the authors' CUP code,
/// β_s = `beta` · w(s) with w(s) = min(score(π_g) − score(π_tar), `beta_cap` · |score(π_tar)|)
/// (eq. 6 scores, no gradient), on the KL averaged over action dimensions; w(s) is zero
/// where the target policy wins, and capped.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BetaMode {
    #[default]
    Advantage,
    Constant,
}

/// Which part of KL(π_tar ‖ π_g) eq. 7 adds to the actor loss.
///
/// `Full`: the whole KL between the two Gaussians (the paper). `Mean`: only its term in
/// the means, Σ_j (μ_tar,j − μ_g,j)² / (2 σ_g,j²). Its gradient in π_tar's mean is the full
/// KL's, and it has none in π_tar's σ: the KL no longer pulls the target policy's entropy
/// toward a narrow source's, so the entropy is left to α alone. A departure.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum KlForm {
    #[default]
    Full,
    Mean,
}

/// The agent's hyper-parameters (paper, Table 1 and section 4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgentConfig {
    pub algorithm: Algorithm,
    /// Hidden layer widths of the actor (Table 1: 3 fully-connected layers of 400).
    pub actor_hidden: Vec<usize>,
    /// Hidden layer widths of each critic (Table 1: 3 fully-connected layers of 400).
    pub critic_hidden: Vec<usize>,
    /// Ensemble size K (eq. 8).
    pub critics: usize,
    pub batch_size: usize,
    /// Adam learning rate of actor, critics and α.
    pub learning_rate: f64,
    /// Discount γ.
    pub gamma: f64,
    /// Polyak rate τ of the target critics.
    pub tau: f64,
    /// Initial entropy weight α.
    pub init_alpha: f64,
    /// Adam learning rate of log α; `None` means `learning_rate`. How fast α falls sets
    /// the phase a scaled-down budget is in (docs/transfer.md, "Scaling the protocol").
    pub alpha_learning_rate: Option<f64>,
    /// Target entropy; `None` means −|A|.
    pub target_entropy: Option<f64>,
    /// Log-std bounds of the actor's Gaussian (kept inside smoothly).
    pub log_std_min: f64,
    pub log_std_max: f64,
    /// KL weight β_s of eq. 7 (see `beta_mode`).
    pub beta: f64,
    /// `advantage` (state-dependent β_s, the authors' code) or `constant`.
    pub beta_mode: BetaMode,
    /// Cap of the state-dependent weight, relative to |score(π_tar)| (`advantage` mode).
    pub beta_cap: f64,
    /// `full` (the paper's KL of eq. 7) or `mean` (its term in the means only; see `KlForm`).
    pub kl_form: KlForm,
    /// Probability ε that Behavior-π acts from the guidance policy (Algorithm 1).
    pub epsilon: f64,
    /// Environment steps the guidance policy chosen at a state acts for (IOB's Behavior-π).
    /// 1 is Algorithm 1: a coin and eq. 6 at every state. k > 1 is a departure: when the
    /// coin (probability ε / k, so that about the same share of steps is guided) comes up,
    /// the candidate eq. 6 picks there acts for k steps, or to the episode's end, before
    /// the next coin, so that a source's multi-step behaviour reaches replay.
    pub guidance_hold: u64,
    /// Actions sampled per candidate to estimate eq. 6.
    pub guidance_samples: usize,
    /// How much better than the target policy a source must score to be the guidance, as
    /// a fraction of |score(π_tar)|. 0 is eq. 6's argmax (the paper). m > 0 is a departure:
    /// a source is π_g at s only where score(source) − score(π_tar) > m·|score(π_tar)|,
    /// elsewhere π_tar is, so that near-ties decided by the critics' noise do not pull
    /// π_tar toward a weaker policy (in the KL of eq. 7 and in Behavior-π alike).
    pub guidance_margin: f64,
    /// Environment steps before guidance is used (the paper: 0.25M).
    pub guidance_start: u64,
    /// Arithmetic of the guidance scoring: `fp32` (exact, the default), `bf16`, or `auto`
    /// (bf16 where the hardware computes it natively, else fp32).
    pub guidance_precision: GuidancePrecision,
    /// Arithmetic of the target critics' forward in the TD target (no grad): `fp32` (the
    /// default), `bf16` (the bootstrap's critic matmuls in bfloat16, the policy's sample and
    /// log-probability in fp32), or `auto` (bf16 where the hardware computes it natively).
    pub td_target_precision: GuidancePrecision,
    /// Environment steps of uniformly random actions before the policy acts.
    pub random_steps: u64,
    /// What those first steps act with: `random` (the paper) or `sources` (a departure).
    pub warmup: Warmup,
    /// With `warmup = "sources"`, steps each source acts for before the next takes over
    /// (Meta-World's episode length, so that each warm-up episode follows one source).
    pub warmup_block: u64,
    /// Gradient updates per environment step (Algorithm 2), for `iob train` and for the
    /// distributed learner's rate limiter alike. Reverb calls this ratio
    /// `samples_per_insert`, but counts items: there one sample is one item, here one update
    /// samples a whole batch (`batch_size` transitions) per inserted transition, so Reverb's
    /// figure for the same run would be `updates_per_step · batch_size`. The former key
    /// `distributed.samples_per_insert` is deprecated: it is accepted when it equals this
    /// one (or stands in for it when this key is not written), refused when they differ, and
    /// never written into a resolved config.
    pub updates_per_step: f64,
    /// Transitions kept in replay.
    pub replay_capacity: usize,
    /// HAAR: environment steps k an option (a source) is held for before the high-level
    /// policy chooses again; an episode's end closes the block early.
    pub haar_interval: u64,
    /// HAAR: fine-tune the low-level policies (each initialised as its source: the source
    /// plus a zero-initialised residual) by SAC on the advantage-based auxiliary reward (the
    /// default, as in the paper); `false` keeps the sources frozen as the options.
    pub haar_finetune: bool,
    /// HAAR: the high level's target entropy, as a fraction of its largest, ln n.
    pub haar_entropy_fraction: f64,
    /// MAMBA's λ ∈ [0, 1] (`algorithm = "mamba"`): the TD target is
    /// `r + γ (1 - term) [λ V̄_soft(s') + (1 - λ) f^max(s')]`, so λ = 1 is SAC's target and
    /// λ = 0 bootstraps from the sources' best value alone (`iob_agent::mamba`).
    pub mamba_lambda: f64,
    /// MAMBA: the share of training episodes (each drawn with this probability) that roll
    /// in the learner to a uniformly drawn step and then roll out one uniformly chosen
    /// source to the episode's end, for the sources' Monte-Carlo value regression; the
    /// others are the learner's own. The paper alternates the two kinds: 0.5.
    pub mamba_rollout_share: f64,
}

impl Default for AgentConfig {
    fn default() -> Self {
        Self {
            algorithm: Algorithm::Iob,
            actor_hidden: vec![400, 400, 400],
            critic_hidden: vec![400, 400, 400],
            critics: 4,
            batch_size: 1280,
            learning_rate: 3e-4,
            gamma: 0.99,
            tau: 0.005,
            init_alpha: 1.0,
            alpha_learning_rate: None,
            target_entropy: None,
            log_std_min: -20.0,
            log_std_max: 2.0,
            beta: 30.0,
            beta_mode: BetaMode::Advantage,
            beta_cap: 3e-3,
            kl_form: KlForm::Full,
            epsilon: 0.2,
            guidance_hold: 1,
            guidance_samples: 5,
            guidance_margin: 0.0,
            guidance_start: 250_000,
            guidance_precision: GuidancePrecision::Fp32,
            td_target_precision: GuidancePrecision::Fp32,
            random_steps: 10_000,
            warmup: Warmup::Random,
            warmup_block: 500,
            updates_per_step: 1.0,
            replay_capacity: 1_000_000,
            haar_interval: 10,
            haar_finetune: true,
            haar_entropy_fraction: 0.5,
            mamba_lambda: 0.9,
            mamba_rollout_share: 0.5,
        }
    }
}

impl AgentConfig {
    /// ε as the algorithm uses it: CUP, SAC, MULTIPOLAR, HAAR and MAMBA never act from the
    /// guidance policy.
    pub fn effective_epsilon(&self) -> f64 {
        match self.algorithm {
            Algorithm::Iob => self.epsilon,
            Algorithm::Cup
            | Algorithm::Sac
            | Algorithm::Multipolar
            | Algorithm::Haar
            | Algorithm::Mamba => 0.0,
        }
    }
}

/// One source policy for transfer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum SourceConfig {
    /// A Meta-World scripted policy, wrapped as N(atanh(clip(a, ±clip)), σ).
    Scripted {
        task: String,
        #[serde(default = "default_scripted_sigma")]
        sigma: f64,
        #[serde(default = "default_scripted_clip")]
        clip: f64,
    },
    /// An actor exported by `iob` (safetensors).
    Checkpoint { path: PathBuf },
    /// A uniformly random policy (the paper's ablation).
    Random,
}

fn default_scripted_sigma() -> f64 {
    0.5
}
/// See `iob_metaworld::policies::DEFAULT_ATANH_CLIP` for why 0.9.
fn default_scripted_clip() -> f64 {
    0.9
}

/// Transport used for transitions and weights between actors and the learner.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Transport {
    /// Zero-copy shared memory on one host.
    Iceoryx2,
    /// gRPC streaming, across hosts.
    Grpc,
}

/// Deployment of the learner and actors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DistributedConfig {
    pub transport: Transport,
    /// Address the learner's gRPC service (status, and transitions with `grpc`) listens on.
    pub listen: String,
    /// Actors started by `iob launch`.
    pub actors: usize,
    /// Transitions per batch sent by an actor.
    pub batch_transitions: usize,
    /// Broadcast weights every this many updates.
    pub weights_every: u64,
    /// Deprecated spelling of `agent.updates_per_step` (the ratio the rate limiter keeps),
    /// read only to check old configs (resolved configs of earlier runs hold both keys);
    /// [`RunConfig::parse`] resolves it and leaves `None`, and it is never written.
    #[serde(rename = "samples_per_insert", default, skip_serializing)]
    deprecated_samples_per_insert: Option<f64>,
    /// How far (in env steps) the ratio may drift before the faster side waits.
    pub rate_tolerance: f64,
    /// Shared secret actors must present (gRPC metadata); empty: none.
    pub token: String,
    /// TLS certificate and key (PEM) for the gRPC server; both or neither.
    pub tls_cert: Option<PathBuf>,
    pub tls_key: Option<PathBuf>,
    /// CA certificate actors use to verify the learner.
    pub tls_ca: Option<PathBuf>,
}

impl Default for DistributedConfig {
    fn default() -> Self {
        Self {
            transport: Transport::Iceoryx2,
            listen: "127.0.0.1:50051".into(),
            actors: 2,
            batch_transitions: 64,
            weights_every: 100,
            deprecated_samples_per_insert: None,
            rate_tolerance: 1000.0,
            token: String::new(),
            tls_cert: None,
            tls_key: None,
            tls_ca: None,
        }
    }
}

impl RunConfig {
    /// Reads, parses and validates a config file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, ConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses and validates TOML text; `origin` names the file in errors.
    pub fn parse(text: &str, origin: &Path) -> Result<Self, ConfigError> {
        let mut config: RunConfig = toml::from_str(text).map_err(|err| ConfigError::Parse {
            path: origin.to_owned(),
            message: err.to_string(),
        })?;
        config
            .resolve_deprecated(text)
            .and_then(|()| config.validate())
            .map_err(|(key, message)| ConfigError::Invalid {
                path: origin.to_owned(),
                key,
                message,
            })?;
        Ok(config)
    }

    /// The resolved config as TOML, as written into a run folder.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("a RunConfig always serialises")
    }
}
