//! The report of a continual results folder (`iob continual run`: `<root>/<method>/seed-<s>/`
//! chains, each with a `continual_eval.csv` and one run folder per task), as the paper's
//! Table 3 and Figure 9 give it:
//!
//! - Success of a chain: the mean over all tasks of their success rates after the last
//!   task.
//! - Forgetting of a chain: the mean over all tasks `i` of `SR_i(end of task i) − SR_i(end)`
//!   (the last task's is 0 by definition, and counts, as in Continual World).
//! - FT of a method: the mean over tasks of `(AUC_i − AUC_i^ref) / (1 − AUC_i^ref)`, AUC_i
//!   being the method's AUC on task `i` during its own training (mean over seeds, as for
//!   the single-task report) and the reference single-task SAC runs of the same budget on
//!   the same task (`sac` runs found under the reference folder); tasks without a reference
//!   are left out of the mean, and FT is `null` when none has one.
//! - The curve (Figure 9): the mean success over all tasks through the sequence, from the
//!   all-task evaluations each task's run made during training (`sequence.csv`, with the
//!   suite's `curve_episodes`), else at the end of each task only; mean over seeds, with
//!   its 90% t-interval.
//!
//! Method and chain numbers are means over the chains that have evaluated every task after
//! the last one (complete chains); the others are listed as left out. Each method's
//! success, forgetting and FT have a 90% percentile-bootstrap interval over its chains and
//! the reference's seeds ([`bootstrap`]), and [`ContinualReport::compare_with`] gives every
//! method's numbers minus a baseline method's, with the interval of the difference.

mod bootstrap;

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::Serialize;
use serde_json::json;

use crate::runs::{self, LeftOut, read_run};
use crate::stats::{
    BOOTSTRAP_SEED, COVERAGE, RESAMPLES, auc, forward_transfer, mean, percentile_interval,
    t_interval,
};
use crate::versus::Difference;
use bootstrap::{Replicate, Sample};

/// The chain's evaluations after each task, `<chain>/continual_eval.csv`.
pub const CONTINUAL_EVAL_FILE: &str = "continual_eval.csv";

/// Whether `root` is a continual results folder: some `<root>/<method>/seed-*/` holds a
/// `continual_eval.csv`.
pub fn is_continual(root: &Path) -> bool {
    chains(root).map(|c| !c.is_empty()).unwrap_or(false)
}

fn chains(root: &Path) -> Result<Vec<(String, u64, PathBuf)>> {
    let mut out = Vec::new();
    for method in sorted_dirs(root)? {
        let name = method
            .file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .into_owned();
        for seed_dir in sorted_dirs(&method)? {
            let seed_name = seed_dir.file_name().unwrap_or_default().to_string_lossy();
            let Some(seed) = seed_name
                .strip_prefix("seed-")
                .and_then(|s| s.parse::<u64>().ok())
            else {
                continue;
            };
            if seed_dir.join(CONTINUAL_EVAL_FILE).is_file() {
                out.push((name.clone(), seed, seed_dir));
            }
        }
    }
    Ok(out)
}

fn sorted_dirs(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut dirs: Vec<PathBuf> = fs::read_dir(dir)
        .with_context(|| format!("cannot list {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    dirs.sort();
    Ok(dirs)
}

/// One chain's numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct Chain {
    pub seed: u64,
    pub dir: PathBuf,
    /// `sr[after][j]`: task `j`'s success rate at the end of task `after`.
    pub sr: Vec<Vec<f64>>,
    /// Environment step of the end of each task.
    pub env_steps: Vec<u64>,
    pub success: f64,
    pub forgetting: f64,
    /// Per task: the AUC of its own training, when its run folder has evaluations.
    pub aucs: Vec<Option<f64>>,
    /// The mean success over all tasks at each all-task evaluation during training, by
    /// env step of the sequence (empty without `sequence.csv` files).
    pub dense: Vec<(u64, f64)>,
}

/// One method's numbers over its complete chains.
#[derive(Debug, Clone, PartialEq)]
pub struct MethodResult {
    pub seeds: Vec<u64>,
    pub success: f64,
    pub forgetting: f64,
    /// Sample standard deviations over seeds (`None` with one seed).
    pub success_std: Option<f64>,
    pub forgetting_std: Option<f64>,
    /// 90% percentile-bootstrap intervals over the chains (and the reference's seeds).
    pub success_ci: Option<[f64; 2]>,
    pub forgetting_ci: Option<[f64; 2]>,
    pub ft_ci: Option<[f64; 2]>,
    /// Per task: the forward transfer, when a reference exists for it.
    pub ft_per_task: Vec<Option<f64>>,
    pub ft: Option<f64>,
    /// Per task end: (env step, mean over seeds of the mean success over tasks, 90% band).
    pub curve: Vec<(u64, f64, [f64; 2])>,
    pub chains: Vec<Chain>,
}

/// A continual results folder, read and summarised.
#[derive(Debug)]
pub struct ContinualReport {
    pub root: PathBuf,
    pub tasks: Vec<String>,
    pub methods: BTreeMap<String, MethodResult>,
    pub left_out: Vec<LeftOut>,
    /// The reference's AUCs per task, one a seed (empty where none was found).
    pub reference: Vec<Vec<f64>>,
    /// Every method's numbers minus a baseline method's, when asked for.
    pub versus: Option<ContinualVersus>,
}

/// Success, forgetting and FT of every other method minus the baseline's.
#[derive(Debug, Clone)]
pub struct ContinualVersus {
    pub baseline: String,
    pub methods: BTreeMap<String, ContinualDifference>,
}

/// One method's success, forgetting and FT minus the baseline's.
#[derive(Debug, Clone, Serialize)]
pub struct ContinualDifference {
    pub success: Difference,
    pub forgetting: Difference,
    /// `None` where either method has no FT on the tasks they share.
    pub ft: Option<Difference>,
}

/// A chain's `continual_eval.csv`: the task names in order, `sr[after][j]`, and the env
/// step at the end of each task.
type ChainEval = (Vec<String>, Vec<Vec<f64>>, Vec<u64>);

/// Reads a chain's `continual_eval.csv`.
fn read_chain(dir: &Path) -> Result<ChainEval> {
    let path = dir.join(CONTINUAL_EVAL_FILE);
    let text =
        fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut tasks: Vec<String> = Vec::new();
    let mut rows: Vec<(usize, usize, u64, f64)> = Vec::new();
    for (n, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let bad = || anyhow::anyhow!("{} line {}: {line:?}", path.display(), n + 1);
        if f.len() < 7 {
            return Err(bad());
        }
        let after: usize = f[0].parse().map_err(|_| bad())?;
        let step: u64 = f[2].parse().map_err(|_| bad())?;
        let j: usize = f[3].parse().map_err(|_| bad())?;
        let sr: f64 = f[5].parse().map_err(|_| bad())?;
        if tasks.len() <= j {
            tasks.resize(j + 1, String::new());
        }
        tasks[j] = f[4].to_owned();
        rows.push((after, j, step, sr));
    }
    let t = tasks.len();
    let afters = rows.iter().map(|r| r.0 + 1).max().unwrap_or(0);
    let mut sr = vec![vec![f64::NAN; t]; afters];
    let mut steps = vec![0; afters];
    for (after, j, step, v) in rows {
        sr[after][j] = v;
        steps[after] = step;
    }
    if sr.iter().flatten().any(|v| v.is_nan()) {
        bail!("{} misses some task's evaluation", path.display());
    }
    Ok((tasks, sr, steps))
}

/// A chain's mean success over all tasks at each all-task evaluation of its task runs
/// (`<i>-<task>/sequence.csv`), by env step of the sequence (task `i`'s steps offset by
/// `i · budget`); only evaluations that cover every task count.
fn dense_curve(chain: &Path, tasks: &[String], budget: u64) -> Vec<(u64, f64)> {
    let mut out = Vec::new();
    for (i, task) in tasks.iter().enumerate() {
        let path = chain.join(format!("{i:02}-{task}")).join("sequence.csv");
        // One row per (step, task): not `read_csv`, which keeps one row per step.
        let Ok(text) = fs::read_to_string(&path) else {
            continue;
        };
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
        let col = |name: &str| header.iter().position(|h| h.trim() == name);
        let (Some(step), Some(index), Some(success)) =
            (col("env_step"), col("task_index"), col("success_rate"))
        else {
            continue;
        };
        let mut by_step: BTreeMap<u64, BTreeMap<usize, f64>> = BTreeMap::new();
        for line in lines {
            let f: Vec<&str> = line.split(',').map(str::trim).collect();
            let parsed = (
                f.get(step).and_then(|v| v.parse::<f64>().ok()),
                f.get(index).and_then(|v| v.parse::<f64>().ok()),
                f.get(success).and_then(|v| v.parse::<f64>().ok()),
            );
            // A line cut short by a crash is skipped.
            if let (Some(t), Some(j), Some(v)) = parsed {
                by_step.entry(t as u64).or_default().insert(j as usize, v);
            }
        }
        for (t, per_task) in by_step {
            if per_task.len() == tasks.len() {
                let m = per_task.values().sum::<f64>() / tasks.len() as f64;
                out.push((i as u64 * budget + t, m));
            }
        }
    }
    out
}

fn sample_std(values: &[f64]) -> Option<f64> {
    let m = mean(values)?;
    (values.len() > 1).then(|| {
        (values.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (values.len() - 1) as f64).sqrt()
    })
}

/// Reads the chains under `root` and the reference runs under `reference_root` (default
/// `<root>/reference`; `sac` runs of each task's budget).
pub fn analyse_continual(root: &Path, reference_root: Option<&Path>) -> Result<ContinualReport> {
    let mut left_out = Vec::new();
    let mut tasks: Vec<String> = Vec::new();
    let mut by_method: BTreeMap<String, Vec<Chain>> = BTreeMap::new();
    let mut budget = None;
    for (method, seed, dir) in chains(root)? {
        let (names, sr, env_steps) = match read_chain(&dir) {
            Ok(c) => c,
            Err(err) => {
                left_out.push(LeftOut {
                    dir,
                    reason: format!("{err:#}"),
                });
                continue;
            }
        };
        if tasks.is_empty() {
            tasks = names.clone();
        }
        if names != tasks {
            left_out.push(LeftOut {
                dir,
                reason: format!("its tasks {names:?} are not the sequence {tasks:?}"),
            });
            continue;
        }
        if sr.len() < tasks.len() {
            left_out.push(LeftOut {
                dir,
                reason: format!(
                    "unfinished: evaluated after {} of {} tasks",
                    sr.len(),
                    tasks.len()
                ),
            });
            continue;
        }
        let last = &sr[tasks.len() - 1];
        let success = mean(last).unwrap_or(0.0);
        let forgetting = mean(
            &(0..tasks.len())
                .map(|i| sr[i][i] - last[i])
                .collect::<Vec<_>>(),
        )
        .unwrap_or(0.0);
        budget = budget.or(env_steps.first().copied());
        let aucs = tasks
            .iter()
            .enumerate()
            .map(|(i, task)| {
                let run = read_run(&dir.join(format!("{i:02}-{task}"))).ok()?;
                auc(&run.evaluations, run.total_env_steps)
            })
            .collect();
        let dense = dense_curve(&dir, &tasks, env_steps.first().copied().unwrap_or(0));
        by_method.entry(method).or_default().push(Chain {
            seed,
            dir,
            sr,
            env_steps,
            success,
            forgetting,
            aucs,
            dense,
        });
    }

    let reference_dir = reference_root
        .map(Path::to_owned)
        .unwrap_or_else(|| root.join("reference"));
    let mut reference: Vec<Vec<f64>> = vec![Vec::new(); tasks.len()];
    if reference_dir.is_dir() {
        let found = runs::discover(&reference_dir, None)?;
        left_out.extend(found.unreadable);
        for run in found.runs {
            let task = tasks.iter().position(|t| *t == run.task);
            match (task, &run.unfinished, budget) {
                (Some(i), None, Some(b)) if run.method == "sac" && run.total_env_steps == b => {
                    if let Some(a) = auc(&run.evaluations, b) {
                        reference[i].push(a);
                    }
                }
                _ => {}
            }
        }
    }
    let reference_aucs = mean_per_task(&reference);

    let methods = by_method
        .into_iter()
        .map(|(name, chains)| {
            let successes: Vec<f64> = chains.iter().map(|c| c.success).collect();
            let forgettings: Vec<f64> = chains.iter().map(|c| c.forgetting).collect();
            let ft_per_task: Vec<Option<f64>> = (0..tasks.len())
                .map(|i| {
                    let aucs: Vec<f64> = chains.iter().filter_map(|c| c.aucs[i]).collect();
                    forward_transfer(mean(&aucs)?, reference_aucs[i]?)
                })
                .collect();
            let fts: Vec<f64> = ft_per_task.iter().flatten().copied().collect();
            let dense = chains.iter().all(|c| !c.dense.is_empty());
            let mut at_step: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
            for c in chains.iter().filter(|_| dense) {
                for (t, v) in &c.dense {
                    at_step.entry(*t).or_default().push(*v);
                }
            }
            let dense_curve: Vec<(u64, f64, [f64; 2])> = at_step
                .into_iter()
                .filter(|(_, v)| v.len() == chains.len())
                .filter_map(|(t, v)| t_interval(&v).map(|(m, band)| (t, m, band)))
                .collect();
            let sparse = dense_curve.is_empty();
            let curve = (0..tasks.len())
                .filter(|_| sparse)
                .filter_map(|after| {
                    let per_seed: Vec<f64> = chains
                        .iter()
                        .map(|c| mean(&c.sr[after]).unwrap_or(0.0))
                        .collect();
                    let step = chains[0].env_steps[after];
                    let m = mean(&per_seed)?;
                    let band = t_interval(&per_seed).map_or([m, m], |(_, b)| b);
                    Some((step, m, band))
                })
                .chain(dense_curve)
                .collect();
            let sample = Sample {
                chains: &chains,
                ft_tasks: ft_tasks(&ft_per_task),
            };
            let replicates =
                bootstrap::replicates(&[sample], &reference, RESAMPLES, BOOTSTRAP_SEED).remove(0);
            let interval = |value: fn(&Replicate) -> Option<f64>| {
                let values: Vec<f64> = replicates.iter().filter_map(value).collect();
                percentile_interval(&values, COVERAGE)
            };
            let ft = mean(&fts);
            let result = MethodResult {
                seeds: chains.iter().map(|c| c.seed).collect(),
                success: mean(&successes).unwrap_or(0.0),
                forgetting: mean(&forgettings).unwrap_or(0.0),
                success_std: sample_std(&successes),
                forgetting_std: sample_std(&forgettings),
                success_ci: interval(|r| Some(r.success)),
                forgetting_ci: interval(|r| Some(r.forgetting)),
                ft_ci: ft.and(interval(|r| r.ft)),
                ft,
                ft_per_task,
                curve,
                chains,
            };
            (name, result)
        })
        .collect();
    Ok(ContinualReport {
        root: root.to_owned(),
        tasks,
        methods,
        left_out,
        reference,
        versus: None,
    })
}

/// The mean of each task's values, where it has any.
fn mean_per_task(values: &[Vec<f64>]) -> Vec<Option<f64>> {
    values.iter().map(|v| mean(v)).collect()
}

/// The tasks a method's FT averages over: those with a forward transfer.
fn ft_tasks(ft_per_task: &[Option<f64>]) -> Vec<usize> {
    (0..ft_per_task.len())
        .filter(|&i| ft_per_task[i].is_some())
        .collect()
}

impl ContinualReport {
    /// The reference AUC per task (mean over its seeds), where found.
    pub fn reference_aucs(&self) -> Vec<Option<f64>> {
        mean_per_task(&self.reference)
    }

    /// Compares every other method with `baseline`: success, forgetting and FT minus the
    /// baseline's, each with the 90% bootstrap interval of the difference (both methods'
    /// chains drawn in each replicate, the reference's seeds once for both FTs). FT's
    /// difference averages over the tasks where both have one.
    pub fn compare_with(&mut self, baseline: &str) -> Result<()> {
        let Some(base) = self.methods.get(baseline) else {
            bail!(
                "--versus {baseline}: no complete chain of `{baseline}` under {} (methods: {})",
                self.root.display(),
                self.methods.keys().cloned().collect::<Vec<_>>().join(", ")
            );
        };
        let reference_aucs = self.reference_aucs();
        let mut methods = BTreeMap::new();
        for (name, m) in self.methods.iter().filter(|(n, _)| *n != baseline) {
            // Both FTs over the same tasks, so that the difference compares like with like.
            let shared: Vec<usize> = ft_tasks(&m.ft_per_task)
                .into_iter()
                .filter(|i| base.ft_per_task[*i].is_some())
                .collect();
            let samples = [
                Sample {
                    chains: &m.chains,
                    ft_tasks: shared.clone(),
                },
                Sample {
                    chains: &base.chains,
                    ft_tasks: shared.clone(),
                },
            ];
            let r = bootstrap::replicates(&samples, &self.reference, RESAMPLES, BOOTSTRAP_SEED);
            let difference = |point: f64, value: fn(&Replicate) -> Option<f64>, tasks: usize| {
                let replicates = r[0]
                    .iter()
                    .zip(&r[1])
                    .map(|(a, b)| Some(value(a)? - value(b)?))
                    .collect();
                Difference::new(point, replicates, tasks)
            };
            let all = self.tasks.len();
            let ft_mean = |per_task: &[Option<f64>]| {
                mean(
                    &shared
                        .iter()
                        .filter_map(|&i| per_task[i])
                        .collect::<Vec<_>>(),
                )
            };
            let ft = match (ft_mean(&m.ft_per_task), ft_mean(&base.ft_per_task)) {
                (Some(a), Some(b)) => Some(difference(a - b, |r| r.ft, shared.len())),
                _ => None,
            };
            // Per-chain values for the Welch intervals; a chain's FT is over the shared
            // tasks against the reference's mean AUC (common to both sides).
            let per_chain = |chains: &[Chain], value: fn(&Chain) -> f64| -> Vec<f64> {
                chains.iter().map(value).collect()
            };
            let chain_fts = |chains: &[Chain]| -> Vec<f64> {
                chains
                    .iter()
                    .filter_map(|c| {
                        let fts: Option<Vec<f64>> = shared
                            .iter()
                            .map(|&i| forward_transfer(c.aucs[i]?, reference_aucs[i]?))
                            .collect();
                        mean(&fts?)
                    })
                    .collect()
            };
            let success = difference(m.success - base.success, |r| Some(r.success), all)
                .with_welch(
                    &per_chain(&m.chains, |c| c.success),
                    &per_chain(&base.chains, |c| c.success),
                );
            let forgetting =
                difference(m.forgetting - base.forgetting, |r| Some(r.forgetting), all).with_welch(
                    &per_chain(&m.chains, |c| c.forgetting),
                    &per_chain(&base.chains, |c| c.forgetting),
                );
            let ft = ft.map(|d| d.with_welch(&chain_fts(&m.chains), &chain_fts(&base.chains)));
            methods.insert(
                name.clone(),
                ContinualDifference {
                    success,
                    forgetting,
                    ft,
                },
            );
        }
        self.versus = Some(ContinualVersus {
            baseline: baseline.to_owned(),
            methods,
        });
        Ok(())
    }

    /// `{"methods": {M: {"success", "forgetting", "ft", "seeds", ...}}, "tasks": [...]}`.
    pub fn to_json(&self) -> serde_json::Value {
        let methods: serde_json::Map<String, serde_json::Value> = self
            .methods
            .iter()
            .map(|(name, m)| {
                (
                    name.clone(),
                    json!({
                        "success": m.success,
                        "forgetting": m.forgetting,
                        "ft": m.ft,
                        "seeds": m.seeds,
                        "success_std": m.success_std,
                        "forgetting_std": m.forgetting_std,
                        "success_ci": m.success_ci,
                        "forgetting_ci": m.forgetting_ci,
                        "ft_ci": m.ft_ci,
                        "ft_per_task": m.ft_per_task,
                        "curve": m.curve.iter().map(|(t, v, [lo, hi])| json!({
                            "env_step": t, "mean_success": v, "lo": lo, "hi": hi
                        })).collect::<Vec<_>>(),
                    }),
                )
            })
            .collect();
        let mut out = json!({
            "tasks": self.tasks,
            "reference_auc": self.reference_aucs(),
            "methods": methods,
            "left_out": self.left_out.iter().map(|l| json!({
                "dir": l.dir.display().to_string(), "reason": l.reason
            })).collect::<Vec<_>>(),
        });
        if let Some(v) = &self.versus {
            out["versus"] = json!({"baseline": v.baseline, "methods": v.methods});
        }
        out
    }

    /// Warnings for stderr: chains left out, tasks without a reference.
    pub fn warnings(&self) -> Vec<String> {
        let mut w: Vec<String> = self
            .left_out
            .iter()
            .map(|l| format!("left out {}: {}", l.dir.display(), l.reason))
            .collect();
        for (task, r) in self.tasks.iter().zip(self.reference_aucs()) {
            if r.is_none() {
                w.push(format!(
                    "task {task} has no finished single-task `sac` reference run of the same \
                     budget: no forward transfer for it"
                ));
            }
        }
        if self.methods.is_empty() {
            w.push(format!("no complete chain under {}", self.root.display()));
        }
        w
    }

    /// The Table 3 markdown.
    pub fn markdown(&self, image: Option<&str>) -> String {
        let fmt = |v: f64, sd: Option<f64>| match sd {
            Some(sd) => format!("{v:.2} ± {sd:.2}"),
            None => format!("{v:.2}"),
        };
        let mut s = format!(
            "# Continual learning: {}\n\nTasks, in order: {}.\n\n\
             | method | seeds | success | forgetting | FT |\n|---|---|---|---|---|\n",
            self.root.display(),
            self.tasks.join(", ")
        );
        for (name, m) in &self.methods {
            s.push_str(&format!(
                "| {name} | {} | {} | {} | {} |\n",
                m.seeds.len(),
                fmt(m.success, m.success_std),
                fmt(m.forgetting, m.forgetting_std),
                m.ft.map_or("-".into(), |v| format!("{v:.2}"))
            ));
        }
        s.push_str(
            "\nSuccess: mean over tasks at the end of the sequence; forgetting: mean over tasks \
             of SR_i(end of task i) − SR_i(end); FT against single-task SAC of the same budget \
             (mean ± sd over seeds).\n",
        );
        let ci = |ci: Option<[f64; 2]>| {
            ci.map_or("–".into(), |[lo, hi]| format!("[{lo:.2}, {hi:.2}]"))
        };
        s.push_str(&format!(
            "\n90% percentile-bootstrap intervals ({RESAMPLES} resamples of the chains and of \
             the reference's seeds; coarse with few chains):\n\n\
             | method | success | forgetting | FT |\n|---|---|---|---|\n"
        ));
        for (name, m) in &self.methods {
            s.push_str(&format!(
                "| {name} | {} | {} | {} |\n",
                ci(m.success_ci),
                ci(m.forgetting_ci),
                ci(m.ft_ci)
            ));
        }
        if let Some(v) = &self.versus {
            s.push_str(&format!(
                "\n## Minus `{}`'s\n\nEach method's numbers minus `{}`'s, with the 90% \
                 bootstrap interval of the difference; p>0 = share of the resamples above 0; \
                 Welch: the 90% Welch interval over the chains (two or more a side), wider \
                 and more honest than the bootstrap with few chains.\n\n\
                 | method | success | forgetting | FT |\n|---|---|---|---|\n",
                v.baseline, v.baseline
            ));
            for (name, d) in &v.methods {
                s.push_str(&format!(
                    "| {name} | {} | {} | {} |\n",
                    d.success.markdown_cell(2),
                    d.forgetting.markdown_cell(2),
                    d.ft.as_ref().map_or("–".into(), |d| d.markdown_cell(2))
                ));
            }
        }
        if let Some(image) = image {
            s.push_str(&format!(
                "\n## Average success over all tasks through the sequence\n\n![]({image})\n"
            ));
        }
        s
    }

    /// Writes `report.md`, `report.json` and `continual_curve.{png,svg}` into `out`.
    pub fn write(&self, out: &Path) -> Result<String> {
        fs::create_dir_all(out)
            .with_context(|| format!("cannot create the report folder {}", out.display()))?;
        let image = if self.methods.is_empty() {
            None
        } else {
            let curves: Vec<(&str, &[crate::plots::CurvePoint])> = self
                .methods
                .iter()
                .map(|(name, m)| (name.as_str(), m.curve.as_slice()))
                .collect();
            crate::plots::continual_curve(&curves, self.tasks.len(), out)?;
            Some("continual_curve.png")
        };
        let markdown = self.markdown(image);
        let write = |name: &str, bytes: &[u8]| {
            let path = out.join(name);
            fs::write(&path, bytes).with_context(|| format!("cannot write {}", path.display()))
        };
        write("report.md", markdown.as_bytes())?;
        write(
            "report.json",
            serde_json::to_string_pretty(&self.to_json())?.as_bytes(),
        )?;
        Ok(markdown)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stats::welch_interval;

    fn run_folder(dir: &Path, task: &str, algorithm: &str, successes: &[f64]) {
        fs::create_dir_all(dir).unwrap();
        fs::write(
            dir.join("config.toml"),
            format!(
                "[run]\nseed = 1\ntotal_env_steps = 200\n[env]\ntask = \"{task}\"\n\
                 [agent]\nalgorithm = \"{algorithm}\"\n"
            ),
        )
        .unwrap();
        let mut csv = String::from("env_step,success_rate,mean_return\n");
        for (k, s) in successes.iter().enumerate() {
            csv.push_str(&format!("{},{s},0\n", (k + 1) * 100));
        }
        fs::write(dir.join("eval.csv"), csv).unwrap();
    }

    /// `sr[after][j]` as the runner writes it.
    fn chain(root: &Path, method: &str, seed: u64, sr: &[[f64; 2]], aucs: [&[f64]; 2]) {
        let dir = root.join(method).join(format!("seed-{seed}"));
        let tasks = ["reach-v3", "push-v3"];
        let mut csv = String::from(
            "after_task,after_task_name,env_step,task_index,task,success_rate,mean_return\n",
        );
        for (after, row) in sr.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                csv.push_str(&format!(
                    "{after},{},{},{j},{},{v},0\n",
                    tasks[after],
                    (after + 1) * 200,
                    tasks[j]
                ));
            }
        }
        fs::create_dir_all(&dir).unwrap();
        fs::write(dir.join(CONTINUAL_EVAL_FILE), csv).unwrap();
        for (i, task) in tasks.iter().enumerate() {
            run_folder(&dir.join(format!("{i:02}-{task}")), task, "sac", aucs[i]);
        }
    }

    /// Fine-tuning's two chains of the tests: success 0.4 and 0.7, forgetting 0.3 each.
    fn finetune_chains(root: &Path) {
        chain(
            root,
            "finetune",
            1,
            &[[0.8, 0.0], [0.2, 0.6]],
            [&[0.5, 1.0], &[0.0, 0.5]],
        );
        chain(
            root,
            "finetune",
            2,
            &[[1.0, 0.0], [0.4, 1.0]],
            [&[0.5, 1.0], &[0.5, 0.5]],
        );
    }

    #[test]
    fn versus_gives_the_welch_interval_of_the_chains_where_both_sides_have_two() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        let sr = |a: f64, b: f64| [[a, 0.0], [a, b]];
        finetune_chains(root);
        chain(
            root,
            "packnet",
            1,
            &sr(0.8, 0.4),
            [&[0.5, 1.0], &[0.0, 0.0]],
        );
        chain(
            root,
            "packnet",
            2,
            &sr(0.6, 0.2),
            [&[0.5, 0.5], &[0.5, 0.5]],
        );
        chain(
            root,
            "packnet-iob",
            1,
            &sr(0.6, 0.2),
            [&[0.5, 0.5], &[0.5, 0.5]],
        );
        let reference = [("reach-v3", [0.5, 0.5]), ("push-v3", [0.0, 0.5])];
        for (task, successes) in reference {
            let dir = root.join(format!("reference/{task}/sac/seed-1"));
            run_folder(&dir, task, "sac", &successes);
        }
        let mut report = analyse_continual(root, None).unwrap();
        report.compare_with("packnet").unwrap();
        let finetune = &report.versus.as_ref().unwrap().methods["finetune"];
        // Success per chain: finetune 0.4, 0.7; packnet 0.6, 0.4.
        let [lo, hi] = finetune.success.welch_ci.unwrap();
        let [want_lo, want_hi] = welch_interval(&[0.4, 0.7], &[0.6, 0.4]).unwrap();
        assert!((lo - want_lo).abs() < 1e-12 && (hi - want_hi).abs() < 1e-12);
        // FT per chain, the mean over reach (reference AUC 0.5) and push (0.25): finetune
        // (0.5 + 0) / 2 and (0.5 + 1/3) / 2, packnet (0.5 − 1/3) / 2 and (0 + 1/3) / 2;
        // the means' difference is the point, 1/3 − 1/8.
        let ft = finetune.ft.as_ref().unwrap();
        let (finetune_fts, packnet_fts) = ([0.25, 5.0 / 12.0], [1.0 / 12.0, 1.0 / 6.0]);
        assert!(
            (ft.difference - 5.0 / 24.0).abs() < 1e-12,
            "{}",
            ft.difference
        );
        let [lo, hi] = ft.welch_ci.unwrap();
        let [want_lo, want_hi] = welch_interval(&finetune_fts, &packnet_fts).unwrap();
        assert!((lo - want_lo).abs() < 1e-12 && (hi - want_hi).abs() < 1e-12);
        // One chain a side: no variance, no Welch interval (and none in the JSON).
        let one = &report.versus.as_ref().unwrap().methods["packnet-iob"];
        assert_eq!(one.success.welch_ci, None);
        let json = report.to_json();
        assert!(json["versus"]["methods"]["finetune"]["success"]["welch_ci"].is_array());
        assert!(
            json["versus"]["methods"]["packnet-iob"]["success"]
                .get("welch_ci")
                .is_none()
        );
        assert!(report.markdown(None).contains(" Welch ["));
    }

    #[test]
    fn success_forgetting_and_forward_transfer_follow_table_3() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        finetune_chains(root);
        chain(
            root,
            "packnet",
            1,
            &[[0.8, 0.0], [0.8, 0.4]],
            [&[0.5, 1.0], &[0.0, 0.0]],
        );
        // Unfinished: evaluated after the first task only.
        chain(root, "packnet-iob", 1, &[[0.8, 0.0]], [&[0.5, 1.0], &[]]);
        run_folder(
            &root.join("reference/reach-v3/sac/seed-1"),
            "reach-v3",
            "sac",
            &[0.5, 0.5],
        );
        run_folder(
            &root.join("reference/push-v3/sac/seed-1"),
            "push-v3",
            "sac",
            &[0.0, 0.5],
        );
        assert!(is_continual(root));
        let report = analyse_continual(root, None).unwrap();
        assert_eq!(report.tasks, ["reach-v3", "push-v3"]);
        assert_eq!(report.reference_aucs(), [Some(0.5), Some(0.25)]);
        let f = &report.methods["finetune"];
        assert_eq!(f.seeds, [1, 2]);
        // Seed 1: (0.2 + 0.6) / 2 = 0.4; seed 2: (0.4 + 1.0) / 2 = 0.7.
        assert!((f.success - 0.55).abs() < 1e-12, "{}", f.success);
        // Seed 1: ((0.8 - 0.2) + 0) / 2 = 0.3; seed 2: ((1.0 - 0.4) + 0) / 2 = 0.3.
        assert!((f.forgetting - 0.3).abs() < 1e-12, "{}", f.forgetting);
        // Reach: AUC 0.75 vs 0.5 -> 0.5; push: mean AUC (0.25 + 0.5) / 2 = 0.375 vs 0.25
        // -> 1/6; the mean 1/3.
        assert!((f.ft.unwrap() - (0.5 + 1.0 / 6.0) / 2.0).abs() < 1e-12);
        let p = &report.methods["packnet"];
        assert_eq!(p.forgetting, 0.0);
        assert!((p.success - 0.6).abs() < 1e-12);
        assert_eq!(p.curve.len(), 2);
        assert!((p.curve[0].1 - 0.4).abs() < 1e-12 && (p.curve[1].1 - 0.6).abs() < 1e-12);
        assert!(!report.methods.contains_key("packnet-iob"));
        assert!(
            report
                .left_out
                .iter()
                .any(|l| l.reason.contains("after 1 of 2"))
        );
        // Two chains of success 0.4 and 0.7: the bootstrap's means are 0.4, 0.55 and 0.7
        // with probabilities 1/4, 1/2 and 1/4, so the 90% interval is their extremes.
        let ci = f.success_ci.unwrap();
        assert!(
            (ci[0] - 0.4).abs() < 1e-12 && (ci[1] - 0.7).abs() < 1e-12,
            "{ci:?}"
        );
        let ci = f.forgetting_ci.unwrap();
        assert!(
            (ci[0] - 0.3).abs() < 1e-12 && (ci[1] - 0.3).abs() < 1e-12,
            "{ci:?}"
        );
        let mut report = report;
        let err = report.compare_with("packnet-iob").unwrap_err().to_string();
        assert!(err.contains("no complete chain of `packnet-iob`"), "{err}");
        report.compare_with("packnet").unwrap();
        let versus = report.versus.as_ref().unwrap();
        assert!(!versus.methods.contains_key("packnet"));
        let finetune = &versus.methods["finetune"];
        let success = &finetune.success;
        // 0.55 − 0.6; packnet's one chain and the references' one seed do not move.
        assert!((success.difference + 0.05).abs() < 1e-12);
        let [lo, hi] = success.ci.unwrap();
        assert!(
            (lo + 0.2).abs() < 1e-12 && (hi - 0.1).abs() < 1e-12,
            "{lo} {hi}"
        );
        assert!((success.above_zero.unwrap() - 0.25).abs() < 0.02);
        assert!((finetune.forgetting.difference - 0.3).abs() < 1e-12);
        // FT: finetune 1/3; packnet (0.5 + (0 − 0.25) / 0.75) / 2 = 1/12.
        let ft = finetune.ft.as_ref().unwrap();
        assert!((ft.difference - 0.25).abs() < 1e-12 && ft.tasks == 2);
        assert_eq!(finetune.success.tasks, 2);
        let json = report.to_json();
        for key in [
            "success",
            "forgetting",
            "ft",
            "seeds",
            "success_ci",
            "ft_ci",
        ] {
            assert!(json["methods"]["finetune"].get(key).is_some(), "{key}");
        }
        assert_eq!(json["versus"]["baseline"], "packnet");
        assert!(json["versus"]["methods"]["finetune"]["ft"]["ci"].is_array());
        let out = dir.path().join("out");
        let md = report.write(&out).unwrap();
        assert!(
            md.contains("| finetune | 2 | 0.55 ± 0.21 | 0.30 ± 0.00 | 0.33 |"),
            "{md}"
        );
        assert!(
            md.contains("| finetune | [0.40, 0.70] | [0.30, 0.30] |"),
            "{md}"
        );
        assert!(
            md.contains("## Minus `packnet`'s") && md.contains("| finetune | -0.05 [-0.20, +0.10]"),
            "{md}"
        );
        assert!(
            out.join("continual_curve.png").is_file() && out.join("continual_curve.svg").is_file()
        );
    }
}
