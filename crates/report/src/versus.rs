//! `iob report --versus B`: each method's forward transfer minus B's, per task and on
//! average, with a bootstrap interval of the difference itself.
//!
//! Two methods' FT intervals can overlap while their difference is clearly positive (or
//! the reverse), so "A beats B" is read off the interval of FT(A) − FT(B). Each replicate
//! resamples A's, B's and the reference's seeds once, so both FTs share the reference's
//! resample ([`bootstrap_forward_transfer_difference`]); the average's replicates are the
//! mean of one replicate per task, over the tasks where A, B and the reference all have an
//! FT (which may be fewer than the tasks behind either method's own average).

use std::collections::BTreeMap;
use std::fmt::Write as _;

use anyhow::{Result, ensure};
use serde::Serialize;

use crate::stats::{
    BOOTSTRAP_SEED, COVERAGE, RESAMPLES, average_replicates, bootstrap_forward_transfer_difference,
    mean, percentile_interval, welch_interval,
};
use crate::summary::{Groups, Summary, aucs, table_header, table_row};

/// FT(method) − FT(baseline) on a task or on average.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Difference {
    pub difference: f64,
    /// 90% percentile-bootstrap interval of the difference.
    pub ci: Option<[f64; 2]>,
    /// Share of the defined bootstrap replicates above 0.
    pub above_zero: Option<f64>,
    /// Tasks behind an average (1 for a task's own difference).
    pub tasks: usize,
    /// 90% Welch interval of the difference over the two methods' per-seed values, where
    /// the report computes one (continual reports, two or more chains a side).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub welch_ci: Option<[f64; 2]>,
    #[serde(skip)]
    replicates: Vec<Option<f64>>,
}

/// Every other method's FT minus the baseline's.
#[derive(Debug, Clone)]
pub struct Versus {
    pub baseline: String,
    pub tasks: BTreeMap<String, BTreeMap<String, Difference>>,
    pub average: BTreeMap<String, Difference>,
}

impl Versus {
    /// Compares every method of `summary` (other than its reference and `baseline`) with
    /// `baseline`; an error when `baseline` has no forward transfer on any task.
    pub fn compute(groups: &Groups, summary: &Summary, baseline: &str) -> Result<Self> {
        let reference = summary.reference.as_str();
        ensure!(
            baseline != reference,
            "--versus {baseline}: that is the reference method, whose FT is 0 by definition; \
             name another method"
        );
        ensure!(
            summary
                .tasks
                .values()
                .any(|cells| cells.get(baseline).is_some_and(|c| c.ft.is_some())),
            "--versus {baseline}: no task has a forward transfer of `{baseline}` (methods with \
             one: {})",
            summary.transfer_methods().join(", ")
        );
        let mut tasks = BTreeMap::new();
        for (task, cells) in &summary.tasks {
            let (Some(runs), Some(base)) = (groups.get(task), cells.get(baseline)) else {
                continue;
            };
            if base.ft.is_none() {
                continue;
            }
            let reference_aucs = aucs(&runs[reference]);
            let baseline_aucs = aucs(&runs[baseline]);
            let mut row = BTreeMap::new();
            for (method, cell) in cells {
                let Some(ft) = cell.ft.filter(|_| method != baseline) else {
                    continue;
                };
                let replicates = bootstrap_forward_transfer_difference(
                    &aucs(&runs[method]),
                    &baseline_aucs,
                    &reference_aucs,
                    RESAMPLES,
                    BOOTSTRAP_SEED,
                );
                let difference = ft - base.ft.expect("checked above");
                row.insert(method.clone(), Difference::new(difference, replicates, 1));
            }
            tasks.insert(task.clone(), row);
        }

        let mut average = BTreeMap::new();
        let methods: std::collections::BTreeSet<&String> =
            tasks.values().flat_map(|row| row.keys()).collect();
        for method in methods {
            let per_task: Vec<&Difference> =
                tasks.values().filter_map(|row| row.get(method)).collect();
            let differences: Vec<f64> = per_task.iter().map(|d| d.difference).collect();
            let point = mean(&differences).expect("a method in a row has a difference");
            let task_replicates: Vec<&[Option<f64>]> =
                per_task.iter().map(|d| d.replicates.as_slice()).collect();
            let replicates = average_replicates(&task_replicates);
            average.insert(
                method.clone(),
                Difference::new(point, replicates, per_task.len()),
            );
        }
        Ok(Self {
            baseline: baseline.to_owned(),
            tasks,
            average,
        })
    }

    /// `{"baseline", "tasks": {T: {M: {difference, ci, above_zero, tasks}}}, "average": {M: …}}`.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "baseline": self.baseline,
            "tasks": self.tasks,
            "average": self.average,
        })
    }

    /// A markdown section: the differences per task and on average.
    pub fn markdown(&self) -> String {
        let baseline = &self.baseline;
        let mut md = String::new();
        let _ = writeln!(
            md,
            "## FT minus `{baseline}`'s\n\n[lo, hi] = 90% percentile-bootstrap interval of the \
             difference ({RESAMPLES} resamples of each method's seeds, the reference's shared \
             by both FTs); p>0 = share of the resamples above 0. The average is over the tasks \
             where both have an FT.\n"
        );
        let methods: Vec<&str> = self.average.keys().map(String::as_str).collect();
        if methods.is_empty() {
            let _ = writeln!(md, "No other method shares a task with `{baseline}`.\n");
            return md;
        }
        let cell = |d: Option<&Difference>| d.map_or("–".into(), |d| d.markdown_cell(3));
        table_header(&mut md, "Task", &methods);
        for (task, row) in &self.tasks {
            let cells: Vec<String> = methods.iter().map(|m| cell(row.get(*m))).collect();
            table_row(&mut md, task, &cells);
        }
        let cells: Vec<String> = methods.iter().map(|m| cell(self.average.get(*m))).collect();
        table_row(&mut md, "**Avg**", &cells);
        md.push('\n');
        md
    }
}

impl Difference {
    /// `+d [+lo, +hi] p>0 p` with `decimals` decimals (p with 2), or `+d` without an interval;
    /// then `Welch [+lo, +hi]` where there is one.
    pub(crate) fn markdown_cell(&self, decimals: usize) -> String {
        let d = self.difference;
        let cell = match (self.ci, self.above_zero) {
            (Some([lo, hi]), Some(p)) => {
                format!("{d:+.decimals$} [{lo:+.decimals$}, {hi:+.decimals$}] p>0 {p:.2}")
            }
            _ => format!("{d:+.decimals$}"),
        };
        match self.welch_ci {
            Some([lo, hi]) => format!("{cell} Welch [{lo:+.decimals$}, {hi:+.decimals$}]"),
            None => cell,
        }
    }

    /// This difference with the Welch interval of `a` − `b` (per-seed values), where defined.
    pub(crate) fn with_welch(mut self, a: &[f64], b: &[f64]) -> Self {
        self.welch_ci = welch_interval(a, b);
        self
    }

    pub(crate) fn new(difference: f64, replicates: Vec<Option<f64>>, tasks: usize) -> Self {
        let defined: Vec<f64> = replicates.iter().flatten().copied().collect();
        let above_zero = (!defined.is_empty())
            .then(|| defined.iter().filter(|v| **v > 0.0).count() as f64 / defined.len() as f64);
        Self {
            difference,
            ci: percentile_interval(&defined, COVERAGE),
            above_zero,
            tasks,
            welch_ci: None,
            replicates,
        }
    }
}
