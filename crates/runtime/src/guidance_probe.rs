//! Which policy eq. 6 would pick, at the states each candidate visits (`iob sources probe`).
//!
//! A run's guidance shares (`updates.csv`) say how often each source won, over replay's
//! states. They cannot say whether the guidance picks a source *where that source does the
//! task*. The probe loads a run's latest checkpoint (critics, α, target policy), lets each
//! candidate of eq. 5 (every source and the target policy) act deterministically on the
//! run's task for some episodes, and scores every candidate at every state visited, with
//! the checkpoint's critics, as the guidance does in the update: so it shows, for example,
//! whether a source that succeeds on the target wins the states of its own successful
//! episodes.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use iob_agent::{Agent, Behavior, DeterministicPolicy, GuidanceScores, SourcePolicy};
use iob_env::Environment;
use serde::{Deserialize, Serialize};

use crate::envs::{make_run_env, make_sources};
use crate::run_end::Resumable;

/// The name of the target policy among the candidates (as in `updates.csv`).
pub const TARGET: &str = "target";

/// What `iob sources probe` was asked to do.
#[derive(Debug, Clone)]
pub struct ProbeRequest {
    pub run_dir: PathBuf,
    /// Episodes each candidate acts.
    pub episodes: usize,
    /// Seeds the episodes' goals (each candidate sees the same ones) and eq. 6's samples.
    pub seed: u64,
    /// States of each successful source episode, and of each of the target policy's
    /// episodes, at which the critics are checked against Monte-Carlo returns
    /// ([`OneStep`]); 0 skips the check.
    pub one_step_states: usize,
    /// Score with the target critics Q_θ̄k instead of the critics the update's eq. 6 uses.
    pub target_critics: bool,
}

/// `iob sources probe --json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Probe {
    pub run_dir: PathBuf,
    pub task: String,
    pub algorithm: String,
    /// The env step of the checkpoint probed.
    pub env_step: u64,
    pub alpha: f64,
    /// Whether the scores came from the target critics (`--target-critics`).
    pub target_critics: bool,
    /// The run's `agent.guidance_margin`, with which the wins are counted (0: eq. 6's argmax).
    #[serde(default)]
    pub guidance_margin: f64,
    /// The candidates, the sources first and the target policy last (eq. 5's order).
    pub candidates: Vec<String>,
    /// One entry per candidate acting.
    pub rollouts: Vec<Rollout>,
}

/// The episodes one candidate acted, and what eq. 6 made of the states it visited.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Rollout {
    /// The candidate that acted (`tanh` of its mean).
    pub policy: String,
    pub episodes: usize,
    pub success_rate: f64,
    pub mean_return: f64,
    /// The share of the visited states at which each candidate has the largest score.
    pub wins: BTreeMap<String, f64>,
    /// The same over the states of the successful episodes, up to the first success
    /// (empty when no episode succeeded): what the guidance says along a path that works.
    pub wins_until_success: BTreeMap<String, f64>,
    /// Mean over the visited states of each candidate's score minus the target policy's.
    pub advantage_over_target: BTreeMap<String, f64>,
    /// The same for the critics' part of the score alone (`min_k Q`, no `−α log π`): the
    /// rest of the difference is the entropy term.
    pub q_over_target: BTreeMap<String, f64>,
    /// The same with the ensemble's mean instead of its minimum (eq. 8): where it differs
    /// from `q_over_target`, the members disagree more on one candidate's actions.
    pub mean_q_over_target: BTreeMap<String, f64>,
    /// For a source, the critics against Monte-Carlo returns at states of its successful
    /// episodes (`None` for the target policy, or with no success or no states asked).
    pub one_step: Option<OneStep>,
    /// For the target policy, the same check of every source at states of the target
    /// policy's own episodes (up to the first success, else to the end): the states the
    /// agent's replay holds, where eq. 6's choice shapes the update (empty for a source,
    /// or with no states asked).
    pub one_step_by_source: BTreeMap<String, OneStep>,
}

/// What eq. 6 compares at a state, measured by Monte-Carlo instead of by the critics: the
/// source's action then the target policy, against the target policy throughout. The
/// critics estimate Q^π_tar, so the first gap is what they should see; following the source
/// throughout is what the source's behaviour is worth there, which no score of eq. 6
/// contains. Returns are discounted with the run's γ, every action deterministic (`tanh`
/// of the mean), from states `t` of a successful source episode up to its first success,
/// or of a target policy's episode up to its first success or its end.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OneStep {
    pub states: usize,
    /// Mean of G(source's action, then π_tar) − G(π_tar).
    pub return_gap: f64,
    /// Mean of the critics' min-Q of the source's minus the target policy's, at the same
    /// states (the `q_over_target` of those states).
    pub critic_gap: f64,
    /// The same with the ensemble's mean Q instead of its minimum.
    pub critic_mean_gap: f64,
    /// The share of those states at which the two gaps have the same sign.
    pub sign_agreement: f64,
    /// Mean G following the source throughout.
    pub source_return: f64,
    /// Mean G following the target policy throughout.
    pub target_return: f64,
}

/// Runs the probe; fails, saying what is missing, on a folder that is not an IOB or CUP
/// run with a checkpoint.
pub fn probe(req: &ProbeRequest) -> Result<Probe> {
    if req.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let Resumable {
        config, checkpoint, ..
    } = Resumable::open(&req.run_dir)?;
    if !config.agent.algorithm.uses_guidance() {
        bail!(
            "{} is a {:?} run: only IOB and CUP runs pick a guidance policy (eq. 6)",
            req.run_dir.display(),
            config.agent.algorithm
        );
    }
    iob_agent::set_threads(config.run.threads);
    let mut env = make_run_env(&config)?;
    let (obs_dim, act_dim) = (env.obs_dim(), env.action_dim());
    let (cfg, seed) = (&config.agent, config.run.seed);
    let mut behavior = Behavior::new(
        cfg,
        obs_dim,
        act_dim,
        make_sources(&config, obs_dim, act_dim)?,
        seed,
    )
    .context("cannot build the behaviour policy")?;
    let device = iob_agent::parse_device(&config.run.device)?;
    let mut agent = Agent::new(cfg, obs_dim, act_dim, behavior.source_count(), device, seed)
        .context("cannot build the agent")?;
    let mut replay = agent.new_replay();
    agent
        .load_checkpoint(&checkpoint, &mut replay, &mut behavior)
        .with_context(|| format!("cannot load {}", checkpoint.display()))?;
    let env_step = iob_agent::read_manifest(&checkpoint)?
        .state
        .map_or(0, |state| state.env_steps);
    let sources = make_sources(&config, obs_dim, act_dim)?;
    let mut candidates: Vec<String> = sources.iter().map(|s| s.name().to_owned()).collect();
    candidates.push(TARGET.to_owned());

    let gamma = config.agent.gamma;
    let target = sources.len();
    let mut rollouts = Vec::with_capacity(candidates.len());
    for actor in 0..candidates.len() {
        let mut acted = Acted::default();
        let mut checks = OneStepSums::default();
        let mut checks_by_source: Vec<OneStepSums> =
            (0..target).map(|_| OneStepSums::default()).collect();
        for e in 0..req.episodes as u64 {
            let seed = req.seed + e;
            let act = |agent: &mut Agent, who: usize, obs: &[f64]| match sources.get(who) {
                Some(source) => source_action(source.as_ref(), obs),
                None => Ok(agent.deterministic_action(obs)?),
            };
            agent.start_episode();
            let episode = run_episode(&mut env, seed, |obs| act(&mut agent, actor, obs))?;
            let scores = agent.guidance_scores_at(
                &sources,
                &episode.states,
                req.seed,
                req.target_critics,
            )?;
            acted.add(&episode, &scores, cfg.guidance_margin);
            let mut from_t = |agent: &mut Agent, t: usize, first: usize, then: usize| {
                agent.start_episode();
                discounted_return(
                    &mut env,
                    seed,
                    &episode.actions[..t],
                    &episode.states[t],
                    gamma,
                    |k, obs| act(agent, if k == 0 { first } else { then }, obs),
                )
            };
            if actor == target {
                // Where the agent itself goes: would one source action there be worth more
                // than the target policy's, and do the critics say so?
                let until = episode.first_success.unwrap_or(episode.states.len() - 1);
                for t in spread(until, req.one_step_states) {
                    // The target policy throughout is the episode itself from t.
                    let target_throughout = discounted(&episode.rewards[t..], gamma);
                    for (source, sums) in checks_by_source.iter_mut().enumerate() {
                        sums.add(
                            from_t(&mut agent, t, source, target)? - target_throughout,
                            scores.q[source][t] - scores.q[target][t],
                            scores.q_mean[source][t] - scores.q_mean[target][t],
                            from_t(&mut agent, t, source, source)?,
                            target_throughout,
                        );
                    }
                }
                continue;
            }
            let Some(until) = episode.first_success else {
                continue;
            };
            for t in spread(until, req.one_step_states) {
                let target_throughout = from_t(&mut agent, t, target, target)?;
                checks.add(
                    from_t(&mut agent, t, actor, target)? - target_throughout,
                    scores.q[actor][t] - scores.q[target][t],
                    scores.q_mean[actor][t] - scores.q_mean[target][t],
                    // The source throughout is the episode itself from t (replays are exact).
                    discounted(&episode.rewards[t..], gamma),
                    target_throughout,
                );
            }
        }
        let mut rollout = acted.summary(&candidates[actor], &candidates, req.episodes);
        rollout.one_step = checks.summary();
        rollout.one_step_by_source = candidates
            .iter()
            .zip(&checks_by_source)
            .filter_map(|(name, sums)| Some((name.clone(), sums.summary()?)))
            .collect();
        rollouts.push(rollout);
    }
    Ok(Probe {
        run_dir: req.run_dir.clone(),
        task: config.env.task.clone(),
        algorithm: format!("{:?}", config.agent.algorithm).to_lowercase(),
        env_step,
        alpha: agent.alpha(),
        target_critics: req.target_critics,
        guidance_margin: cfg.guidance_margin,
        candidates,
        rollouts,
    })
}

/// The probe as a table, one row per candidate acting.
pub fn render(probe: &Probe) -> String {
    let mut out = format!(
        "{} ({} on {}, checkpoint at env step {}, alpha {:.3e}{})\n\
         wins: the share of the visited states at which each candidate is eq. 6's choice{}\n\n",
        probe.run_dir.display(),
        probe.algorithm,
        probe.task,
        probe.env_step,
        probe.alpha,
        if probe.target_critics {
            ", scored with the target critics"
        } else {
            ""
        },
        if probe.guidance_margin > 0.0 {
            format!(
                " (a source only where it beats the target's score by more than {} of its \
                 magnitude, the run's guidance_margin)",
                probe.guidance_margin
            )
        } else {
            String::new()
        }
    );
    let names = probe.candidates.join(" / ");
    out += &format!(
        "| acting | success | mean return | wins ({names}) | wins until success | score − target's | min Q − target's | mean Q − target's |\n\
         | --- | ---: | ---: | --- | --- | --- | --- | --- |\n"
    );
    let shares = |m: &BTreeMap<String, f64>, digits: usize| {
        if m.is_empty() {
            return "–".to_owned();
        }
        probe
            .candidates
            .iter()
            .map(|c| format!("{:.digits$}", m.get(c).copied().unwrap_or(0.0)))
            .collect::<Vec<_>>()
            .join(" / ")
    };
    let mut checks = String::new();
    let mut at_target = String::new();
    let check_row = |name: &str, c: &OneStep| {
        format!(
            "| {} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.0} | {:.0} |\n",
            name,
            c.states,
            c.return_gap,
            c.critic_gap,
            c.critic_mean_gap,
            c.sign_agreement,
            c.source_return,
            c.target_return
        )
    };
    for r in &probe.rollouts {
        if let Some(c) = &r.one_step {
            checks += &check_row(&r.policy, c);
        }
        for source in &probe.candidates {
            if let Some(c) = r.one_step_by_source.get(source) {
                at_target += &check_row(source, c);
            }
        }
        out += &format!(
            "| {} | {:.2} | {:.0} | {} | {} | {} | {} | {} |\n",
            r.policy,
            r.success_rate,
            r.mean_return,
            shares(&r.wins, 2),
            shares(&r.wins_until_success, 2),
            shares(&r.advantage_over_target, 1),
            shares(&r.q_over_target, 1),
            shares(&r.mean_q_over_target, 1),
        );
    }
    let header = "| source | states | G(source's action, then target) − G(target) | critics' min Q − target's | mean Q − target's | same sign (min Q) | G(source throughout) | G(target throughout) |\n\
                  | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n";
    if !checks.is_empty() {
        out += "\nAt states of each source's successful episodes (discounted Monte-Carlo returns G, \
                deterministic actions):\n\n";
        out += header;
        out += &checks;
    }
    if !at_target.is_empty() {
        out += "\nAt states of the target policy's own episodes (the same returns, from the states \
                the agent reaches itself):\n\n";
        out += header;
        out += &at_target;
    }
    out
}

struct Episode {
    states: Vec<Vec<f64>>,
    /// The action taken at each state.
    actions: Vec<Vec<f64>>,
    /// The reward of each step.
    rewards: Vec<f64>,
    /// The index of the first state after which the task's success signal was set.
    first_success: Option<usize>,
}

/// One episode from a reset seeded `seed` (so that it can be replayed), to its end.
fn run_episode(
    env: &mut Box<dyn Environment>,
    seed: u64,
    mut act: impl FnMut(&[f64]) -> Result<Vec<f64>>,
) -> Result<Episode> {
    env.seed(seed);
    let mut obs = env.reset().context("cannot reset the task")?;
    let mut episode = Episode {
        states: Vec::with_capacity(env.max_episode_steps()),
        actions: Vec::with_capacity(env.max_episode_steps()),
        rewards: Vec::with_capacity(env.max_episode_steps()),
        first_success: None,
    };
    for t in 0..env.max_episode_steps() {
        let action = act(&obs)?;
        let step = env.step(&action).context("cannot step the task")?;
        episode.states.push(std::mem::replace(&mut obs, step.obs));
        episode.actions.push(action);
        episode.rewards.push(step.reward);
        if step.success && episode.first_success.is_none() {
            episode.first_success = Some(t);
        }
        if step.terminated || step.truncated {
            break;
        }
    }
    Ok(episode)
}

/// `n` states spread evenly over `0..=until` (fewer when the path is shorter).
fn spread(until: usize, n: usize) -> Vec<usize> {
    let mut at: Vec<usize> = (0..n).map(|i| i * until / n.max(1)).collect();
    at.dedup();
    at
}

/// The discounted return from state `t` of the episode seeded `seed`, reached again by
/// replaying `prefix` (MuJoCo steps are deterministic; `expected` checks it), acting with
/// `act(k, obs)` at the `k`-th step from there.
fn discounted_return(
    env: &mut Box<dyn Environment>,
    seed: u64,
    prefix: &[Vec<f64>],
    expected: &[f64],
    gamma: f64,
    mut act: impl FnMut(usize, &[f64]) -> Result<Vec<f64>>,
) -> Result<f64> {
    env.seed(seed);
    let mut obs = env.reset().context("cannot reset the task")?;
    for action in prefix {
        obs = env.step(action).context("cannot step the task")?.obs;
    }
    if obs != expected {
        bail!("replaying an episode did not reach the same state: the task is not deterministic");
    }
    let mut rewards = Vec::with_capacity(env.max_episode_steps() - prefix.len());
    for k in 0..env.max_episode_steps() - prefix.len() {
        let step = env.step(&act(k, &obs)?).context("cannot step the task")?;
        rewards.push(step.reward);
        obs = step.obs;
        if step.terminated || step.truncated {
            break;
        }
    }
    Ok(discounted(&rewards, gamma))
}

/// `Σ_k γ^k r_k`.
fn discounted(rewards: &[f64], gamma: f64) -> f64 {
    let (mut g, mut discount) = (0.0, 1.0);
    for r in rewards {
        g += discount * r;
        discount *= gamma;
    }
    g
}

#[derive(Default)]
struct OneStepSums {
    states: usize,
    return_gap: f64,
    critic_gap: f64,
    critic_mean_gap: f64,
    agree: usize,
    source_return: f64,
    target_return: f64,
}

impl OneStepSums {
    fn add(
        &mut self,
        return_gap: f64,
        critic_gap: f64,
        critic_mean_gap: f64,
        source_return: f64,
        target_return: f64,
    ) {
        self.states += 1;
        self.return_gap += return_gap;
        self.critic_gap += critic_gap;
        self.critic_mean_gap += critic_mean_gap;
        self.agree += usize::from((return_gap > 0.0) == (critic_gap > 0.0));
        self.source_return += source_return;
        self.target_return += target_return;
    }

    fn summary(&self) -> Option<OneStep> {
        let n = self.states as f64;
        (self.states > 0).then(|| OneStep {
            states: self.states,
            return_gap: self.return_gap / n,
            critic_gap: self.critic_gap / n,
            critic_mean_gap: self.critic_mean_gap / n,
            sign_agreement: self.agree as f64 / n,
            source_return: self.source_return / n,
            target_return: self.target_return / n,
        })
    }
}

/// `tanh` of a source's mean at one state: how it acts deterministically.
fn source_action(source: &dyn SourcePolicy, obs: &[f64]) -> Result<Vec<f64>> {
    let flat: Vec<f32> = obs.iter().map(|&x| x as f32).collect();
    let out = source.gaussian(&flat, 1)?;
    Ok(out.mean.iter().map(|&m| f64::from(m).tanh()).collect())
}

/// Counts over one candidate's episodes.
#[derive(Default)]
struct Acted {
    successes: usize,
    ret: f64,
    wins: Vec<usize>,
    states: usize,
    wins_until_success: Vec<usize>,
    states_until_success: usize,
    advantage: Vec<f64>,
    q_advantage: Vec<f64>,
    mean_q_advantage: Vec<f64>,
}

impl Acted {
    /// Counts eq. 6's choice at each state of `episode` (with the run's
    /// `agent.guidance_margin`, as the update chooses) and the scores' advantages.
    fn add(&mut self, episode: &Episode, all: &GuidanceScores, margin: f64) {
        let (scores, q, q_mean) = (&all.score, &all.q, &all.q_mean);
        let c = scores.len();
        self.wins.resize(c, 0);
        self.wins_until_success.resize(c, 0);
        self.advantage.resize(c, 0.0);
        self.q_advantage.resize(c, 0.0);
        self.mean_q_advantage.resize(c, 0.0);
        self.ret += episode.rewards.iter().sum::<f64>();
        self.successes += usize::from(episode.first_success.is_some());
        let target = &scores[c - 1];
        for b in 0..episode.states.len() {
            let column: Vec<f64> = scores.iter().map(|s| s[b]).collect();
            let best = iob_agent::guidance::choose_at(&column, margin);
            self.wins[best] += 1;
            self.states += 1;
            if episode.first_success.is_some_and(|t| b <= t) {
                self.wins_until_success[best] += 1;
                self.states_until_success += 1;
            }
            for (i, s) in scores.iter().enumerate() {
                self.advantage[i] += s[b] - target[b];
                self.q_advantage[i] += q[i][b] - q[c - 1][b];
                self.mean_q_advantage[i] += q_mean[i][b] - q_mean[c - 1][b];
            }
        }
    }

    fn summary(&self, policy: &str, candidates: &[String], episodes: usize) -> Rollout {
        let share = |counts: &[usize], total: usize| -> BTreeMap<String, f64> {
            if total == 0 {
                return BTreeMap::new();
            }
            candidates
                .iter()
                .zip(counts)
                .map(|(n, &k)| (n.clone(), k as f64 / total as f64))
                .collect()
        };
        let mean_per_state = |sums: &[f64]| -> BTreeMap<String, f64> {
            candidates
                .iter()
                .zip(sums)
                .map(|(n, &a)| (n.clone(), a / self.states.max(1) as f64))
                .collect()
        };
        Rollout {
            policy: policy.to_owned(),
            episodes,
            success_rate: self.successes as f64 / episodes as f64,
            mean_return: self.ret / episodes as f64,
            wins: share(&self.wins, self.states),
            wins_until_success: share(&self.wins_until_success, self.states_until_success),
            advantage_over_target: mean_per_state(&self.advantage),
            q_over_target: mean_per_state(&self.q_advantage),
            mean_q_over_target: mean_per_state(&self.mean_q_advantage),
            one_step: None,
            one_step_by_source: BTreeMap::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_counts_give_shares_over_all_states_and_until_the_first_success() {
        let episode = Episode {
            states: vec![vec![0.0]; 3],
            actions: vec![vec![0.0]; 3],
            rewards: vec![1.0, 2.0, 3.0],
            first_success: Some(1),
        };
        // Two candidates (a source, then the target): the source wins states 0 and 2.
        let scores = vec![vec![2.0, 0.0, 5.0], vec![1.0, 1.0, 1.0]];
        let mut acted = Acted::default();
        let q = vec![vec![3.0, 0.0, 5.0], vec![1.0, 2.0, 1.0]];
        let q_mean = vec![vec![4.0, 1.0, 5.0], vec![1.0, 2.0, 2.0]];
        let all = GuidanceScores {
            score: scores,
            q,
            q_mean,
        };
        // With a guidance_margin of 2 the source's lead at state 0 (1, not more than
        // 2 · |1|) leaves the state to the target; its lead at state 2 (4) clears it.
        let mut with_margin = Acted::default();
        with_margin.add(&episode, &all, 2.0);
        let r = with_margin.summary("push-v3", &["push-v3".to_owned(), TARGET.to_owned()], 1);
        assert_eq!(r.wins["push-v3"], 1.0 / 3.0);
        acted.add(&episode, &all, 0.0);
        let names = vec!["push-v3".to_owned(), TARGET.to_owned()];
        let r = acted.summary("push-v3", &names, 1);
        assert_eq!(r.success_rate, 1.0);
        assert_eq!(r.mean_return, 6.0);
        assert_eq!(r.wins["push-v3"], 2.0 / 3.0);
        assert_eq!(r.wins_until_success["push-v3"], 0.5);
        assert_eq!(r.wins_until_success[TARGET], 0.5);
        assert_eq!(r.advantage_over_target["push-v3"], (1.0 - 1.0 + 4.0) / 3.0);
        assert_eq!(r.advantage_over_target[TARGET], 0.0);
        assert_eq!(r.q_over_target["push-v3"], (2.0 - 2.0 + 4.0) / 3.0);
        assert_eq!(r.mean_q_over_target["push-v3"], (3.0 - 1.0 + 3.0) / 3.0);
    }

    #[test]
    fn a_folder_without_a_run_is_refused_with_what_is_missing() {
        let dir = tempfile::tempdir().unwrap();
        let err = probe(&ProbeRequest {
            run_dir: dir.path().to_owned(),
            episodes: 1,
            seed: 0,
            one_step_states: 0,
            target_critics: false,
        })
        .unwrap_err();
        assert!(format!("{err:#}").contains("config.toml"), "{err:#}");
    }
}
