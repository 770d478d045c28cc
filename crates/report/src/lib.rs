//! `iob report`: forward transfer, confidence intervals, tables and plots of a folder of
//! runs written by `iob train` / `iob experiment run`.
//!
//! Runs are grouped by (task, method), method being `experiment.json`'s `method` or else the
//! config's `agent.algorithm`. Only finished runs count (last evaluation at or past
//! `run.total_env_steps`, or a `summary.json` that is not interrupted); the others are
//! listed as left out.
//!
//! - AUC of a run: the mean success rate of its evaluations at env steps in
//!   (0, `total_env_steps`]. Evaluations are evenly spaced (`eval_every`), so this is the
//!   area under the step curve of success over the budget, divided by the budget, as in
//!   Continual World.
//! - FT of a method on a task (Wolczyk et al. 2021): `(AUC − AUC_ref) / (1 − AUC_ref)` on
//!   the mean AUCs over seeds, the reference being SAC by default; undefined when
//!   `AUC_ref = 1`.
//! - Its 90% interval: percentile bootstrap over seeds (the method's and the reference's
//!   seeds resampled independently with replacement, 10 000 times, fixed RNG seed).
//! - Average FT of a method: the mean over the tasks that have it and the reference.
//! - Learning-curve bands: 90% Student-t interval of the mean over seeds.
//! - With a baseline method ([`Report::compare_with`]): each method's FT minus the
//!   baseline's, with a bootstrap interval of the difference ([`versus`]).
//! - Where training stood at the end ([`end_state`]): median α, entropy, mean Q and KL per
//!   (task, method), and Spearman's ρ of α and of the KL against AUC over the guided runs.
//!
//! A continual results folder (`iob continual run`) has its own report, [`continual`].

pub mod continual;
pub mod end_state;
pub mod plots;
pub mod runs;
pub mod stats;
pub mod summary;
pub mod versus;

use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

pub use continual::{ContinualReport, analyse_continual, is_continual};
pub use end_state::EndStates;
pub use runs::{LeftOut, Run};
pub use summary::{Groups, Summary};
pub use versus::Versus;

/// A folder of runs, read and summarised.
#[derive(Debug)]
pub struct Report {
    pub root: PathBuf,
    /// Finished runs by task and method.
    pub groups: Groups,
    pub summary: Summary,
    /// Where training stood at the end of the finished runs.
    pub end_states: EndStates,
    /// Every method's FT against a baseline's, when asked for.
    pub versus: Option<Versus>,
}

/// Which runs a report reads: only these seeds and methods when the lists are not empty
/// (the reference method is always read), so that arms with different seed counts can be
/// compared on the seeds they share.
#[derive(Debug, Clone, Default)]
pub struct Selection {
    pub seeds: Vec<u64>,
    pub methods: Vec<String>,
}

impl Selection {
    fn keeps(&self, run: &Run, reference: &str) -> bool {
        (self.seeds.is_empty() || self.seeds.contains(&run.seed))
            && (self.methods.is_empty()
                || run.method == reference
                || self.methods.contains(&run.method))
    }
}

/// Reads every run under `root` (except under `skip`, the report's own output folder) and
/// computes the report's numbers against the `reference` method. With `reference_root`,
/// the reference method's runs are read from there instead (for the tasks that `root`
/// has), so that a variant's folder is compared with the SAC runs of another grid. Runs
/// outside `selection` are not read (nor listed as left out).
pub fn analyse(
    root: &Path,
    reference: &str,
    skip: Option<&Path>,
    reference_root: Option<&Path>,
    selection: &Selection,
) -> Result<Report> {
    let found = runs::discover(root, skip)?;
    let mut left_out = found.unreadable;
    let mut all = found.runs;
    if let Some(other) = reference_root {
        let tasks: std::collections::BTreeSet<String> =
            all.iter().map(|r| r.task.clone()).collect();
        all.retain(|r| r.method != reference);
        let found = runs::discover(other, skip)
            .with_context(|| format!("reading the reference runs in {}", other.display()))?;
        left_out.extend(found.unreadable);
        all.extend(
            found
                .runs
                .into_iter()
                .filter(|r| r.method == reference && tasks.contains(&r.task)),
        );
    }
    all.retain(|run| selection.keeps(run, reference));
    let mut groups = Groups::new();
    for run in all {
        match &run.unfinished {
            Some(reason) => left_out.push(LeftOut {
                dir: run.dir.clone(),
                reason: format!("unfinished: {reason}"),
            }),
            None => groups
                .entry(run.task.clone())
                .or_default()
                .entry(run.method.clone())
                .or_default()
                .push(run),
        }
    }
    let summary = Summary::compute(&groups, reference, left_out);
    let end_states = EndStates::compute(&groups, reference);
    Ok(Report {
        root: root.to_owned(),
        groups,
        summary,
        end_states,
        versus: None,
    })
}

impl Report {
    /// Adds each method's FT minus `baseline`'s to the report (JSON key `versus`, a
    /// markdown section); an error when `baseline` is the reference or has no FT.
    pub fn compare_with(&mut self, baseline: &str) -> Result<()> {
        self.versus = Some(Versus::compute(&self.groups, &self.summary, baseline)?);
        Ok(())
    }

    /// The summary's JSON, with `"end_state"` (see [`EndStates`]), and `"versus"` when a
    /// baseline was compared with.
    pub fn to_json(&self) -> serde_json::Value {
        let mut json = self.summary.to_json();
        json["end_state"] = serde_json::to_value(&self.end_states).expect("plain numbers");
        if let Some(versus) = &self.versus {
            json["versus"] = versus.to_json();
        }
        json
    }

    /// Warnings for stderr: runs left out, a missing reference, repeated seeds.
    pub fn warnings(&self) -> Vec<String> {
        let mut warnings: Vec<String> = self
            .summary
            .left_out
            .iter()
            .map(|l| format!("left out {}: {}", l.dir.display(), l.reason))
            .collect();
        let reference = &self.summary.reference;
        for (task, methods) in &self.groups {
            if !methods.contains_key(reference) {
                warnings.push(format!(
                    "task {task} has no finished `{reference}` run: no forward transfer for it"
                ));
            }
            for (method, runs) in methods {
                let mut seeds: Vec<u64> = runs.iter().map(|r| r.seed).collect();
                seeds.sort_unstable();
                if seeds.windows(2).any(|w| w[0] == w[1]) {
                    warnings.push(format!(
                        "{task}/{method} has several runs with the same seed ({seeds:?}); each counts"
                    ));
                }
            }
        }
        if self.groups.is_empty() {
            warnings.push(format!(
                "no finished run under {} (a run folder holds config.toml and eval.csv)",
                self.root.display()
            ));
        }
        warnings
    }

    /// Writes `report.md`, `report.json` and the figures into `out`; returns the markdown.
    pub fn write(&self, out: &Path) -> Result<String> {
        fs::create_dir_all(out)
            .with_context(|| format!("cannot create the report folder {}", out.display()))?;
        let mut images = Vec::new();
        if !self.groups.is_empty() {
            plots::learning_curves(&self.groups, out)?;
            images.push(("Learning curves", "learning_curves.png"));
            if plots::guidance_fractions(&self.groups, out)?.is_some() {
                images.push(("Guidance fractions", "guidance_fractions.png"));
            }
        }
        let mut markdown = self
            .summary
            .markdown(&self.root.display().to_string(), &images);
        if let Some(versus) = &self.versus {
            markdown.push('\n');
            markdown.push_str(&versus.markdown());
        }
        if !self.end_states.is_empty() {
            markdown.push('\n');
            markdown.push_str(&self.end_states.markdown(&self.summary.reference));
        }
        let write = |name: &str, bytes: &[u8]| {
            let path = out.join(name);
            fs::write(&path, bytes).with_context(|| format!("cannot write {}", path.display()))
        };
        write("report.md", markdown.as_bytes())?;
        let json = serde_json::to_string_pretty(&self.to_json())?;
        write("report.json", json.as_bytes())?;
        Ok(markdown)
    }
}
