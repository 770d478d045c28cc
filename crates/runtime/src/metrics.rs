//! Pieces the single-process trainer and the distributed learner share, so that both log,
//! evaluate and summarise a run the same way: the window of update metrics behind each
//! `updates.csv` row, the evaluation bookkeeping behind `eval.csv` and the summary, the
//! environment seeds, and the progress bar.

use anyhow::Result;
use iob_agent::{Behavior, EvalResult, UpdateMetrics};
use iob_config::Algorithm;
use serde::{Deserialize, Serialize};

use crate::run_dir::CsvLog;

/// Seed of the environments after the boundary at `env_steps`: distinct per boundary.
pub fn boundary_seed(seed: u64, env_steps: u64) -> u64 {
    seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(env_steps.wrapping_mul(0xD1B5_4A32_D192_ED03))
}

/// The first multiple of `every` above `t` (`None` when `every` is 0: never).
pub fn next_multiple(t: u64, every: u64) -> Option<u64> {
    (every > 0).then(|| (t / every + 1) * every)
}

/// Whether going from `before` to `after` env steps crossed a multiple of `every`.
pub fn crossed(before: u64, after: u64, every: u64) -> bool {
    every > 0 && after / every > before / every
}

/// The guidance candidates' names, `prefix` first: the sources, then the target policy;
/// empty for SAC, and for MULTIPOLAR, which has sources but no eq. 6 guidance.
fn candidate_names(behavior: &Behavior, algorithm: Algorithm, prefix: &str) -> Vec<String> {
    match behavior.source_names() {
        names if names.is_empty() || !algorithm.uses_guidance() => Vec::new(),
        names => names
            .into_iter()
            .chain(["target".to_owned()])
            .map(|n| format!("{prefix}{n}"))
            .collect(),
    }
}

/// CSV column names of the guidance candidates (Figure 5): `guidance_<source>`, then
/// `guidance_target`.
pub fn candidate_columns(behavior: &Behavior, algorithm: Algorithm) -> Vec<String> {
    candidate_names(behavior, algorithm, "guidance_")
}

/// CSV column names of Behavior-π's choices: the share of env steps each guidance candidate
/// acted (`behavior_<source>`, then `behavior_target`), beside `behavior_guided_fraction`,
/// their sum. Figure 5 counts the states eq. 6 gave to each candidate in the actor's
/// minibatch; these count the steps each one took, which is what reached the replay.
pub fn behavior_columns(behavior: &Behavior, algorithm: Algorithm) -> Vec<String> {
    candidate_names(behavior, algorithm, "behavior_")
}

/// CSV column names of HAAR's options: π_h's mean probability of each source (`row` adds
/// `high_alpha` after them); empty for the other algorithms.
pub fn option_columns(behavior: &Behavior, algorithm: Algorithm) -> Vec<String> {
    if algorithm != Algorithm::Haar {
        return Vec::new();
    }
    behavior
        .source_names()
        .into_iter()
        .map(|n| format!("option_{n}"))
        .collect()
}

pub fn progress_bar(show: bool, total: u64, at: u64) -> indicatif::ProgressBar {
    if !show {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:30} {human_pos}/{human_len} steps  {per_sec}  ETA {eta}  {msg}",
        )
        .expect("a valid progress template"),
    );
    bar.set_position(at);
    bar
}

/// Evaluation history, part of a checkpoint's counters (serialised flat into them).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct EvalRecord {
    pub first_success_step: Option<u64>,
    pub best_success: Option<f64>,
    pub last_eval: Option<(u64, f64)>,
}

impl EvalRecord {
    /// Records the evaluation `r` at env step `t` (first success, best, last) and appends it
    /// to `log`, with a log line. Every evaluation of a run, inline or from the evaluator
    /// thread, is recorded here, in the order of its env step.
    pub fn record(&mut self, t: u64, r: EvalResult, log: &mut CsvLog) -> Result<()> {
        if r.success_rate > 0.0 && self.first_success_step.is_none() {
            self.first_success_step = Some(t);
        }
        self.best_success = Some(
            self.best_success
                .map_or(r.success_rate, |b| b.max(r.success_rate)),
        );
        self.last_eval = Some((t, r.success_rate));
        log.write(&[
            ("env_step", t as f64),
            ("success_rate", r.success_rate),
            ("mean_return", r.mean_return),
        ])?;
        tracing::info!(
            env_step = t,
            success_rate = r.success_rate,
            mean_return = r.mean_return,
            "evaluation"
        );
        Ok(())
    }
}

/// Means of the update metrics since the last CSV row.
#[derive(Default)]
pub struct MetricsWindow {
    pub updates: u64,
    /// Env steps, and those where Behavior-π acted from each guidance candidate (sources,
    /// then target); only the single-process trainer sees the latter (actors keep their
    /// own count).
    env_steps: u64,
    guided_by: Vec<u64>,
    critic_loss: f64,
    actor_loss: f64,
    kl: f64,
    alpha: f64,
    entropy: f64,
    q_mean: f64,
    q_min: f64,
    q_max: f64,
    guidance: Vec<f64>,
    guidance_updates: u64,
    beta_weight: f64,
    beta_active_share: f64,
    score_margin: f64,
    /// MAMBA's columns: the V^k regression loss and f^max(s'), with the updates that had
    /// them.
    value_columns: bool,
    value_loss: f64,
    value_updates: u64,
    f_max: f64,
    f_max_updates: u64,
    /// HAAR's high level: summed option probabilities and α_h, with the updates that had them.
    options: Vec<f64>,
    high_alpha: f64,
    option_updates: u64,
}

impl MetricsWindow {
    /// An empty window, with the columns of `algorithm` (MAMBA's value columns).
    pub fn new(algorithm: Algorithm) -> Self {
        Self {
            value_columns: algorithm.rolls_out_sources(),
            ..Self::default()
        }
    }

    /// One env step of the single-process trainer, with the candidate Behavior-π acted from
    /// (`None`: the target policy's own action).
    pub fn record_step(&mut self, guided: Option<usize>) {
        self.env_steps += 1;
        if let Some(c) = guided {
            if self.guided_by.len() <= c {
                self.guided_by.resize(c + 1, 0);
            }
            self.guided_by[c] += 1;
        }
    }

    pub fn add(&mut self, m: &UpdateMetrics) {
        if let Some(v) = m.value_loss {
            self.value_loss += v;
            self.value_updates += 1;
        }
        if let Some(f) = m.f_max_mean {
            self.f_max += f;
            self.f_max_updates += 1;
        }
        if !m.option_probs.is_empty() {
            self.options.resize(m.option_probs.len(), 0.0);
            for (o, p) in self.options.iter_mut().zip(&m.option_probs) {
                *o += p;
            }
            self.high_alpha += m.high_alpha.unwrap_or(0.0);
            self.option_updates += 1;
        }
        self.updates += 1;
        self.critic_loss += m.critic_loss;
        self.actor_loss += m.actor_loss;
        self.kl += m.kl.unwrap_or(0.0);
        self.alpha += m.alpha;
        self.entropy += m.entropy;
        self.q_mean += m.q_mean;
        self.q_min += m.q_min;
        self.q_max += m.q_max;
        if !m.guidance_fractions.is_empty() {
            self.guidance.resize(m.guidance_fractions.len(), 0.0);
            for (g, f) in self.guidance.iter_mut().zip(&m.guidance_fractions) {
                *g += f;
            }
            self.guidance_updates += 1;
            self.beta_weight += m.beta_weight.unwrap_or(0.0);
            self.beta_active_share += m.beta_active_share.unwrap_or(0.0);
            self.score_margin += m.score_margin.unwrap_or(0.0);
        }
    }

    /// Mean fraction of states guided by each candidate (sources, then target) in this
    /// window; empty while guidance is off.
    pub fn guidance_fractions(&self) -> Vec<f64> {
        let g = self.guidance_updates.max(1) as f64;
        self.guidance.iter().map(|f| f / g).collect()
    }

    /// One `updates.csv` row. `names` are the guidance columns ([`candidate_columns`]),
    /// `options` HAAR's ([`option_columns`]); `behavior` adds the Behavior-π columns
    /// ([`behavior_columns`] after `behavior_guided_fraction`), which only a process that
    /// acts can fill (`None` for the distributed learner).
    pub fn row<'a>(
        &self,
        t: u64,
        updates: u64,
        steps_per_sec: f64,
        names: &'a [String],
        options: &'a [String],
        behavior: Option<&'a [String]>,
    ) -> Vec<(&'a str, f64)> {
        let n = self.updates.max(1) as f64;
        let mut row = vec![
            ("env_step", t as f64),
            ("updates", updates as f64),
            ("steps_per_sec", steps_per_sec),
            ("critic_loss", self.critic_loss / n),
            ("actor_loss", self.actor_loss / n),
            ("kl", self.kl / n),
            ("alpha", self.alpha / n),
            ("entropy", self.entropy / n),
            ("q_mean", self.q_mean / n),
            ("q_min", self.q_min / n),
            ("q_max", self.q_max / n),
        ];
        if let Some(columns) = behavior {
            let steps = self.env_steps.max(1) as f64;
            let guided: u64 = self.guided_by.iter().sum();
            row.push(("behavior_guided_fraction", guided as f64 / steps));
            for (c, name) in columns.iter().enumerate() {
                let guided = self.guided_by.get(c).copied().unwrap_or(0);
                row.push((name.as_str(), guided as f64 / steps));
            }
        }
        if self.value_columns {
            // MAMBA: how well V^k fit their returns, and the f^max the critics bootstrap from
            // (0 while no V^k has a minibatch of samples).
            row.push((
                "value_loss",
                self.value_loss / self.value_updates.max(1) as f64,
            ));
            row.push(("f_max_mean", self.f_max / self.f_max_updates.max(1) as f64));
        }
        if !names.is_empty() {
            // How strongly and how clearly guidance acted (eq. 7's β_s, eq. 6's margin).
            let g = self.guidance_updates.max(1) as f64;
            row.push(("beta_weight", self.beta_weight / g));
            row.push(("beta_active_share", self.beta_active_share / g));
            row.push(("score_margin", self.score_margin / g));
        }
        // Figure 5: the fraction of states whose guidance was each candidate.
        let fractions = self.guidance_fractions();
        for (i, name) in names.iter().enumerate() {
            row.push((name.as_str(), fractions.get(i).copied().unwrap_or(0.0)));
        }
        if !options.is_empty() {
            // HAAR: which sources the high level chooses, and the α_h that holds its entropy.
            let o = self.option_updates.max(1) as f64;
            for (i, name) in options.iter().enumerate() {
                let p = self.options.get(i).copied().unwrap_or(0.0);
                row.push((name.as_str(), p / o));
            }
            row.push(("high_alpha", self.high_alpha / o));
        }
        row
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crossing_and_next_multiple() {
        assert!(crossed(99, 100, 100));
        assert!(crossed(64, 300, 100));
        assert!(!crossed(100, 199, 100));
        assert!(!crossed(0, 1000, 0));
        assert_eq!(next_multiple(250, 100), Some(300));
        assert_eq!(next_multiple(300, 100), Some(400));
        assert_eq!(next_multiple(5, 0), None);
    }
}
