//! Which runs a grid selects, what each run's folder holds, and what the grid will do with it.

use std::collections::BTreeSet;
use std::fmt;
use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use iob_config::{RunConfig, SourceConfig};

use super::suite::Suite;
use crate::trainer::LATEST;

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

impl Suite {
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

/// Where a grid notes the pid of the `train` child it started in a run folder, so that a
/// second grid on the same suite leaves that run alone; removed when the child exits.
pub(crate) const RUNNING_FILE: &str = "running.pid";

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
pub(super) enum Action {
    Skip,
    Start,
    /// Move the crashed folder aside, then start.
    Restart,
    Resume,
}

impl Action {
    pub(super) fn describe(self) -> &'static str {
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
pub(super) fn plan(
    suite: &Suite,
    filter: &GridFilter,
) -> Result<Vec<(PlannedRun, RunState, Action)>> {
    let mut plans = Vec::new();
    for run in suite.runs(filter)? {
        let (state, action) = decide(suite, &run)?;
        plans.push((run, state, action));
    }
    Ok(plans)
}

/// The state of `run`'s folder now, and what a grid does with it. A grid asks again right
/// before it starts each queued run, since another grid may have taken or finished it
/// since the plan was made.
pub(super) fn decide(suite: &Suite, run: &PlannedRun) -> Result<(RunState, Action)> {
    let state = run_state(&run.dir, run.config.run.total_env_steps);
    let action = match state {
        RunState::Done { .. } => {
            if let Ok(Some(difference)) = stored_config_difference(run) {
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
            let difference = stored_config_difference(run)
                .with_context(|| format!("partial run {} cannot be resumed", run.dir.display()))?;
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
    Ok((state, action))
}

/// How the config stored in a run folder differs from the suite's resolution of that run
/// (the first differing key), or `None` when they are the same.
pub(super) fn stored_config_difference(run: &PlannedRun) -> Result<Option<String>> {
    config_difference(&run.dir, &run.config)
}

/// How the config stored in the run folder `run_dir` differs from `config` (the first
/// differing key), or `None` when they are the same: what a grid checks before it resumes
/// a run, and `iob learner --or-resume` before it continues one.
pub fn config_difference(run_dir: &Path, config: &RunConfig) -> Result<Option<String>> {
    let stored = RunConfig::load(run_dir.join("config.toml"))?;
    if &stored == config {
        return Ok(None);
    }
    let parse = |c: &RunConfig| toml::from_str::<toml::Table>(&c.to_toml()).unwrap_or_default();
    Ok(Some(
        first_difference(&parse(&stored), &parse(config), "")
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

/// Checkpoint source files that the runs about to start or resume need but that are missing.
pub(super) fn missing_sources(plans: &[(PlannedRun, RunState, Action)]) -> Vec<String> {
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

#[cfg(test)]
mod tests {
    use std::process::Command;

    use super::*;

    fn table(text: &str) -> toml::Table {
        toml::from_str(text).unwrap()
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
    fn a_stored_config_with_the_deprecated_ratio_key_is_not_a_changed_config() {
        let dir = tempfile::tempdir().unwrap();
        let suite = Suite::load(&write_suite(dir.path(), TWO_METHODS)).unwrap();
        let run = suite.runs(&GridFilter::default()).unwrap().remove(0);
        fs::create_dir_all(&run.dir).unwrap();
        // As resolved configs were written before `distributed.samples_per_insert` went:
        // the same ratio under both keys.
        let text = run.config.to_toml();
        assert!(!text.contains("samples_per_insert"), "{text}");
        let old = text.replacen(
            "[distributed]\n",
            "[distributed]\nsamples_per_insert = 1.0\n",
            1,
        );
        assert!(old.contains("samples_per_insert = 1.0") && old.contains("updates_per_step = 1.0"));
        fs::write(run.dir.join("config.toml"), &old).unwrap();
        assert_eq!(stored_config_difference(&run).unwrap(), None);
        // Two ratios that disagree cannot be read as this run's config.
        fs::write(
            run.dir.join("config.toml"),
            old.replace("samples_per_insert = 1.0", "samples_per_insert = 2.0"),
        )
        .unwrap();
        let err = format!("{:#}", stored_config_difference(&run).unwrap_err());
        assert!(err.contains("agent.updates_per_step"), "{err}");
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
}
