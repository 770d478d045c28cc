//! The learning core of `iob`: SAC, CUP and IOB (Li et al., "IOB: Integrating Optimization
//! Transfer and Behavior Transfer for Multi-Policy Reuse") in tch, and the MULTIPOLAR
//! baseline (Barekatain et al., IJCAI 2020), the HAAR baseline (Li et al., NeurIPS 2019)
//! and the MAMBA baseline (Cheng et al., NeurIPS 2020) on the same SAC backbone.
//!
//! Three roles, which `iob-runtime` wires in one process (`iob train`) or across processes
//! (`iob launch`):
//!
//! * the learner, [`Agent`]: the networks, the optimisers, α and the update (with its RNG
//!   stream and update count); it does not act, and holds the sources only for MULTIPOLAR
//!   and HAAR;
//! * replay, [`ReplayBuffer`]: what the environments' transitions go into and the learner
//!   samples from, owned by whoever runs the learner and lent to [`Agent::update`];
//! * the behaviour policy (Algorithm 1), [`Behavior`]: the source policies, the act RNG
//!   stream and the acting code. In one process it acts on the learner's current networks
//!   ([`Behavior::act`]); in an actor process, [`BehaviorPolicy`] is a [`Behavior`] with its
//!   own networks, loaded from the weights the learner broadcasts.
//!
//! A full checkpoint holds all three (see [`Agent::save_checkpoint`]).
//!
//! The modules:
//!
//! * [`policy`]: the tanh-Gaussian policy distribution (log-prob, analytic KL).
//! * [`nets`], [`ensemble`]: the actor, and the K-critic ensemble evaluated in one batched
//!   matmul (`min_k Q_θk`, eq. 8).
//! * [`guidance`]: the candidate set Π^s (eq. 5) and the guidance policy π_g (eq. 6).
//! * [`gating`]: the setup check, and when eq. 6 guidance is on.
//! * [`learner`]: [`Agent`], one gradient step of Algorithm 2 with the eq. 7 actor loss, on
//!   minibatches of a replay buffer it is lent; and [`Behavior::act`] on its networks.
//! * [`behavior`]: Behavior-π (Algorithm 1), the [`Behavior`] role, and the standalone
//!   [`BehaviorPolicy`] for actor processes that receive [`Weights`].
//! * [`multipolar`]: MULTIPOLAR's policy, the sources' actions aggregated with learned
//!   weights W plus a learned residual; W is one of the actor's parameters.
//! * [`haar`]: the HAAR baseline's high level (discrete SAC over the sources as options,
//!   each held for k steps) and its semi-MDP option blocks.
//! * [`mamba`]: MAMBA's value functions V^k of the sources, learned by Monte-Carlo
//!   regression on roll-in/roll-out episodes, and f^max = max_k V^k mixed into the TD
//!   target with λ.
//! * [`sources`]: source policies (exported actors, scripted controllers, random).
//! * [`replay`]: the replay buffer, which caches the sources' outputs per transition; f64
//!   [`Transition`]s from environments and f32 [`TransitionRows`] from the wire go in.
//! * [`adam`], [`checkpoint`], [`weights`]: optimiser state, exact resume, broadcasts.
//! * [`packnet`]: PackNet's owner masks, pruning and per-task views, for learning a
//!   sequence of tasks in one actor (the continual setting).
//! * [`distill`]: behaviour cloning of an expert into an actor (`iob sources distill`).
//! * [`evaluation`]: deterministic-policy evaluation (success rate, mean return), of the
//!   [`Agent`] or of an [`EvalActor`] loaded from its [`Weights`].
//! * [`bench`]: `iob bench learner`.
//!
//! SAC is IOB without sources; CUP is IOB with ε = 0 (no behaviour transfer). MULTIPOLAR is
//! SAC whose actor is built on the sources' actions; the learner then also holds the
//! sources ([`Agent::attach_sources`]), for the TD target's next states and evaluation.
//! HAAR is a discrete-SAC high level choosing a source as the option every k steps
//! ([`haar`]); its behaviour role holds each environment's option block, and its steps
//! reach replay once the block closes ([`Behavior::record`]).
//! MAMBA is SAC whose TD target bootstraps partly from the sources' best value, learned
//! from episodes that the environments' owners run with [`Rollouts`] and hand the learner
//! as [`ValueSample`]s ([`Agent::add_value_samples`]).

pub mod act;
pub mod adam;
pub mod behavior;
pub mod bench;
pub mod checkpoint;
pub mod device;
pub mod distill;
pub mod ensemble;
pub mod error;
pub mod evaluation;
pub mod gating;
pub mod guidance;
pub mod haar;
mod host;
pub mod learner;
pub mod mamba;
pub mod multipolar;
pub mod nets;
pub mod packnet;
pub mod phases;
pub mod policy;
pub mod replay;
pub mod rng;
pub mod sources;
pub mod weights;

pub use behavior::{Act, Behavior, BehaviorPolicy, Mode};
pub use bench::{BenchReport, LearnerBench, bench_learner};
pub use checkpoint::{Manifest, read_manifest};
pub use device::{parse_device, set_threads};
pub use distill::{Demonstrations, DistillOptions, Distilled, distill, mean_log_likelihood};
pub use error::{AgentError, Result};
pub use evaluation::{DeterministicPolicy, EvalActor, EvalResult, evaluate};
pub use guidance::Precision;
pub use learner::{Agent, CriticTarget, GuidanceScores, UpdateMetrics};
pub use mamba::{Rollouts, SourceValues, ValueSample};
pub use packnet::{PackNet, PackNetState, Phase, Released};
pub use replay::{ReplayBuffer, Transition, TransitionRows};
pub use sources::{
    ActorSource, RandomSource, ScriptedFn, ScriptedSource, SourceOutput, SourcePolicy,
    TaskIdSource, build_sources,
};
pub use weights::Weights;
