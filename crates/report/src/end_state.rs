//! Where training stood at the end of the runs, per (task, method): the median over seeds
//! of α, the policy's entropy, the critics' mean Q and eq. 7's KL at the last `updates.csv`
//! row, and, per task, whether α or the KL tracks success across the guided runs
//! (Spearman's ρ over the runs of every method but the reference, against their AUCs).
//!
//! It answers a question the FT table cannot: whether the guided arms reach the same
//! operating point as SAC (the same entropy at a similar α) and, where they do not,
//! whether the runs that strayed furthest are the ones that succeeded least.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::Serialize;

use crate::runs::Run;
use crate::stats::{auc, median, spearman};
use crate::summary::{Groups, table_row};

/// One method on one task: medians over the seeds whose `updates.csv` logs α.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EndCell {
    pub runs: usize,
    pub alpha: f64,
    /// Smallest and largest α at the end over the seeds.
    pub alpha_range: [f64; 2],
    /// Median over the seeds of the mean α over the second half of the budget.
    pub late_alpha: f64,
    pub entropy: Option<f64>,
    pub q_mean: Option<f64>,
    pub kl: Option<f64>,
}

/// Spearman's ρ over one task's guided runs (every method but the reference).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TaskRanks {
    pub runs: usize,
    /// ρ(α over the second half of the budget, AUC).
    pub late_alpha_vs_auc: Option<f64>,
    /// ρ(KL at the end, AUC).
    pub kl_vs_auc: Option<f64>,
}

/// The end-of-training state of a report's runs.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct EndStates {
    pub tasks: BTreeMap<String, BTreeMap<String, EndCell>>,
    pub ranks: BTreeMap<String, TaskRanks>,
}

impl EndStates {
    pub fn compute(groups: &Groups, reference: &str) -> Self {
        let mut states = Self::default();
        for (task, methods) in groups {
            let mut cells = BTreeMap::new();
            // (late α, KL, AUC) of each guided run.
            let mut guided: Vec<(f64, Option<f64>, f64)> = Vec::new();
            for (method, runs) in methods {
                let Some(cell) = cell(runs) else { continue };
                cells.insert(method.clone(), cell);
                if method != reference {
                    guided.extend(runs.iter().filter_map(|r| {
                        let end = r.end_state?;
                        Some((
                            end.late_alpha,
                            end.kl,
                            auc(&r.evaluations, r.total_env_steps)?,
                        ))
                    }));
                }
            }
            if cells.is_empty() {
                continue;
            }
            states.tasks.insert(task.clone(), cells);
            if !guided.is_empty() {
                let aucs: Vec<f64> = guided.iter().map(|g| g.2).collect();
                let alphas: Vec<f64> = guided.iter().map(|g| g.0).collect();
                let with_kl: Vec<(f64, f64)> =
                    guided.iter().filter_map(|g| Some((g.1?, g.2))).collect();
                let (kls, kl_aucs): (Vec<f64>, Vec<f64>) = with_kl.into_iter().unzip();
                states.ranks.insert(
                    task.clone(),
                    TaskRanks {
                        runs: guided.len(),
                        late_alpha_vs_auc: spearman(&alphas, &aucs),
                        kl_vs_auc: spearman(&kls, &kl_aucs),
                    },
                );
            }
        }
        states
    }

    pub fn is_empty(&self) -> bool {
        self.tasks.is_empty()
    }

    /// The markdown section: one row per (task, method), then ρ per task.
    pub fn markdown(&self, reference: &str) -> String {
        let mut md = String::new();
        let _ = writeln!(
            md,
            "## Training state at the end (median over seeds)\n\n\
             From each run's last `updates.csv` row: α (smallest–largest over the seeds), \
             the policy's entropy, the critics' mean Q, eq. 7's KL; late α = mean α over \
             the second half of the budget.\n"
        );
        let _ = writeln!(
            md,
            "| Task | Method | Runs | α | late α | Entropy | Q mean | KL |\n\
             |---|---|---|---|---|---|---|---|"
        );
        let optional =
            |v: Option<f64>, digits: usize| v.map_or("–".to_owned(), |v| format!("{v:.digits$}"));
        for (task, cells) in &self.tasks {
            for (method, c) in cells {
                let [lo, hi] = c.alpha_range;
                table_row(
                    &mut md,
                    task,
                    &[
                        method.clone(),
                        c.runs.to_string(),
                        format!("{:.3} ({lo:.3}–{hi:.3})", c.alpha),
                        format!("{:.3}", c.late_alpha),
                        optional(c.entropy, 2),
                        optional(c.q_mean, 1),
                        optional(c.kl, 2),
                    ],
                );
            }
        }
        if !self.ranks.is_empty() {
            let _ = writeln!(
                md,
                "\nSpearman's ρ over each task's runs of every method but `{reference}`, \
                 against the runs' AUCs:\n\n\
                 | Task | Runs | ρ(late α, AUC) | ρ(KL, AUC) |\n|---|---|---|---|"
            );
            for (task, r) in &self.ranks {
                table_row(
                    &mut md,
                    task,
                    &[
                        r.runs.to_string(),
                        optional(r.late_alpha_vs_auc, 2),
                        optional(r.kl_vs_auc, 2),
                    ],
                );
            }
        }
        md
    }
}

/// The medians of the runs that log α; `None` when none does.
fn cell(runs: &[Run]) -> Option<EndCell> {
    let ends: Vec<_> = runs.iter().filter_map(|r| r.end_state).collect();
    let of = |f: &dyn Fn(&crate::runs::EndState) -> Option<f64>| {
        let values: Vec<f64> = ends.iter().filter_map(f).collect();
        median(&values)
    };
    let alphas: Vec<f64> = ends.iter().map(|e| e.alpha).collect();
    Some(EndCell {
        runs: ends.len(),
        alpha: median(&alphas)?,
        alpha_range: [
            alphas.iter().copied().fold(f64::INFINITY, f64::min),
            alphas.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        ],
        late_alpha: of(&|e| Some(e.late_alpha))?,
        entropy: of(&|e| e.entropy),
        q_mean: of(&|e| e.q_mean),
        kl: of(&|e| e.kl),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runs::{EndState, Evaluation};

    fn run(method: &str, seed: u64, success: f64, alpha: f64, kl: Option<f64>) -> Run {
        Run {
            dir: format!("/runs/t/{method}/{seed}").into(),
            task: "t".into(),
            method: method.into(),
            seed,
            total_env_steps: 100,
            evaluations: vec![Evaluation {
                env_step: 100,
                success_rate: success,
                mean_return: 0.0,
            }],
            guidance: None,
            end_state: Some(EndState {
                alpha,
                late_alpha: 2.0 * alpha,
                entropy: Some(-4.0),
                q_mean: None,
                kl,
            }),
            unfinished: None,
        }
    }

    #[test]
    fn medians_per_cell_and_ranks_over_the_guided_runs() {
        let mut groups = Groups::new();
        let methods = groups.entry("t".into()).or_default();
        methods.insert(
            "sac".into(),
            vec![
                run("sac", 1, 0.0, 0.01, Some(0.0)),
                run("sac", 2, 0.0, 0.03, Some(0.0)),
            ],
        );
        methods.insert(
            "iob".into(),
            vec![
                run("iob", 1, 0.1, 0.5, Some(3.0)),
                run("iob", 2, 0.3, 0.2, Some(2.0)),
            ],
        );
        methods.insert("cup".into(), vec![run("cup", 1, 0.2, 0.4, Some(1.0))]);
        let states = EndStates::compute(&groups, "sac");
        let sac = &states.tasks["t"]["sac"];
        assert_eq!((sac.runs, sac.alpha_range), (2, [0.01, 0.03]));
        assert!((sac.alpha - 0.02).abs() < 1e-12 && (sac.late_alpha - 0.04).abs() < 1e-12);
        assert_eq!((sac.entropy, sac.q_mean), (Some(-4.0), None));
        // The guided runs, by AUC 0.1 < 0.2 < 0.3: α 0.5, 0.4, 0.2 (falling), KL 3, 1, 2.
        let ranks = &states.ranks["t"];
        assert_eq!(ranks.runs, 3);
        assert!((ranks.late_alpha_vs_auc.unwrap() + 1.0).abs() < 1e-12);
        assert!((ranks.kl_vs_auc.unwrap() + 0.5).abs() < 1e-12);

        let md = states.markdown("sac");
        assert!(
            md.contains("| t | sac | 2 | 0.020 (0.010–0.030) | 0.040 | -4.00 | – | 0.00 |"),
            "{md}"
        );
        assert!(md.contains("| t | 3 | -1.00 | -0.50 |"), "{md}");
        assert_eq!(
            serde_json::to_value(&states).unwrap()["tasks"]["t"]["iob"]["runs"],
            2
        );
    }

    #[test]
    fn runs_without_an_alpha_log_have_no_cell() {
        let mut no_log = run("sac", 1, 0.0, 0.1, None);
        no_log.end_state = None;
        let mut groups = Groups::new();
        groups
            .entry("t".into())
            .or_default()
            .insert("sac".into(), vec![no_log]);
        assert!(EndStates::compute(&groups, "sac").is_empty());
    }
}
