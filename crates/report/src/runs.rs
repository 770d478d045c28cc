//! Finding and reading run folders: the few config keys, the evaluations, the guidance
//! fractions and the training state at the end that a report needs, and whether each run
//! finished.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

/// One evaluation of a run (a row of `eval.csv`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Evaluation {
    pub env_step: u64,
    pub success_rate: f64,
    pub mean_return: f64,
}

/// The fraction of states guided by each candidate, per `updates.csv` row (Figure 5).
#[derive(Debug, Clone, PartialEq)]
pub struct GuidanceLog {
    /// Candidate names without the `guidance_` prefix: the sources, then `target`.
    pub candidates: Vec<String>,
    /// `(env_step, fraction per candidate)`, sorted by env step.
    pub rows: Vec<(u64, Vec<f64>)>,
}

/// Where a run's training stood at its end, from `updates.csv`: the last row, and α over
/// the second half of the budget (what eq. 6's −α log π term weighed while the policy was
/// being shaped). Fields are `None` when the log has no such column.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EndState {
    pub alpha: f64,
    /// Mean α over the rows at env steps past half of `total_env_steps`.
    pub late_alpha: f64,
    pub entropy: Option<f64>,
    pub q_mean: Option<f64>,
    /// KL(π_tar‖π_g) of eq. 7 (0 for SAC, which logs no guidance).
    pub kl: Option<f64>,
}

/// A run folder that could be read.
#[derive(Debug, Clone)]
pub struct Run {
    pub dir: PathBuf,
    pub task: String,
    /// `experiment.json`'s `method`, else the config's `agent.algorithm` (lowercase).
    pub method: String,
    pub seed: u64,
    pub total_env_steps: u64,
    /// Sorted by env step, one per env step (the last row written for it).
    pub evaluations: Vec<Evaluation>,
    /// `None` when `updates.csv` has no guidance columns (SAC) or is missing.
    pub guidance: Option<GuidanceLog>,
    /// `None` when `updates.csv` is missing, empty or has no `alpha` column.
    pub end_state: Option<EndState>,
    /// `None` when the run finished; otherwise why it counts as unfinished.
    pub unfinished: Option<String>,
}

/// A folder under the report's root that holds a `config.toml` but is not used.
#[derive(Debug, Clone, PartialEq)]
pub struct LeftOut {
    pub dir: PathBuf,
    pub reason: String,
}

/// Every run folder under a root, read or not.
#[derive(Debug, Default)]
pub struct Discovered {
    pub runs: Vec<Run>,
    /// Folders whose files could not be read (with the error).
    pub unreadable: Vec<LeftOut>,
}

/// Walks `root` recursively for run folders (folders with a `config.toml`; their subfolders
/// are not searched) and reads each. Folders named `*.failed-*` (runs an experiment moved
/// aside before starting them again) and `skip` (the report's own output) are passed over.
pub fn discover(root: &Path, skip: Option<&Path>) -> Result<Discovered> {
    anyhow::ensure!(
        root.is_dir(),
        "{} is not a folder of runs (it does not exist or is not a folder)",
        root.display()
    );
    let skip = skip.and_then(|s| s.canonicalize().ok());
    let mut found = Discovered::default();
    let mut pending = vec![root.to_owned()];
    while let Some(dir) = pending.pop() {
        if dir.join("config.toml").is_file() {
            match read_run(&dir) {
                Ok(run) => found.runs.push(run),
                Err(err) => found.unreadable.push(LeftOut {
                    dir,
                    reason: format!("{err:#}"),
                }),
            }
            continue;
        }
        let entries =
            fs::read_dir(&dir).with_context(|| format!("cannot list {}", dir.display()))?;
        let mut children = Vec::new();
        for entry in entries {
            let path = entry
                .with_context(|| format!("cannot list {}", dir.display()))?
                .path();
            let moved_aside = path
                .file_name()
                .is_some_and(|n| n.to_string_lossy().contains(".failed-"));
            let is_skipped = skip.is_some() && path.canonicalize().ok() == skip;
            if path.is_dir() && !moved_aside && !is_skipped {
                children.push(path);
            }
        }
        // Reverse-sorted onto a stack, so folders are read in name order.
        children.sort_unstable_by(|a, b| b.cmp(a));
        pending.extend(children);
    }
    Ok(found)
}

/// Reads one run folder.
pub fn read_run(dir: &Path) -> Result<Run> {
    let config = read_config(&dir.join("config.toml"))?;
    let method = match read_experiment_method(&dir.join("experiment.json"))? {
        Some(method) => method,
        None => config.algorithm.to_lowercase(),
    };
    let eval_path = dir.join("eval.csv");
    let evaluations = if eval_path.is_file() {
        let table = read_csv(&eval_path)?;
        let step = table.column(&eval_path, "env_step")?;
        let success = table.column(&eval_path, "success_rate")?;
        let mean_return = table.column(&eval_path, "mean_return")?;
        table
            .rows
            .iter()
            .map(|r| Evaluation {
                env_step: r[step] as u64,
                success_rate: r[success],
                mean_return: r[mean_return],
            })
            .collect()
    } else {
        Vec::new()
    };
    let updates_path = dir.join("updates.csv");
    let (guidance, end_state) = if updates_path.is_file() {
        let updates = read_csv(&updates_path)?;
        (
            read_guidance(&updates_path, &updates)?,
            read_end_state(&updates, config.total_env_steps),
        )
    } else {
        (None, None)
    };
    let summary = read_summary(&dir.join("summary.json"))?;
    let last_eval = evaluations.last().map(|e| e.env_step);
    let unfinished = if last_eval.is_some_and(|t| t >= config.total_env_steps)
        || summary.is_some_and(|s| !s.interrupted)
    {
        None
    } else {
        Some(match (last_eval, summary) {
            (_, Some(s)) if s.interrupted => format!(
                "interrupted at env step {} of {}",
                s.env_steps, config.total_env_steps
            ),
            (Some(t), _) => format!(
                "last evaluation at env step {t} of {}",
                config.total_env_steps
            ),
            (None, _) => "no evaluation yet".to_owned(),
        })
    };
    Ok(Run {
        dir: dir.to_owned(),
        task: config.task,
        method,
        seed: config.seed,
        total_env_steps: config.total_env_steps,
        evaluations,
        guidance,
        end_state,
        unfinished,
    })
}

/// The keys of a run's resolved `config.toml` that a report uses; other keys are ignored,
/// so that configs may gain keys without breaking reports.
struct RunKeys {
    task: String,
    algorithm: String,
    seed: u64,
    total_env_steps: u64,
}

fn read_config(path: &Path) -> Result<RunKeys> {
    let text =
        fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let table: toml::Table =
        toml::from_str(&text).with_context(|| format!("{} is not valid TOML", path.display()))?;
    let get = |section: &str, key: &str| -> Result<&toml::Value> {
        table
            .get(section)
            .and_then(|s| s.get(key))
            .with_context(|| format!("{} has no `{section}.{key}`", path.display()))
    };
    let integer = |section: &str, key: &str| -> Result<u64> {
        get(section, key)?
            .as_integer()
            .and_then(|v| u64::try_from(v).ok())
            .with_context(|| {
                format!(
                    "{}: `{section}.{key}` is not a non-negative integer",
                    path.display()
                )
            })
    };
    let string = |section: &str, key: &str| -> Result<String> {
        get(section, key)?
            .as_str()
            .map(str::to_owned)
            .with_context(|| format!("{}: `{section}.{key}` is not a string", path.display()))
    };
    Ok(RunKeys {
        task: string("env", "task")?,
        algorithm: string("agent", "algorithm")?,
        seed: integer("run", "seed")?,
        total_env_steps: integer("run", "total_env_steps")?,
    })
}

/// A JSON file that a run folder may lack (`None` then); unreadable or bad JSON is an error.
fn read_optional_json(path: &Path) -> Result<Option<serde_json::Value>> {
    if !path.is_file() {
        return Ok(None);
    }
    let text =
        fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text)
        .map(Some)
        .with_context(|| format!("{} is not JSON", path.display()))
}

fn read_experiment_method(path: &Path) -> Result<Option<String>> {
    let Some(value) = read_optional_json(path)? else {
        return Ok(None);
    };
    match value.get("method").and_then(|m| m.as_str()) {
        Some(method) => Ok(Some(method.to_owned())),
        None => bail!("{} has no string `method`", path.display()),
    }
}

#[derive(Clone, Copy)]
struct SummaryKeys {
    env_steps: u64,
    interrupted: bool,
}

fn read_summary(path: &Path) -> Result<Option<SummaryKeys>> {
    let Some(value) = read_optional_json(path)? else {
        return Ok(None);
    };
    Ok(Some(SummaryKeys {
        env_steps: value.get("env_steps").and_then(|v| v.as_u64()).unwrap_or(0),
        interrupted: value
            .get("interrupted")
            .and_then(|v| v.as_bool())
            .unwrap_or(false),
    }))
}

fn read_guidance(path: &Path, table: &NumericCsv) -> Result<Option<GuidanceLog>> {
    let step = table.column(path, "env_step")?;
    let columns: Vec<(usize, String)> = table
        .header
        .iter()
        .enumerate()
        .filter_map(|(i, h)| h.strip_prefix("guidance_").map(|n| (i, n.to_owned())))
        .collect();
    if columns.is_empty() {
        return Ok(None);
    }
    Ok(Some(GuidanceLog {
        candidates: columns.iter().map(|(_, n)| n.clone()).collect(),
        // Windows before guidance started log all fractions as 0: not part of Figure 5.
        rows: table
            .rows
            .iter()
            .map(|r| {
                (
                    r[step] as u64,
                    columns.iter().map(|&(i, _)| r[i]).collect::<Vec<_>>(),
                )
            })
            .filter(|(_, fractions)| fractions.iter().sum::<f64>() > 0.0)
            .collect(),
    }))
}

fn read_end_state(table: &NumericCsv, total_env_steps: u64) -> Option<EndState> {
    let find = |name: &str| table.header.iter().position(|h| h == name);
    let (alpha, step) = (find("alpha")?, find("env_step")?);
    let last = table.rows.last()?;
    let late: Vec<f64> = table
        .rows
        .iter()
        .filter(|r| 2 * (r[step] as u64) > total_env_steps)
        .map(|r| r[alpha])
        .collect();
    Some(EndState {
        alpha: last[alpha],
        late_alpha: if late.is_empty() {
            last[alpha]
        } else {
            late.iter().sum::<f64>() / late.len() as f64
        },
        entropy: find("entropy").map(|i| last[i]),
        q_mean: find("q_mean").map(|i| last[i]),
        kl: find("kl").map(|i| last[i]),
    })
}

/// A numeric CSV as the run folder's `CsvLog` writes it: one header line, then rows of
/// numbers. Sorted by `env_step`, keeping the last row written for each (a resumed run
/// repeats the steps after its checkpoint).
#[derive(Debug)]
pub struct NumericCsv {
    pub header: Vec<String>,
    pub rows: Vec<Vec<f64>>,
}

impl NumericCsv {
    fn column(&self, path: &Path, name: &str) -> Result<usize> {
        self.header
            .iter()
            .position(|h| h == name)
            .with_context(|| format!("{} has no `{name}` column", path.display()))
    }
}

/// Reads a metrics CSV (see [`NumericCsv`]). A last line cut short (a crash mid-write) is
/// ignored; any other malformed line is an error naming the file and line.
pub fn read_csv(path: &Path) -> Result<NumericCsv> {
    let text =
        fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let (_, header_line) = lines
        .next()
        .with_context(|| format!("{} is empty (no header)", path.display()))?;
    let header: Vec<String> = header_line
        .split(',')
        .map(|h| h.trim().to_owned())
        .collect();
    let step = header
        .iter()
        .position(|h| h == "env_step")
        .with_context(|| format!("{} has no `env_step` column", path.display()))?;
    let lines: Vec<(usize, &str)> = lines.collect();
    let mut by_step: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for (k, &(index, line)) in lines.iter().enumerate() {
        if line == header_line {
            continue;
        }
        let parsed: Result<Vec<f64>, _> = line.split(',').map(|v| v.trim().parse()).collect();
        match parsed {
            Ok(row) if row.len() == header.len() => {
                by_step.insert(row[step] as u64, row);
            }
            _ if k + 1 == lines.len() => {} // cut short by a crash
            _ => bail!(
                "{} line {}: expected {} numbers, found {line:?}",
                path.display(),
                index + 1,
                header.len()
            ),
        }
    }
    Ok(NumericCsv {
        header,
        rows: by_step.into_values().collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) {
        fs::write(dir.join(name), text).unwrap();
    }

    fn config(task: &str, algorithm: &str, seed: u64, total: u64) -> String {
        format!(
            "[run]\nname = \"x\"\nseed = {seed}\ntotal_env_steps = {total}\neval_every = 100\n\
             some_future_key = true\n[env]\ntask = \"{task}\"\n[agent]\nalgorithm = \"{algorithm}\"\n"
        )
    }

    #[test]
    fn repeated_env_steps_keep_the_last_row_and_a_cut_line_is_ignored() {
        let dir = tempfile::tempdir().unwrap();
        write(
            dir.path(),
            "eval.csv",
            "env_step,success_rate,mean_return\n100,0.1,1\n200,0.2,2\n200,0.9,3\n100,0.5,4\n300,0.",
        );
        let csv = read_csv(&dir.path().join("eval.csv")).unwrap();
        assert_eq!(csv.rows, vec![vec![100.0, 0.5, 4.0], vec![200.0, 0.9, 3.0]]);

        write(dir.path(), "bad.csv", "env_step,x\n1,2\n1,oops\n3,4\n");
        let err = read_csv(&dir.path().join("bad.csv")).unwrap_err();
        assert!(format!("{err:#}").contains("line 3"), "{err:#}");
    }

    #[test]
    fn a_run_is_finished_by_its_last_evaluation_or_its_summary() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        write(d, "config.toml", &config("reach-v3", "IOB", 4, 300));
        write(
            d,
            "eval.csv",
            "env_step,success_rate,mean_return\n100,0,0\n200,1,0\n",
        );
        write(
            d,
            "updates.csv",
            "env_step,alpha,guidance_reach-v3,guidance_target\n50,0.1,0,0\n100,0.1,0.25,0.75\n",
        );
        let run = read_run(d).unwrap();
        assert_eq!(
            (run.task.as_str(), run.method.as_str()),
            ("reach-v3", "iob")
        );
        assert_eq!((run.seed, run.total_env_steps), (4, 300));
        assert_eq!(
            run.unfinished.as_deref(),
            Some("last evaluation at env step 200 of 300")
        );
        let guidance = run.guidance.unwrap();
        assert_eq!(guidance.candidates, ["reach-v3", "target"]);
        assert_eq!(guidance.rows, vec![(100, vec![0.25, 0.75])]);
        // No row past half of the 300-step budget: late α falls back to the last row's.
        let end = run.end_state.unwrap();
        assert_eq!((end.alpha, end.late_alpha, end.entropy), (0.1, 0.1, None));

        write(
            d,
            "summary.json",
            r#"{"env_steps": 200, "interrupted": true}"#,
        );
        let run = read_run(d).unwrap();
        assert_eq!(
            run.unfinished.as_deref(),
            Some("interrupted at env step 200 of 300")
        );
        write(
            d,
            "summary.json",
            r#"{"env_steps": 300, "interrupted": false}"#,
        );
        assert_eq!(read_run(d).unwrap().unfinished, None);

        write(
            d,
            "summary.json",
            r#"{"env_steps": 200, "interrupted": true}"#,
        );
        write(
            d,
            "eval.csv",
            "env_step,success_rate,mean_return\n100,0,0\n300,1,0\n",
        );
        assert_eq!(read_run(d).unwrap().unfinished, None);

        write(d, "experiment.json", r#"{"method": "iob-6src", "seed": 4}"#);
        assert_eq!(read_run(d).unwrap().method, "iob-6src");
    }

    #[test]
    fn the_end_state_is_the_last_row_and_alpha_over_the_second_half() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        write(d, "config.toml", &config("reach-v3", "sac", 1, 400));
        write(
            d,
            "updates.csv",
            "env_step,alpha,entropy,q_mean,kl\n100,0.9,1,2,0\n200,0.5,0,3,0\n\
             300,0.4,-1,4,0.5\n400,0.2,-2,5,0.25\n",
        );
        let end = read_run(d).unwrap().end_state.unwrap();
        assert_eq!(end.alpha, 0.2);
        assert!((end.late_alpha - 0.3).abs() < 1e-12, "{end:?}");
        assert_eq!(
            (end.entropy, end.q_mean, end.kl),
            (Some(-2.0), Some(5.0), Some(0.25))
        );

        write(d, "updates.csv", "env_step,critic_loss\n100,1\n");
        assert_eq!(read_run(d).unwrap().end_state, None);
    }

    #[test]
    fn discovery_reads_run_folders_and_reports_broken_ones() {
        let root = tempfile::tempdir().unwrap();
        let good = root.path().join("push-v3/sac/seed-1");
        let broken = root.path().join("push-v3/sac/seed-2");
        let aside = root.path().join("push-v3/sac/seed-3.failed-17");
        for d in [&good, &broken, &aside] {
            fs::create_dir_all(d.join("checkpoints")).unwrap();
        }
        write(&good, "config.toml", &config("push-v3", "sac", 1, 100));
        write(
            &good,
            "eval.csv",
            "env_step,success_rate,mean_return\n100,1,0\n",
        );
        write(&broken, "config.toml", "[run]\nseed = 2\n");
        write(&aside, "config.toml", &config("push-v3", "sac", 3, 100));
        let found = discover(root.path(), None).unwrap();
        assert_eq!(found.runs.len(), 1);
        assert_eq!(found.runs[0].dir, good);
        assert_eq!(found.unreadable.len(), 1);
        assert_eq!(found.unreadable[0].dir, broken);
        assert!(found.unreadable[0].reason.contains("env.task"));

        assert!(discover(&root.path().join("missing"), None).is_err());
    }
}
