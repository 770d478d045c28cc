//! Per (task, method) numbers of a folder of runs: mean AUC over seeds, forward transfer
//! over the reference method with its bootstrap interval, the average over tasks, and the
//! JSON and markdown forms of them.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;

use serde::Serialize;

use crate::runs::{LeftOut, Run};
use crate::stats::{
    BOOTSTRAP_SEED, COVERAGE, RESAMPLES, auc, average_replicates, bootstrap_forward_transfer,
    forward_transfer, mean, mean_return, percentile_interval,
};

/// Finished runs grouped by task, then method.
pub type Groups = BTreeMap<String, BTreeMap<String, Vec<Run>>>;

/// The AUC of each run that has one (one per seed).
pub(crate) fn aucs(runs: &[Run]) -> Vec<f64> {
    runs.iter()
        .filter_map(|r| auc(&r.evaluations, r.total_env_steps))
        .collect()
}

/// One method on one task.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Cell {
    /// Mean over seeds of the runs' AUCs.
    pub auc: f64,
    /// Mean over seeds of the runs' mean evaluation returns (over the same evaluations).
    pub mean_return: f64,
    /// `None` for the reference method, without a reference on the task, or when the
    /// reference's AUC is 1.
    pub ft: Option<f64>,
    pub ft_ci: Option<[f64; 2]>,
    pub seeds: usize,
    /// The bootstrap replicates behind `ft_ci`, kept for the average's interval.
    #[serde(skip)]
    replicates: Vec<Option<f64>>,
}

/// The numbers of a report (its JSON form is [`Summary::to_json`]).
#[derive(Debug, Clone)]
pub struct Summary {
    pub reference: String,
    pub tasks: BTreeMap<String, BTreeMap<String, Cell>>,
    /// Mean FT per non-reference method over the tasks where it has one.
    pub average: BTreeMap<String, f64>,
    /// Bootstrap interval of `average` (each replicate averages one replicate per task).
    pub average_ci: BTreeMap<String, [f64; 2]>,
    /// Runs not counted: unfinished or unreadable.
    pub left_out: Vec<LeftOut>,
}

impl Summary {
    pub fn compute(groups: &Groups, reference: &str, left_out: Vec<LeftOut>) -> Self {
        let mut tasks = BTreeMap::new();
        for (task, methods) in groups {
            let reference_aucs = methods.get(reference).map(|runs| aucs(runs));
            let mut cells = BTreeMap::new();
            for (method, runs) in methods {
                let method_aucs = aucs(runs);
                let Some(auc) = mean(&method_aucs) else {
                    continue;
                };
                let returns: Vec<f64> = runs
                    .iter()
                    .filter_map(|r| mean_return(&r.evaluations, r.total_env_steps))
                    .collect();
                let mut cell = Cell {
                    auc,
                    mean_return: mean(&returns).expect("a run with an AUC has a return"),
                    ft: None,
                    ft_ci: None,
                    seeds: method_aucs.len(),
                    replicates: Vec::new(),
                };
                if let Some(reference_aucs) = reference_aucs.as_ref().filter(|a| !a.is_empty())
                    && method != reference
                {
                    cell.ft = forward_transfer(auc, mean(reference_aucs).expect("not empty"));
                    if cell.ft.is_some() {
                        cell.replicates = bootstrap_forward_transfer(
                            &method_aucs,
                            reference_aucs,
                            RESAMPLES,
                            BOOTSTRAP_SEED,
                        );
                        let defined: Vec<f64> = cell.replicates.iter().flatten().copied().collect();
                        cell.ft_ci = percentile_interval(&defined, COVERAGE);
                    }
                }
                cells.insert(method.clone(), cell);
            }
            tasks.insert(task.clone(), cells);
        }

        let mut average = BTreeMap::new();
        let mut average_ci = BTreeMap::new();
        let methods: BTreeSet<&String> = tasks.values().flat_map(|m| m.keys()).collect();
        for method in methods.into_iter().filter(|m| *m != reference) {
            let cells: Vec<&Cell> = tasks
                .values()
                .filter_map(|m| m.get(method))
                .filter(|c| c.ft.is_some())
                .collect();
            let fts: Vec<f64> = cells.iter().filter_map(|c| c.ft).collect();
            let Some(avg) = mean(&fts) else { continue };
            average.insert(method.clone(), avg);
            // A replicate undefined on any task is dropped.
            let task_replicates: Vec<&[Option<f64>]> =
                cells.iter().map(|c| c.replicates.as_slice()).collect();
            let replicates: Vec<f64> = average_replicates(&task_replicates)
                .into_iter()
                .flatten()
                .collect();
            if let Some(ci) = percentile_interval(&replicates, COVERAGE) {
                average_ci.insert(method.clone(), ci);
            }
        }
        Self {
            reference: reference.to_owned(),
            tasks,
            average,
            average_ci,
            left_out,
        }
    }

    /// `{"reference", "tasks": {T: {M: {auc, ft, ft_ci, seeds}}}, "average": {M: f},
    /// "average_ci": {M: [lo, hi]}, "left_out": [{path, reason}]}`.
    pub fn to_json(&self) -> serde_json::Value {
        let left_out: Vec<_> = self
            .left_out
            .iter()
            .map(|l| serde_json::json!({"path": l.dir.display().to_string(), "reason": l.reason}))
            .collect();
        serde_json::json!({
            "reference": self.reference,
            "tasks": self.tasks,
            "average": self.average,
            "average_ci": self.average_ci,
            "left_out": left_out,
        })
    }

    /// Methods other than the reference, in name order.
    pub fn transfer_methods(&self) -> Vec<&str> {
        let all: BTreeSet<&str> = self
            .tasks
            .values()
            .flat_map(|m| m.keys().map(String::as_str))
            .collect();
        all.into_iter().filter(|m| *m != self.reference).collect()
    }

    /// The markdown report: forward transfer shaped like the paper's Table 2, AUCs, the
    /// runs left out, and the plots (`images`: file names beside report.md).
    pub fn markdown(&self, source: &str, images: &[(&str, &str)]) -> String {
        let reference = &self.reference;
        let methods = self.transfer_methods();
        let mut md = String::new();
        let _ = writeln!(md, "# Forward transfer report\n");
        let runs: usize = self
            .tasks
            .values()
            .flat_map(|m| m.values())
            .map(|c| c.seeds)
            .sum();
        let _ = writeln!(
            md,
            "Runs in `{source}`: {runs} finished, {} left out. Reference method: `{reference}`.\n\n\
             AUC of a run = mean success rate of its evaluations in (0, budget]; \
             FT = (AUC − AUC_{reference}) / (1 − AUC_{reference}) on the mean AUCs over seeds; \
             [lo, hi] = 90% percentile-bootstrap interval ({RESAMPLES} resamples of the seeds \
             of both methods).\n",
            self.left_out.len()
        );

        let _ = writeln!(md, "## Forward transfer\n");
        if methods.is_empty() {
            let _ = writeln!(md, "No method besides `{reference}`.\n");
        } else {
            table_header(&mut md, "Task", &methods);
            for (task, cells) in &self.tasks {
                let row: Vec<String> = methods
                    .iter()
                    .map(|m| match cells.get(*m) {
                        None => "–".to_owned(),
                        Some(c) => match (c.ft, c.ft_ci) {
                            (Some(ft), Some([lo, hi])) => format!("{ft:.2} [{lo:.2}, {hi:.2}]"),
                            (Some(ft), None) => format!("{ft:.2}"),
                            _ if !cells.contains_key(reference) => format!("no {reference}"),
                            _ => format!("n/a (AUC_{reference} = 1)"),
                        },
                    })
                    .collect();
                table_row(&mut md, task, &row);
            }
            let avg: Vec<String> = methods
                .iter()
                .map(|m| match (self.average.get(*m), self.average_ci.get(*m)) {
                    (Some(a), Some([lo, hi])) => format!("{a:.2} [{lo:.2}, {hi:.2}]"),
                    (Some(a), None) => format!("{a:.2}"),
                    _ => "–".to_owned(),
                })
                .collect();
            table_row(&mut md, "**Avg**", &avg);
            md.push('\n');
        }

        let _ = writeln!(md, "## AUC (mean over seeds)\n");
        let mut all_methods = vec![reference.as_str()];
        all_methods.extend(&methods);
        table_header(&mut md, "Task", &all_methods);
        for (task, cells) in &self.tasks {
            let row: Vec<String> = all_methods
                .iter()
                .map(|m| match cells.get(*m) {
                    Some(c) => format!("{:.3} ({} seeds)", c.auc, c.seeds),
                    None => "–".to_owned(),
                })
                .collect();
            table_row(&mut md, task, &row);
        }
        md.push('\n');

        let _ = writeln!(
            md,
            "## Mean evaluation return (mean over seeds)\n\nOver the same evaluations as \
             the AUC: successes at the return of failing runs are ones the reward does not \
             pay for.\n"
        );
        table_header(&mut md, "Task", &all_methods);
        for (task, cells) in &self.tasks {
            let row: Vec<String> = all_methods
                .iter()
                .map(|m| {
                    cells
                        .get(*m)
                        .map_or("–".to_owned(), |c| format!("{:.0}", c.mean_return))
                })
                .collect();
            table_row(&mut md, task, &row);
        }
        md.push('\n');

        let _ = writeln!(md, "## Runs left out\n");
        if self.left_out.is_empty() {
            let _ = writeln!(md, "None.");
        }
        for l in &self.left_out {
            let _ = writeln!(md, "- `{}`: {}", l.dir.display(), l.reason);
        }
        for (title, file) in images {
            let _ = writeln!(md, "\n## {title}\n\n![{title}]({file})");
        }
        md
    }
}

pub(crate) fn table_header(md: &mut String, first: &str, columns: &[&str]) {
    let _ = writeln!(md, "| {first} | {} |", columns.join(" | "));
    let _ = writeln!(md, "|---|{}", "---|".repeat(columns.len()));
}

pub(crate) fn table_row(md: &mut String, first: &str, cells: &[String]) {
    let _ = writeln!(md, "| {first} | {} |", cells.join(" | "));
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runs::Evaluation;

    /// A finished run whose evaluations (every 100 of 200 steps) average to `auc`.
    fn run(task: &str, method: &str, seed: u64, auc: f64) -> Run {
        Run {
            dir: format!("/runs/{task}/{method}/{seed}").into(),
            task: task.into(),
            method: method.into(),
            seed,
            total_env_steps: 200,
            evaluations: vec![
                Evaluation {
                    env_step: 100,
                    success_rate: auc,
                    mean_return: 10.0 * auc,
                },
                Evaluation {
                    env_step: 200,
                    success_rate: auc,
                    mean_return: 30.0 * auc,
                },
            ],
            guidance: None,
            end_state: None,
            unfinished: None,
        }
    }

    fn groups(runs: Vec<Run>) -> Groups {
        let mut g = Groups::new();
        for r in runs {
            g.entry(r.task.clone())
                .or_default()
                .entry(r.method.clone())
                .or_default()
                .push(r);
        }
        g
    }

    #[test]
    fn forward_transfer_per_task_and_on_average() {
        let g = groups(vec![
            run("a", "sac", 1, 0.4),
            run("a", "sac", 2, 0.6),
            run("a", "iob", 1, 0.75),
            run("a", "iob", 2, 0.75),
            run("b", "sac", 1, 0.0),
            run("b", "iob", 1, 0.25),
            run("c", "sac", 1, 1.0),
            run("c", "iob", 1, 1.0),
            run("d", "iob", 1, 0.3),
        ]);
        let s = Summary::compute(&g, "sac", Vec::new());
        let a = &s.tasks["a"];
        assert_eq!((a["sac"].auc, a["sac"].ft, a["sac"].seeds), (0.5, None, 2));
        assert_eq!((a["iob"].auc, a["iob"].ft), (0.75, Some(0.5)));
        // Returns 10·auc and 30·auc per run: a mean of 20·auc, averaged over the seeds.
        assert_eq!((a["sac"].mean_return, a["iob"].mean_return), (10.0, 15.0));
        // Reference AUCs 0.4 and 0.6: the extreme replicates give FT 7/12 and 3/8.
        let [lo, hi] = a["iob"].ft_ci.unwrap();
        assert!(
            (3.0 / 8.0 - 1e-12..=0.5).contains(&lo) && (0.5..=7.0 / 12.0 + 1e-12).contains(&hi)
        );
        // One seed on each side: the interval is the point.
        assert_eq!(s.tasks["b"]["iob"].ft, Some(0.25));
        assert_eq!(s.tasks["b"]["iob"].ft_ci, Some([0.25, 0.25]));
        // The reference solved task c: no FT. Task d has no reference.
        assert_eq!(
            (s.tasks["c"]["iob"].ft, s.tasks["c"]["iob"].ft_ci),
            (None, None)
        );
        assert_eq!(s.tasks["d"]["iob"].ft, None);
        assert_eq!(s.average.len(), 1);
        assert!((s.average["iob"] - 0.375).abs() < 1e-12);
        let [lo, hi] = s.average_ci["iob"];
        // Each replicate averages one of task a's (within [3/8, 7/12]) with task b's 0.25.
        assert!(lo <= 0.375 && 0.375 <= hi, "{lo} {hi}");
        assert!(lo >= (3.0 / 8.0 + 0.25) / 2.0 - 1e-12 && hi <= (7.0 / 12.0 + 0.25) / 2.0 + 1e-12);

        let json = s.to_json();
        assert_eq!(json["tasks"]["a"]["iob"]["ft"], 0.5);
        assert_eq!(json["tasks"]["a"]["sac"]["ft_ci"], serde_json::Value::Null);
        assert_eq!(json["tasks"]["a"]["sac"]["seeds"], 2);
        assert!(json["average"].get("sac").is_none());

        let md = s.markdown("runs", &[]);
        assert!(md.contains("| Task | iob |"), "{md}");
        assert!(md.contains("| b | 0.25 [0.25, 0.25] |"), "{md}");
        assert!(md.contains("| c | n/a (AUC_sac = 1) |"), "{md}");
        assert!(md.contains("| d | no sac |"), "{md}");
        assert!(
            md.contains("| a | 0.500 (2 seeds) | 0.750 (2 seeds) |"),
            "{md}"
        );
        assert!(md.contains("| **Avg** | 0.38 ["), "{md}");
    }

    #[test]
    fn left_out_runs_are_listed() {
        let left = vec![LeftOut {
            dir: "/runs/a/iob/3".into(),
            reason: "last evaluation at env step 100 of 200".into(),
        }];
        let s = Summary::compute(&groups(vec![run("a", "sac", 1, 0.5)]), "sac", left);
        let md = s.markdown("runs", &[]);
        assert!(md.contains("- `/runs/a/iob/3`: last evaluation at env step 100 of 200"));
        assert!(md.contains("1 finished, 1 left out"));
        assert_eq!(s.to_json()["left_out"][0]["path"], "/runs/a/iob/3");
    }
}
