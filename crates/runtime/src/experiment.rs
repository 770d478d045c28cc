//! Experiment grids (`iob experiment`): a suite file names a base run config, methods
//! (config overrides), targets and seeds. Each (seed, target, method) is one `iob train`
//! child process in its own folder, `<out_dir>/<target>/<method>/seed-<seed>`, which is
//! started, resumed or skipped according to what that folder already holds, so a grid can
//! be stopped and run again until it is complete.

use std::collections::{BTreeSet, VecDeque};
use std::fmt;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, bail, ensure};
use iob_config::{RunConfig, SourceConfig};
use serde::{Deserialize, Serialize};

use crate::run_dir::write_atomic;
use crate::trainer::LATEST;

/// Provenance of one run of a grid, `<run_dir>/experiment.json` (read by `iob report`).
pub const EXPERIMENT_FILE: &str = "experiment.json";
/// Keys every run of a grid sets itself, so a method may not.
const GRID_KEYS: &[(&str, &str)] = &[("env", "task"), ("run", "seed"), ("run", "name")];

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SuiteFile {
    suite: SuiteSection,
    methods: Vec<MethodSection>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SuiteSection {
    name: String,
    base: PathBuf,
    out_dir: PathBuf,
    targets: Vec<String>,
    seeds: Vec<u64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct MethodSection {
    name: String,
    targets: Option<Vec<String>>,
    #[serde(default)]
    config: toml::Table,
}

/// One method of a suite: a name and the run-config keys it sets over the base.
#[derive(Debug, Clone)]
pub struct Method {
    pub name: String,
    /// The targets this method runs on (all of the suite's when the file lists none).
    pub targets: Vec<String>,
    pub config: toml::Table,
}

/// A parsed suite file.
#[derive(Debug, Clone)]
pub struct Suite {
    /// The suite file, as given.
    pub path: PathBuf,
    pub name: String,
    /// The base config file (resolved against the suite file's folder).
    pub base_path: PathBuf,
    pub base: toml::Table,
    pub out_dir: PathBuf,
    pub targets: Vec<String>,
    pub seeds: Vec<u64>,
    pub methods: Vec<Method>,
}

/// Which part of a grid to act on; an empty list means all.
#[derive(Debug, Clone, Default)]
pub struct GridFilter {
    pub methods: Vec<String>,
    pub targets: Vec<String>,
    pub seeds: Vec<u64>,
}

/// One run of the grid, resolved and validated.
#[derive(Debug, Clone)]
pub struct PlannedRun {
    pub method: String,
    pub target: String,
    pub seed: u64,
    pub dir: PathBuf,
    pub config: RunConfig,
}

/// What a run folder holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RunState {
    /// `summary.json` of a run that was not interrupted and reached its budget.
    Done { env_steps: u64 },
    /// A checkpoint to resume from (`step`: its env step, when its counters are readable).
    Partial { step: Option<u64>, total: u64 },
    /// A `train` child of some grid is working in the folder now (`pid`).
    Running { pid: u32 },
    /// A folder with neither: the run died before its first checkpoint.
    Crashed,
    /// No folder yet.
    Pending,
}

impl fmt::Display for RunState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RunState::Done { .. } => write!(f, "done"),
            RunState::Partial {
                step: Some(step),
                total,
            } => write!(f, "partial (step {step} of {total})"),
            RunState::Partial { step: None, total } => write!(f, "partial (step ? of {total})"),
            RunState::Running { pid } => write!(f, "running (pid {pid})"),
            RunState::Crashed => write!(f, "pending (crashed before its first checkpoint)"),
            RunState::Pending => write!(f, "pending"),
        }
    }
}

/// `<run_dir>/experiment.json`: which grid cell a run folder is, and what code ran it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExperimentRecord {
    pub suite: String,
    pub method: String,
    pub target: String,
    pub seed: u64,
    /// `git rev-parse HEAD` in the directory the grid ran from (null outside a checkout).
    pub commit: Option<String>,
    /// Whether that checkout had uncommitted changes (null outside a checkout).
    pub dirty: Option<bool>,
    pub iob_version: String,
    /// First start, RFC 3339 UTC.
    pub started_at: String,
    /// Every later resume, RFC 3339 UTC.
    #[serde(default)]
    pub resumed_at: Vec<String>,
}

/// How `iob experiment run` runs its grid.
#[derive(Debug, Clone)]
pub struct ExperimentOptions {
    /// The program whose `train` subcommand runs each cell (the running `iob-core`).
    pub exe: PathBuf,
    /// At most this many runs at once.
    pub jobs: usize,
    pub filter: GridFilter,
    /// Resolve, validate and print the plan; start nothing.
    pub dry_run: bool,
}

/// How a grid went.
#[derive(Debug, Clone, Default)]
pub struct ExperimentReport {
    pub planned: usize,
    pub skipped: usize,
    pub started: usize,
    pub resumed: usize,
    pub finished: usize,
    /// Runs stopped by Ctrl-C / SIGTERM after a final checkpoint.
    pub stopped: usize,
    /// Runs that failed, with their logs.
    pub failed: Vec<(PathBuf, PathBuf)>,
    /// Whether the grid was stopped by a signal.
    pub interrupted: bool,
}

impl Suite {
    /// Reads a suite file and its base config.
    pub fn load(path: &Path) -> Result<Self> {
        let text = fs::read_to_string(path)
            .with_context(|| format!("cannot read suite file {}", path.display()))?;
        let file: SuiteFile = toml::from_str(&text)
            .with_context(|| format!("suite file {} is not valid", path.display()))?;
        let SuiteFile { suite, methods } = file;
        let err = |key: &str, message: String| {
            anyhow::anyhow!("suite file {}: `{key}` {message}", path.display())
        };
        ensure!(
            !suite.name.is_empty(),
            err("suite.name", "must not be empty".into())
        );
        ensure!(
            !suite.targets.is_empty(),
            err("suite.targets", "must name at least one task".into())
        );
        ensure!(
            !suite.seeds.is_empty(),
            err("suite.seeds", "must list at least one seed".into())
        );
        ensure!(
            !methods.is_empty(),
            err("methods", "needs at least one [[methods]] entry".into())
        );
        for target in &suite.targets {
            ensure!(
                is_folder_name(target),
                err(
                    "suite.targets",
                    format!("{target:?} cannot be a folder name")
                )
            );
        }
        if let Some(dup) = first_duplicate(&suite.targets) {
            return Err(err("suite.targets", format!("lists {dup:?} twice")));
        }
        if let Some(dup) = first_duplicate(&suite.seeds) {
            return Err(err("suite.seeds", format!("lists {dup} twice")));
        }
        let names: Vec<&String> = methods.iter().map(|m| &m.name).collect();
        if let Some(dup) = first_duplicate(&names) {
            return Err(err("methods.name", format!("{dup:?} is used twice")));
        }
        let mut resolved = Vec::with_capacity(methods.len());
        for (i, method) in methods.into_iter().enumerate() {
            ensure!(
                is_folder_name(&method.name),
                err(
                    &format!("methods[{i}].name"),
                    format!("{:?} cannot be a folder name", method.name)
                )
            );
            for (table, key) in GRID_KEYS {
                let set = method
                    .config
                    .get(*table)
                    .and_then(|t| t.as_table())
                    .is_some_and(|t| t.contains_key(*key));
                ensure!(
                    !set,
                    err(
                        &format!("methods[{i}].config.{table}.{key}"),
                        "is set by the grid for every run (targets, seeds and run names); remove it".into()
                    )
                );
            }
            let targets = match method.targets {
                None => suite.targets.clone(),
                Some(targets) => {
                    ensure!(
                        !targets.is_empty(),
                        err(
                            &format!("methods[{i}].targets"),
                            "must name at least one target (or be left out)".into()
                        )
                    );
                    if let Some(t) = targets.iter().find(|t| !suite.targets.contains(t)) {
                        return Err(err(
                            &format!("methods[{i}].targets"),
                            format!("names {t:?}, which is not in suite.targets"),
                        ));
                    }
                    targets
                }
            };
            resolved.push(Method {
                name: method.name,
                targets,
                config: method.config,
            });
        }
        let base_path = path.parent().unwrap_or(Path::new("")).join(&suite.base);
        let base_text = fs::read_to_string(&base_path).with_context(|| {
            format!(
                "cannot read base config {} (`suite.base` in {})",
                base_path.display(),
                path.display()
            )
        })?;
        let base: toml::Table = toml::from_str(&base_text)
            .with_context(|| format!("base config {} is not valid TOML", base_path.display()))?;
        Ok(Self {
            path: path.to_owned(),
            name: suite.name,
            base_path,
            base,
            out_dir: suite.out_dir,
            targets: suite.targets,
            seeds: suite.seeds,
            methods: resolved,
        })
    }

    /// The folder of one run.
    pub fn run_dir(&self, target: &str, method: &str, seed: u64) -> PathBuf {
        self.out_dir
            .join(target)
            .join(method)
            .join(format!("seed-{seed}"))
    }

    /// The run config of one cell: base, deep-merged with the method's keys, then the
    /// target, seed and run name; parsed and validated.
    pub fn resolve(&self, method: &Method, target: &str, seed: u64) -> Result<RunConfig> {
        let mut table = self.base.clone();
        deep_merge(&mut table, &method.config);
        let grid_values = [
            ("env", "task", toml::Value::from(target)),
            ("run", "seed", toml::Value::from(seed as i64)),
            (
                "run",
                "name",
                toml::Value::from(run_name(&self.name, target, &method.name, seed)),
            ),
        ];
        for (section, key, value) in grid_values {
            let entry = table
                .entry(section)
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            let Some(section_table) = entry.as_table_mut() else {
                bail!(
                    "{}: `{section}` must be a table (in the base config or method {:?})",
                    self.path.display(),
                    method.name
                );
            };
            section_table.insert(key.to_owned(), value);
        }
        let text = toml::to_string(&table).context("cannot write a resolved run config")?;
        let origin = PathBuf::from(format!(
            "{} (method {}, target {target}, seed {seed}, over base {})",
            self.path.display(),
            method.name,
            self.base_path.display()
        ));
        Ok(RunConfig::parse(&text, &origin)?)
    }

    /// Every run the filter selects, seeds outermost (so a grid stopped early has covered
    /// every method on every target for its first seeds), then targets, then methods.
    pub fn runs(&self, filter: &GridFilter) -> Result<Vec<PlannedRun>> {
        let known = |kind: &str, wanted: &[String], have: Vec<String>| -> Result<()> {
            for w in wanted {
                ensure!(
                    have.contains(w),
                    "--{kind} {w}: suite {} has no such {kind} (it has {})",
                    self.path.display(),
                    have.join(", ")
                );
            }
            Ok(())
        };
        known(
            "method",
            &filter.methods,
            self.methods.iter().map(|m| m.name.clone()).collect(),
        )?;
        known("target", &filter.targets, self.targets.clone())?;
        let seeds: Vec<String> = filter.seeds.iter().map(u64::to_string).collect();
        known(
            "seed",
            &seeds,
            self.seeds.iter().map(u64::to_string).collect(),
        )?;
        let pick = |list: &[String], item: &String| list.is_empty() || list.contains(item);
        let mut runs = Vec::new();
        for &seed in &self.seeds {
            if !filter.seeds.is_empty() && !filter.seeds.contains(&seed) {
                continue;
            }
            for target in self.targets.iter().filter(|t| pick(&filter.targets, t)) {
                for method in &self.methods {
                    if !method.targets.contains(target) || !pick(&filter.methods, &method.name) {
                        continue;
                    }
                    runs.push(PlannedRun {
                        method: method.name.clone(),
                        target: target.clone(),
                        seed,
                        dir: self.run_dir(target, &method.name, seed),
                        config: self.resolve(method, target, seed)?,
                    });
                }
            }
        }
        Ok(runs)
    }
}

/// `<suite>-<target>-<method>-s<seed>`, the `run.name` of one cell.
pub fn run_name(suite: &str, target: &str, method: &str, seed: u64) -> String {
    format!("{suite}-{target}-{method}-s{seed}")
}

/// Merges `over` into `base`: tables merge key by key (recursively); arrays and scalars
/// replace what was there.
pub fn deep_merge(base: &mut toml::Table, over: &toml::Table) {
    for (key, value) in over {
        match (base.get_mut(key), value) {
            (Some(toml::Value::Table(mine)), toml::Value::Table(theirs)) => {
                deep_merge(mine, theirs)
            }
            _ => {
                base.insert(key.clone(), value.clone());
            }
        }
    }
}

/// Where a grid notes the pid of the `train` child it started in a run folder, so that a
/// second grid on the same suite leaves that run alone; removed when the child exits.
const RUNNING_FILE: &str = "running.pid";

/// The pid of a live `train` child working in `dir`. A file left by a grid that died is
/// ignored: its pid is gone, or now belongs to a process that is not training this run.
fn live_child(dir: &Path) -> Option<u32> {
    let pid: u32 = fs::read_to_string(dir.join(RUNNING_FILE))
        .ok()?
        .trim()
        .parse()
        .ok()?;
    let cmdline = fs::read(format!("/proc/{pid}/cmdline")).ok()?;
    let cmdline = String::from_utf8_lossy(&cmdline);
    // `<target>/<method>/seed-<n>`: the same whatever folder the other grid ran from.
    let tail: PathBuf = dir
        .components()
        .rev()
        .take(3)
        .collect::<Vec<_>>()
        .into_iter()
        .rev()
        .collect();
    (cmdline.contains("train") && cmdline.contains(&*tail.to_string_lossy())).then_some(pid)
}

/// What the run folder `dir` holds, for a run of `total` env steps.
pub fn run_state(dir: &Path, total: u64) -> RunState {
    if let Some(pid) = live_child(dir) {
        return RunState::Running { pid };
    }
    let summary = fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
    if let Some(summary) = summary {
        let interrupted = summary["interrupted"].as_bool().unwrap_or(true);
        let env_steps = summary["env_steps"].as_u64().unwrap_or(0);
        if !interrupted && env_steps >= total {
            return RunState::Done { env_steps };
        }
    }
    let checkpoints = dir.join("checkpoints");
    if checkpoints.join(LATEST).is_file() {
        let step = fs::read_to_string(checkpoints.join("trainer.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|v| v["env_steps"].as_u64());
        return RunState::Partial { step, total };
    }
    if dir.exists() {
        RunState::Crashed
    } else {
        RunState::Pending
    }
}

/// What the grid will do with one run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Action {
    Skip,
    Start,
    /// Move the crashed folder aside, then start.
    Restart,
    Resume,
}

impl Action {
    fn describe(self) -> &'static str {
        match self {
            Action::Skip => "skip",
            Action::Start => "start",
            Action::Restart => "move aside, start",
            Action::Resume => "resume",
        }
    }
}

/// The state of every selected run and what to do with it; a partial run whose stored
/// config is not what the suite resolves now is an error.
fn plan(suite: &Suite, filter: &GridFilter) -> Result<Vec<(PlannedRun, RunState, Action)>> {
    let mut plans = Vec::new();
    for run in suite.runs(filter)? {
        let state = run_state(&run.dir, run.config.run.total_env_steps);
        let action = match state {
            RunState::Done { .. } => {
                if let Ok(Some(difference)) = stored_config_difference(&run) {
                    eprintln!(
                        "warning: {} is done, with a config that differs from what {} resolves \
                         now ({difference}); kept as it is (move it away to run it again)",
                        run.dir.display(),
                        suite.path.display()
                    );
                }
                Action::Skip
            }
            RunState::Running { pid } => {
                eprintln!(
                    "warning: {} is being trained by pid {pid} (another grid?); left alone",
                    run.dir.display()
                );
                Action::Skip
            }
            RunState::Pending => Action::Start,
            RunState::Crashed => Action::Restart,
            RunState::Partial { .. } => {
                let difference = stored_config_difference(&run).with_context(|| {
                    format!("partial run {} cannot be resumed", run.dir.display())
                })?;
                if let Some(difference) = difference {
                    bail!(
                        "the partial run {} was started with a config ({}) that differs from \
                         what {} resolves for method {} on {} seed {} ({difference}); the suite \
                         changed under a running grid: restore the suite, or move that run \
                         folder away to start it afresh",
                        run.dir.display(),
                        run.dir.join("config.toml").display(),
                        suite.path.display(),
                        run.method,
                        run.target,
                        run.seed
                    );
                }
                Action::Resume
            }
        };
        plans.push((run, state, action));
    }
    Ok(plans)
}

/// How the config stored in a run folder differs from the suite's resolution of that run
/// (the first differing key), or `None` when they are the same.
fn stored_config_difference(run: &PlannedRun) -> Result<Option<String>> {
    let stored = RunConfig::load(run.dir.join("config.toml"))?;
    if stored == run.config {
        return Ok(None);
    }
    let parse = |c: &RunConfig| toml::from_str::<toml::Table>(&c.to_toml()).unwrap_or_default();
    Ok(Some(
        first_difference(&parse(&stored), &parse(&run.config), "")
            .map_or("their values differ".into(), |(key, there, now)| {
                format!("first difference: `{key}` is {there} there, {now} now")
            }),
    ))
}

/// The first dotted key whose value differs between `a` and `b`, with both values.
fn first_difference(
    a: &toml::Table,
    b: &toml::Table,
    prefix: &str,
) -> Option<(String, String, String)> {
    let keys: BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    for key in keys {
        let dotted = if prefix.is_empty() {
            key.clone()
        } else {
            format!("{prefix}.{key}")
        };
        match (a.get(key), b.get(key)) {
            (Some(toml::Value::Table(x)), Some(toml::Value::Table(y))) => {
                if let Some(found) = first_difference(x, y, &dotted) {
                    return Some(found);
                }
            }
            (x, y) if x != y => {
                let show = |v: Option<&toml::Value>| v.map_or("unset".into(), |v| v.to_string());
                return Some((dotted, show(x), show(y)));
            }
            _ => {}
        }
    }
    None
}

/// The plan as a table: seed, target, method, state, folder (and, for a dry run, what
/// would be done).
fn plan_table(plans: &[(PlannedRun, RunState, Action)], with_action: bool) -> String {
    let mut rows = vec![vec![
        "seed".to_owned(),
        "target".into(),
        "method".into(),
        "state".into(),
    ]];
    if with_action {
        rows[0].push("action".into());
    }
    rows[0].push("folder".into());
    for (run, state, action) in plans {
        let mut row = vec![
            run.seed.to_string(),
            run.target.clone(),
            run.method.clone(),
            state.to_string(),
        ];
        if with_action {
            row.push(action.describe().into());
        }
        row.push(run.dir.display().to_string());
        rows.push(row);
    }
    let columns = rows[0].len();
    let widths: Vec<usize> = (0..columns)
        .map(|c| rows.iter().map(|r| r[c].len()).max().unwrap_or(0))
        .collect();
    let mut out = String::new();
    for row in rows {
        let cells: Vec<String> = row
            .iter()
            .zip(&widths)
            .enumerate()
            .map(|(c, (cell, w))| {
                if c + 1 == columns {
                    cell.clone()
                } else {
                    format!("{cell:<w$}")
                }
            })
            .collect();
        out.push_str(&cells.join("  "));
        out.push('\n');
    }
    out
}

fn count_states(plans: &[(PlannedRun, RunState, Action)]) -> String {
    let count = |f: fn(&RunState) -> bool| plans.iter().filter(|(_, s, _)| f(s)).count();
    format!(
        "{} runs ({} done, {} partial, {} pending)",
        plans.len(),
        count(|s| matches!(s, RunState::Done { .. })),
        count(|s| matches!(s, RunState::Partial { .. } | RunState::Running { .. })),
        count(|s| matches!(s, RunState::Pending | RunState::Crashed)),
    )
}

/// `iob experiment status`: the table of every selected run, its folder and state.
pub fn status_table(suite: &Suite, filter: &GridFilter) -> Result<String> {
    let runs = suite.runs(filter)?;
    let plans: Vec<_> = runs
        .into_iter()
        .map(|run| {
            let state = run_state(&run.dir, run.config.run.total_env_steps);
            (run, state, Action::Skip)
        })
        .collect();
    let mut out = format!(
        "suite {} ({}): {}\n{}",
        suite.name,
        suite.path.display(),
        count_states(&plans),
        plan_table(&plans, false)
    );
    for (run, state, _) in &plans {
        if matches!(state, RunState::Done { .. } | RunState::Partial { .. })
            && let Ok(Some(difference)) = stored_config_difference(run)
        {
            out.push_str(&format!(
                "note: {} holds a config that differs from the suite's ({difference})\n",
                run.dir.display()
            ));
        }
    }
    Ok(out)
}

/// Checkpoint source files that the runs about to start or resume need but that are missing.
fn missing_sources(plans: &[(PlannedRun, RunState, Action)]) -> Vec<String> {
    let mut missing = BTreeSet::new();
    for (run, _, action) in plans {
        if *action == Action::Skip {
            continue;
        }
        for source in &run.config.sources {
            if let SourceConfig::Checkpoint { path } = source
                && !path.is_file()
            {
                missing.insert(format!("{} (method {})", path.display(), run.method));
            }
        }
    }
    missing.into_iter().collect()
}

/// `iob experiment run`: starts, resumes or skips every selected run, at most
/// `options.jobs` at once, until all are done, one fails (the others go on), or Ctrl-C /
/// SIGTERM stops them (forwarded to the children, which checkpoint and exit).
pub fn run_experiment(suite: &Suite, options: &ExperimentOptions) -> Result<ExperimentReport> {
    ensure!(options.jobs >= 1, "--jobs must be at least 1");
    let plans = plan(suite, &options.filter)?;
    let missing = missing_sources(&plans);
    let mut report = ExperimentReport {
        planned: plans.len(),
        skipped: plans.iter().filter(|p| p.2 == Action::Skip).count(),
        ..Default::default()
    };
    if options.dry_run {
        print!("{}", plan_table(&plans, true));
        for m in &missing {
            eprintln!("warning: source checkpoint {m} does not exist yet");
        }
        println!(
            "dry run of suite {}: all {} resolve and validate; nothing started",
            suite.name,
            count_states(&plans)
        );
        return Ok(report);
    }
    ensure!(
        missing.is_empty(),
        "source checkpoints needed by suite {} are missing: {}; produce them first",
        suite.path.display(),
        missing.join(", ")
    );

    let signals = Arc::new(AtomicUsize::new(0));
    {
        let signals = signals.clone();
        // Refused only if this process already has a handler; the grid then cannot forward.
        let _ = ctrlc::set_handler(move || {
            signals.fetch_add(1, Ordering::SeqCst);
        });
    }
    let (commit, dirty) = git_provenance();
    let mut queue: VecDeque<(PlannedRun, Action)> = plans
        .into_iter()
        .filter(|(_, _, a)| *a != Action::Skip)
        .map(|(run, _, action)| (run, action))
        .collect();
    if report.skipped > 0 {
        println!(
            "{} of {} runs already done, skipped",
            report.skipped, report.planned
        );
    }
    let mut running: Vec<(PlannedRun, Child, Instant)> = Vec::new();
    let mut terminated = false;
    let mut killed = false;
    loop {
        let signalled = signals.load(Ordering::SeqCst);
        if signalled > 0 && !terminated {
            terminated = true;
            report.interrupted = true;
            eprintln!(
                "stopping: asking {} running run(s) to checkpoint and exit (again to kill them)",
                running.len()
            );
            for (_, child, _) in &running {
                crate::launch::terminate(child);
            }
        }
        if signalled > 1 && !killed {
            killed = true;
            for (_, child, _) in &mut running {
                let _ = child.kill();
            }
        }
        while !terminated && running.len() < options.jobs {
            let Some((run, action)) = queue.pop_front() else {
                break;
            };
            match start_run(suite, &run, action, &options.exe, &commit, dirty) {
                Ok(child) => {
                    if action == Action::Resume {
                        report.resumed += 1;
                    } else {
                        report.started += 1;
                    }
                    running.push((run, child, Instant::now()));
                }
                Err(err) => {
                    println!("failed  {}: {err:#}", run.dir.display());
                    let log = train_log(&run.dir);
                    report.failed.push((run.dir, log));
                }
            }
        }
        let mut i = 0;
        while i < running.len() {
            match running[i].1.try_wait() {
                Ok(None) => i += 1,
                result => {
                    let (run, _, began) = running.swap_remove(i);
                    finish_run(&run, result.ok().flatten(), began, &mut report);
                }
            }
        }
        if running.is_empty() && (terminated || queue.is_empty()) {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    println!(
        "suite {}: {} runs; {} skipped (done before), {} started, {} resumed; {} finished, \
         {} stopped, {} failed{}",
        suite.name,
        report.planned,
        report.skipped,
        report.started,
        report.resumed,
        report.finished,
        report.stopped,
        report.failed.len(),
        if report.interrupted {
            format!("; interrupted, {} not started", queue.len())
        } else {
            String::new()
        }
    );
    Ok(report)
}

fn train_log(dir: &Path) -> PathBuf {
    dir.join("logs").join("train.log")
}

/// Prepares a run's folder and starts its `train` child.
fn start_run(
    suite: &Suite,
    run: &PlannedRun,
    action: Action,
    exe: &Path,
    commit: &Option<String>,
    dirty: Option<bool>,
) -> Result<Child> {
    let now = rfc3339_utc(SystemTime::now());
    let record_path = run.dir.join(EXPERIMENT_FILE);
    let mut command = Command::new(exe);
    command.arg("train");
    if action == Action::Resume {
        let mut record = fs::read_to_string(&record_path)
            .ok()
            .and_then(|t| serde_json::from_str::<ExperimentRecord>(&t).ok())
            .unwrap_or_else(|| new_record(suite, run, commit, dirty, now.clone()));
        record.resumed_at.push(now);
        write_atomic(&record_path, &serde_json::to_vec_pretty(&record)?)?;
        command.arg("--resume").arg(&run.dir);
    } else {
        if action == Action::Restart {
            let stamp = SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            let mut aside = run.dir.clone().into_os_string();
            aside.push(format!(".failed-{stamp}"));
            fs::rename(&run.dir, &aside).with_context(|| {
                format!("cannot move the crashed run {} aside", run.dir.display())
            })?;
            eprintln!(
                "{} died before its first checkpoint; moved it to {} and starting afresh",
                run.dir.display(),
                PathBuf::from(&aside).display()
            );
        }
        fs::create_dir_all(run.dir.join("logs"))
            .with_context(|| format!("cannot create run folder {}", run.dir.display()))?;
        // The child reads this and RunDir::create writes the same text back.
        let config_path = run.dir.join("config.toml");
        write_atomic(&config_path, run.config.to_toml().as_bytes())?;
        let record = new_record(suite, run, commit, dirty, now);
        write_atomic(&record_path, &serde_json::to_vec_pretty(&record)?)?;
        command
            .arg("--config")
            .arg(&config_path)
            .arg("--out")
            .arg(&run.dir);
    }
    command.arg("--no-progress");
    fs::create_dir_all(run.dir.join("logs"))
        .with_context(|| format!("cannot create {}", run.dir.join("logs").display()))?;
    let (out, err) = crate::launch::log_file(&train_log(&run.dir))?;
    let child = command
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .spawn()
        .with_context(|| format!("cannot start {}", exe.display()))?;
    write_atomic(
        &run.dir.join(RUNNING_FILE),
        child.id().to_string().as_bytes(),
    )?;
    let verb = if action == Action::Resume {
        "resumed"
    } else {
        "started"
    };
    println!(
        "{verb} {} ({} on {}, seed {})",
        run.dir.display(),
        run.method,
        run.target,
        run.seed
    );
    Ok(child)
}

fn new_record(
    suite: &Suite,
    run: &PlannedRun,
    commit: &Option<String>,
    dirty: Option<bool>,
    now: String,
) -> ExperimentRecord {
    ExperimentRecord {
        suite: suite.name.clone(),
        method: run.method.clone(),
        target: run.target.clone(),
        seed: run.seed,
        commit: commit.clone(),
        dirty,
        iob_version: env!("CARGO_PKG_VERSION").to_owned(),
        started_at: now,
        resumed_at: Vec::new(),
    }
}

/// Reports a child that exited (`status` None: it could not be waited for).
fn finish_run(
    run: &PlannedRun,
    status: Option<std::process::ExitStatus>,
    began: Instant,
    report: &mut ExperimentReport,
) {
    let _ = fs::remove_file(run.dir.join(RUNNING_FILE));
    let log = train_log(&run.dir);
    let took = human_duration(began.elapsed());
    let summary = fs::read_to_string(run.dir.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
    match (status, summary) {
        (Some(s), Some(summary)) if s.success() => {
            let steps = summary["env_steps"].as_u64().unwrap_or(0);
            if summary["interrupted"].as_bool().unwrap_or(false) {
                report.stopped += 1;
                println!(
                    "stopped {} at step {steps} of {} after {took} (run again to resume)",
                    run.dir.display(),
                    run.config.run.total_env_steps
                );
            } else {
                report.finished += 1;
                let success = summary["final_success_rate"]
                    .as_f64()
                    .map_or("-".into(), |v| format!("{v:.2}"));
                println!(
                    "finished {} in {took}: {steps} env steps, final success {success}",
                    run.dir.display()
                );
            }
        }
        (status, _) => {
            let why = status.map_or("could not be waited for".into(), |s| s.to_string());
            println!(
                "failed  {} ({why}); log: {}",
                run.dir.display(),
                log.display()
            );
            report.failed.push((run.dir.clone(), log));
        }
    }
}

/// `42 s`, `3.5 min` or `2.1 h`.
fn human_duration(d: Duration) -> String {
    let s = d.as_secs_f64();
    if s < 60.0 {
        format!("{s:.0} s")
    } else if s < 3600.0 {
        format!("{:.1} min", s / 60.0)
    } else {
        format!("{:.1} h", s / 3600.0)
    }
}

/// The commit and dirtiness of the git checkout in the current directory, if it is one.
fn git_provenance() -> (Option<String>, Option<bool>) {
    let git = |args: &[&str]| {
        Command::new("git")
            .args(args)
            .stderr(Stdio::null())
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
    };
    let commit = git(&["rev-parse", "HEAD"]);
    let dirty = commit
        .as_ref()
        .and_then(|_| git(&["status", "--porcelain"]))
        .map(|s| !s.is_empty());
    (commit, dirty)
}

/// `time` as RFC 3339 in UTC, to the second (e.g. `2026-12-15T20:23:00Z`).
pub fn rfc3339_utc(time: SystemTime) -> String {
    let secs = time.duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Days since 1970-01-01 to a civil date (H. Hinnant's `civil_from_days`).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

fn is_folder_name(name: &str) -> bool {
    !name.is_empty()
        && name != "."
        && name != ".."
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
}

fn first_duplicate<T: PartialEq>(items: &[T]) -> Option<&T> {
    items
        .iter()
        .enumerate()
        .find(|(i, item)| items[..*i].contains(item))
        .map(|(_, item)| item)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(text: &str) -> toml::Table {
        toml::from_str(text).unwrap()
    }

    #[test]
    fn deep_merge_merges_tables_and_replaces_arrays_and_scalars() {
        let mut base = table(
            "[run]\nseed = 1\nname = \"b\"\n[agent]\nactor_hidden = [1, 2, 3]\nbeta = 30.0\n\
             [[sources]]\nkind = \"random\"\n[[sources]]\nkind = \"random\"\n",
        );
        let over = table(
            "sources = []\n[agent]\nactor_hidden = [9]\nepsilon = 0.5\n[env]\ntask = \"t\"\n",
        );
        deep_merge(&mut base, &over);
        let expected = table(
            "sources = []\n[run]\nseed = 1\nname = \"b\"\n[agent]\nactor_hidden = [9]\n\
             beta = 30.0\nepsilon = 0.5\n[env]\ntask = \"t\"\n",
        );
        assert_eq!(base, expected);
    }

    fn write_suite(dir: &Path, methods: &str) -> PathBuf {
        fs::write(
            dir.join("base.toml"),
            "[run]\ntotal_env_steps = 500\n[env]\ntask = \"point-reach\"\n\
             [agent]\nalgorithm = \"sac\"\nbeta = 10.0\n",
        )
        .unwrap();
        let path = dir.join("suite.toml");
        let text = format!(
            "[suite]\nname = \"mini\"\nbase = \"base.toml\"\nout_dir = \"{}\"\n\
             targets = [\"point-reach\", \"other\"]\nseeds = [7, 8]\n{methods}",
            dir.join("out").display()
        );
        fs::write(&path, text).unwrap();
        path
    }

    const TWO_METHODS: &str = "[[methods]]\nname = \"sac\"\n\
        [[methods]]\nname = \"iob\"\ntargets = [\"point-reach\"]\n\
        [methods.config.agent]\nalgorithm = \"iob\"\n\
        [[methods.config.sources]]\nkind = \"random\"\n";

    #[test]
    fn resolution_names_runs_and_orders_seeds_outermost() {
        let dir = tempfile::tempdir().unwrap();
        let suite = Suite::load(&write_suite(dir.path(), TWO_METHODS)).unwrap();
        let runs = suite.runs(&GridFilter::default()).unwrap();
        let cells: Vec<(u64, &str, &str)> = runs
            .iter()
            .map(|r| (r.seed, r.target.as_str(), r.method.as_str()))
            .collect();
        assert_eq!(
            cells,
            [
                (7, "point-reach", "sac"),
                (7, "point-reach", "iob"),
                (7, "other", "sac"),
                (8, "point-reach", "sac"),
                (8, "point-reach", "iob"),
                (8, "other", "sac"),
            ]
        );
        let iob = &runs[1];
        assert_eq!(iob.config.run.name, "mini-point-reach-iob-s7");
        assert_eq!(iob.config.run.seed, 7);
        assert_eq!(iob.config.env.task, "point-reach");
        assert_eq!(iob.config.agent.algorithm, iob_config::Algorithm::Iob);
        assert_eq!(iob.config.agent.beta, 10.0, "the base's keys survive");
        assert_eq!(iob.config.run.total_env_steps, 500);
        assert_eq!(iob.config.sources, vec![SourceConfig::Random]);
        assert_eq!(iob.dir, dir.path().join("out/point-reach/iob/seed-7"));
        assert_eq!(runs[2].config.env.task, "other");

        let filter = GridFilter {
            methods: vec!["iob".into()],
            targets: vec![],
            seeds: vec![8],
        };
        let picked = suite.runs(&filter).unwrap();
        assert_eq!(picked.len(), 1);
        assert_eq!(picked[0].config.run.name, "mini-point-reach-iob-s8");
        let unknown = GridFilter {
            methods: vec!["cup".into()],
            ..Default::default()
        };
        let err = suite.runs(&unknown).unwrap_err().to_string();
        assert!(
            err.contains("--method cup") && err.contains("sac, iob"),
            "{err}"
        );
    }

    #[test]
    fn bad_method_keys_name_the_suite_and_the_method() {
        let dir = tempfile::tempdir().unwrap();
        let methods = "[[methods]]\nname = \"odd\"\n[methods.config.agent]\nbogus = 1\n";
        let suite = Suite::load(&write_suite(dir.path(), methods)).unwrap();
        let err = format!("{:#}", suite.runs(&GridFilter::default()).unwrap_err());
        assert!(
            err.contains("suite.toml (method odd") && err.contains("bogus"),
            "{err}"
        );

        let methods = "[[methods]]\nname = \"x\"\n[methods.config.run]\nseed = 3\n";
        let err = format!(
            "{:#}",
            Suite::load(&write_suite(dir.path(), methods)).unwrap_err()
        );
        assert!(err.contains("`methods[0].config.run.seed`"), "{err}");

        let methods = "[[methods]]\nname = \"x\"\ntargets = [\"nope\"]\n";
        let err = format!(
            "{:#}",
            Suite::load(&write_suite(dir.path(), methods)).unwrap_err()
        );
        assert!(
            err.contains("`methods[0].targets`") && err.contains("nope"),
            "{err}"
        );

        let methods = "[[methods]]\nname = \"x\"\ncolour = 1\n";
        let err = format!(
            "{:#}",
            Suite::load(&write_suite(dir.path(), methods)).unwrap_err()
        );
        assert!(
            err.contains("suite.toml") && err.contains("colour"),
            "{err}"
        );
    }

    #[test]
    fn run_state_reads_summary_and_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("r");
        assert_eq!(run_state(&run, 100), RunState::Pending);
        fs::create_dir_all(run.join("checkpoints")).unwrap();
        assert_eq!(run_state(&run, 100), RunState::Crashed);
        fs::write(run.join("checkpoints").join(LATEST), b"x").unwrap();
        assert_eq!(
            run_state(&run, 100),
            RunState::Partial {
                step: None,
                total: 100
            }
        );
        fs::write(
            run.join("checkpoints/trainer.json"),
            r#"{"env_steps": 40, "episodes": 2}"#,
        )
        .unwrap();
        fs::write(
            run.join("summary.json"),
            r#"{"env_steps": 40, "interrupted": true}"#,
        )
        .unwrap();
        let partial = run_state(&run, 100);
        assert_eq!(
            partial,
            RunState::Partial {
                step: Some(40),
                total: 100
            }
        );
        assert_eq!(partial.to_string(), "partial (step 40 of 100)");
        fs::write(
            run.join("summary.json"),
            r#"{"env_steps": 100, "interrupted": false}"#,
        )
        .unwrap();
        assert_eq!(run_state(&run, 100), RunState::Done { env_steps: 100 });
        // The same folder is not done for a larger budget.
        assert!(matches!(run_state(&run, 200), RunState::Partial { .. }));
    }

    #[test]
    fn a_run_another_grid_is_training_is_left_alone_and_a_stale_pid_file_is_not() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("hammer-v3/iob/seed-1");
        fs::create_dir_all(&run).unwrap();
        // A live process whose command line is `... train <run folder>`; the `; true` keeps
        // the shell from exec'ing `sleep` in its place (which would change the command line).
        let mut child = Command::new("sh")
            .args(["-c", "sleep 30; true", "train"])
            .arg(&run)
            .spawn()
            .unwrap();
        fs::write(run.join(RUNNING_FILE), child.id().to_string()).unwrap();
        // The child's command line is its own only once it has exec'd: wait for that.
        let began = std::time::Instant::now();
        while run_state(&run, 100) == RunState::Crashed && began.elapsed().as_secs() < 5 {
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        let state = run_state(&run, 100);
        assert_eq!(state, RunState::Running { pid: child.id() });
        assert_eq!(state.to_string(), format!("running (pid {})", child.id()));
        child.kill().unwrap();
        child.wait().unwrap();
        // Its pid is gone: the folder reads as what it holds (no checkpoint: crashed).
        assert_eq!(run_state(&run, 100), RunState::Crashed);
        // A pid that is alive but not training this run (this test process) is ignored too.
        fs::write(run.join(RUNNING_FILE), std::process::id().to_string()).unwrap();
        assert_eq!(run_state(&run, 100), RunState::Crashed);
    }

    #[test]
    fn first_difference_names_the_dotted_key() {
        let a = table("[agent]\nbeta = 30.0\n[run]\nseed = 1\n");
        let b = table("[agent]\nbeta = 10.0\n[run]\nseed = 1\n");
        assert_eq!(
            first_difference(&a, &b, ""),
            Some(("agent.beta".into(), "30.0".into(), "10.0".into()))
        );
        assert_eq!(first_difference(&a, &a, ""), None);
    }

    #[test]
    fn rfc3339_of_known_instants() {
        let at = |s: u64| rfc3339_utc(UNIX_EPOCH + Duration::from_secs(s));
        assert_eq!(at(0), "1970-01-01T00:00:00Z");
        assert_eq!(at(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(at(1_798_761_599), "2026-12-31T23:59:59Z");
    }
}
