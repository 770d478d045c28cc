//! A continual suite file (`configs/continual/*.toml`): its parsing and validation, and the
//! run config of each task of each (method, seed) chain.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use iob_config::{ContinualMethod, RunConfig, SourceConfig};
use serde::Deserialize;

use crate::experiment::{deep_merge, read_base_config};
use crate::run_end::LATEST;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SuiteFile {
    suite: SuiteSection,
    /// Keys over the base for every method and task.
    #[serde(default)]
    config: toml::Table,
    /// Keys over those for one method, by method name.
    #[serde(default)]
    method_config: BTreeMap<String, toml::Table>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SuiteSection {
    name: String,
    base: PathBuf,
    out_dir: PathBuf,
    tasks: Vec<String>,
    seeds: Vec<u64>,
    methods: Vec<ContinualMethod>,
    steps_per_task: u64,
    #[serde(default)]
    retrain_steps: u64,
    eval_episodes: usize,
    /// Also train the reference of forward transfer: single-task SAC on each task of the
    /// sequence, from scratch, with the same budget.
    #[serde(default)]
    reference: bool,
    /// Episodes per task of the evaluation of every task at each evaluation during
    /// training (the curve through the sequence); 0: only at the end of each task.
    #[serde(default)]
    curve_episodes: usize,
}

/// A parsed continual suite.
#[derive(Debug, Clone)]
pub struct ContinualSuite {
    pub path: PathBuf,
    pub name: String,
    pub base_path: PathBuf,
    /// The base config deep-merged with the suite's `[config]`.
    pub base: toml::Table,
    pub method_config: BTreeMap<String, toml::Table>,
    pub out_dir: PathBuf,
    /// The sequence, in order (a task may come back, as in Continual World's CW20).
    pub tasks: Vec<String>,
    pub seeds: Vec<u64>,
    pub methods: Vec<ContinualMethod>,
    /// Environment steps of each task.
    pub steps_per_task: u64,
    /// PackNet's retraining steps at the end of each task (within its budget).
    pub retrain_steps: u64,
    /// Episodes per task of the evaluation of every task at the end of each task.
    pub eval_episodes: usize,
    /// Whether the suite trains single-task SAC references
    /// (`<out_dir>/reference/<task>/sac/seed-<s>`, the layout `iob report` reads).
    pub reference: bool,
    /// Episodes per task of the all-task evaluations during training (0: none).
    pub curve_episodes: usize,
}

/// Keys the suite sets for every task itself.
const SET_BY_SUITE: &[(&str, &str)] = &[
    ("env", "task"),
    ("run", "seed"),
    ("run", "name"),
    ("run", "total_env_steps"),
];

impl ContinualSuite {
    /// Reads a suite file and its base config.
    pub fn load(path: &Path) -> Result<Self> {
        let text = fs::read_to_string(path)
            .with_context(|| format!("cannot read continual suite {}", path.display()))?;
        let file: SuiteFile = toml::from_str(&text)
            .with_context(|| format!("continual suite {} is not valid", path.display()))?;
        let SuiteFile {
            suite,
            config,
            method_config,
        } = file;
        let err = |key: &str, message: &str| {
            anyhow::anyhow!("continual suite {}: `{key}` {message}", path.display())
        };
        ensure!(
            !suite.name.is_empty(),
            err("suite.name", "must not be empty")
        );
        ensure!(
            !suite.tasks.is_empty(),
            err("suite.tasks", "must name at least one task")
        );
        ensure!(
            !suite.seeds.is_empty(),
            err("suite.seeds", "must list at least one seed")
        );
        ensure!(
            !suite.methods.is_empty(),
            err("suite.methods", "must list at least one method")
        );
        ensure!(
            suite.steps_per_task > 0,
            err("suite.steps_per_task", "must be positive")
        );
        ensure!(
            suite.retrain_steps < suite.steps_per_task,
            err("suite.retrain_steps", "must be below suite.steps_per_task")
        );
        ensure!(
            suite.eval_episodes > 0,
            err("suite.eval_episodes", "must be positive")
        );
        for (i, s) in suite.seeds.iter().enumerate() {
            ensure!(
                !suite.seeds[..i].contains(s),
                err("suite.seeds", &format!("lists {s} twice"))
            );
        }
        for (i, m) in suite.methods.iter().enumerate() {
            ensure!(
                !suite.methods[..i].contains(m),
                err("suite.methods", &format!("lists {} twice", m.name()))
            );
        }
        for name in method_config.keys() {
            ensure!(
                suite.methods.iter().any(|m| m.name() == name),
                err(
                    &format!("method_config.{name}"),
                    "is not one of suite.methods"
                )
            );
        }
        for (what, table) in std::iter::once(("config".to_owned(), &config)).chain(
            method_config
                .iter()
                .map(|(n, t)| (format!("method_config.{n}"), t)),
        ) {
            for (section, key) in SET_BY_SUITE {
                let set = table
                    .get(*section)
                    .and_then(|t| t.as_table())
                    .is_some_and(|t| t.contains_key(*key));
                ensure!(
                    !set,
                    err(
                        &format!("{what}.{section}.{key}"),
                        "is set by the suite for every task; remove it"
                    )
                );
            }
            ensure!(
                !table.contains_key("sources") && !table.contains_key("continual"),
                err(
                    &what,
                    "may not set `sources` or `continual`: the suite sets them for every task"
                )
            );
        }
        let (base_path, mut base) = read_base_config(path, &suite.base)?;
        deep_merge(&mut base, &config);
        Ok(Self {
            path: path.to_owned(),
            name: suite.name,
            base_path,
            base,
            method_config,
            out_dir: suite.out_dir,
            tasks: suite.tasks,
            seeds: suite.seeds,
            methods: suite.methods,
            steps_per_task: suite.steps_per_task,
            retrain_steps: suite.retrain_steps,
            eval_episodes: suite.eval_episodes,
            reference: suite.reference,
            curve_episodes: suite.curve_episodes,
        })
    }

    /// Keeps only the chains of these methods (by name, e.g. `packnet-iob`) and seeds; an
    /// empty list keeps all. A name or seed the suite does not have is an error that lists
    /// the suite's.
    pub fn retain(&mut self, methods: &[String], seeds: &[u64]) -> Result<()> {
        let names: Vec<&str> = self.methods.iter().map(|m| m.name()).collect();
        for m in methods {
            ensure!(
                names.contains(&m.as_str()),
                "method `{m}` is not in continual suite {} (it has: {})",
                self.path.display(),
                names.join(", ")
            );
        }
        for s in seeds {
            ensure!(
                self.seeds.contains(s),
                "seed {s} is not in continual suite {} (it has: {:?})",
                self.path.display(),
                self.seeds
            );
        }
        if !methods.is_empty() {
            self.methods
                .retain(|m| methods.iter().any(|a| a == m.name()));
        }
        if !seeds.is_empty() {
            self.seeds.retain(|s| seeds.contains(s));
        }
        Ok(())
    }

    /// The folder of one (method, seed) chain.
    pub fn chain_dir(&self, method: ContinualMethod, seed: u64) -> PathBuf {
        self.out_dir
            .join(method.name())
            .join(format!("seed-{seed}"))
    }

    /// The run folder of task `i` of a chain.
    pub fn task_dir(&self, method: ContinualMethod, seed: u64, i: usize) -> PathBuf {
        self.chain_dir(method, seed)
            .join(format!("{i:02}-{}", self.tasks[i]))
    }

    /// The tasks of the sequence, each once, in order of first appearance.
    pub fn distinct_tasks(&self) -> Vec<&String> {
        let mut out: Vec<&String> = Vec::new();
        for t in &self.tasks {
            if !out.contains(&t) {
                out.push(t);
            }
        }
        out
    }

    /// The folder of the single-task SAC reference on `task`.
    pub fn reference_dir(&self, task: &str, seed: u64) -> PathBuf {
        self.out_dir
            .join("reference")
            .join(task)
            .join("sac")
            .join(format!("seed-{seed}"))
    }

    /// The run config of the single-task SAC reference on `task`: the base (with the
    /// suite's `[config]`, no method's keys), the task's budget, no sources, no task id.
    pub fn resolve_reference(&self, task: &str, seed: u64) -> Result<RunConfig> {
        let mut table = self.base.clone();
        let name = format!("{}-reference-{task}-s{seed}", self.name);
        let steps = i64::try_from(self.steps_per_task).context("suite.steps_per_task")?;
        for (section, key, value) in [
            ("env", "task", toml::Value::from(task)),
            ("run", "seed", (seed as i64).into()),
            ("run", "name", name.into()),
            ("run", "total_env_steps", steps.into()),
            ("agent", "algorithm", "sac".into()),
        ] {
            let entry = table
                .entry(section)
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            let Some(t) = entry.as_table_mut() else {
                bail!("{}: `{section}` must be a table", self.path.display());
            };
            t.insert(key.to_owned(), value);
        }
        table.insert("sources".into(), toml::Value::Array(Vec::new()));
        let text = toml::to_string(&table).context("cannot write a resolved run config")?;
        let origin = PathBuf::from(format!(
            "{} (reference SAC, task {task}, seed {seed})",
            self.path.display()
        ));
        Ok(RunConfig::parse(&text, &origin)?)
    }

    /// The run config of task `i` of a chain: the base (with the suite's `[config]` and
    /// the method's keys), then the task, seed, name, budget, algorithm, sources and the
    /// `[continual]` section; parsed and validated.
    pub fn resolve(&self, method: ContinualMethod, seed: u64, i: usize) -> Result<RunConfig> {
        let mut table = self.base.clone();
        if let Some(over) = self.method_config.get(method.name()) {
            deep_merge(&mut table, over);
        }
        let set = |table: &mut toml::Table, section: &str, key: &str, value: toml::Value| {
            let entry = table
                .entry(section)
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            let Some(t) = entry.as_table_mut() else {
                bail!("{}: `{section}` must be a table", self.path.display());
            };
            t.insert(key.to_owned(), value);
            Ok(())
        };
        let task = &self.tasks[i];
        let name = format!("{}-{}-s{seed}-{i:02}-{task}", self.name, method.name());
        set(&mut table, "env", "task", task.as_str().into())?;
        set(&mut table, "run", "seed", (seed as i64).into())?;
        set(&mut table, "run", "name", name.into())?;
        let steps = i64::try_from(self.steps_per_task).context("suite.steps_per_task")?;
        set(&mut table, "run", "total_env_steps", steps.into())?;
        // Fine-tuning and PackNet are SAC; PackNet+IOB is SAC on its first task (no
        // earlier policies yet) and IOB (or what its method_config names) on the others.
        let guided = method == ContinualMethod::PacknetIob && i > 0;
        let configured = self
            .method_config
            .get(method.name())
            .and_then(|m| m.get("agent")?.get("algorithm")?.as_str())
            .map(str::to_owned);
        let algorithm = match (guided, configured) {
            (false, _) => "sac".to_owned(),
            (true, Some(a)) => a,
            (true, None) => "iob".to_owned(),
        };
        set(&mut table, "agent", "algorithm", algorithm.into())?;
        if method == ContinualMethod::PacknetIob && !guided {
            // PackNet+IOB's first task is SAC, without sources to choose among or a KL to
            // shape (SAC refuses these keys): its `guidance_hold`, `guidance_margin` and
            // `kl_form` hold from the second task on. For the SAC methods the keys stay,
            // and are refused.
            if let Some(agent) = table.get_mut("agent").and_then(|a| a.as_table_mut()) {
                for key in ["guidance_hold", "guidance_margin", "kl_form"] {
                    agent.remove(key);
                }
            }
        }
        let sources: Vec<toml::Value> = if guided {
            (0..i)
                .map(|k| {
                    let mut s = toml::Table::new();
                    s.insert("kind".into(), "checkpoint".into());
                    let path = self.task_dir(method, seed, k).join("actor.safetensors");
                    s.insert("path".into(), path.display().to_string().into());
                    toml::Value::Table(s)
                })
                .collect()
        } else {
            Vec::new()
        };
        table.insert("sources".into(), toml::Value::Array(sources));
        let mut continual = toml::Table::new();
        continual.insert("method".into(), method.name().into());
        continual.insert("task_index".into(), (i as i64).into());
        continual.insert("tasks".into(), (self.tasks.len() as i64).into());
        let retrain = if method.packs() {
            self.retrain_steps
        } else {
            0
        };
        continual.insert("retrain_steps".into(), (retrain as i64).into());
        if self.curve_episodes > 0 {
            let sequence: Vec<toml::Value> = self.tasks.iter().map(|t| t.as_str().into()).collect();
            continual.insert("sequence".into(), toml::Value::Array(sequence));
            continual.insert("curve_episodes".into(), (self.curve_episodes as i64).into());
        }
        if i > 0 {
            let inherit = self
                .task_dir(method, seed, i - 1)
                .join("checkpoints")
                .join(LATEST);
            continual.insert("inherit".into(), inherit.display().to_string().into());
        }
        table.insert("continual".into(), toml::Value::Table(continual));
        let text = toml::to_string(&table).context("cannot write a resolved run config")?;
        let origin = PathBuf::from(format!(
            "{} (method {}, seed {seed}, task {i} {task}, over base {})",
            self.path.display(),
            method.name(),
            self.base_path.display()
        ));
        Ok(RunConfig::parse(&text, &origin)?)
    }
}

/// The files a task run reads from its chain's earlier tasks (their exported policies as
/// sources, the previous task's checkpoint to start from) that are not there. Networks and
/// checkpoints are never committed, so a chain whose earlier tasks came with a clone holds
/// their CSVs only and cannot go on from them.
pub fn missing_inputs(config: &RunConfig) -> Vec<&Path> {
    let sources = config.sources.iter().filter_map(|s| match s {
        SourceConfig::Checkpoint { path } => Some(path.as_path()),
        _ => None,
    });
    let inherit = config.continual.as_ref().and_then(|c| c.inherit.as_deref());
    sources.chain(inherit).filter(|p| !p.is_file()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn suite(dir: &Path, extra: &str) -> Result<ContinualSuite> {
        fs::write(
            dir.join("base.toml"),
            "[run]\neval_every = 100\n[agent]\nactor_hidden = [8]\ncritic_hidden = [8]\n",
        )
        .unwrap();
        let path = dir.join("suite.toml");
        fs::write(
            &path,
            format!(
                "[suite]\nname = \"t\"\nbase = \"base.toml\"\nout_dir = \"{}\"\n\
                 tasks = [\"reach-v3\", \"push-v3\", \"hammer-v3\"]\nseeds = [1]\n\
                 methods = [\"finetune\", \"packnet\", \"packnet-iob\"]\nsteps_per_task = 1000\n\
                 retrain_steps = 100\neval_episodes = 2\n{extra}",
                dir.join("out").display()
            ),
        )
        .unwrap();
        ContinualSuite::load(&path)
    }

    #[test]
    fn each_task_continues_from_the_one_before_and_packnet_iob_reuses_the_earlier_ones() {
        let dir = tempfile::tempdir().unwrap();
        let s = suite(
            dir.path(),
            "[method_config.packnet-iob]\nagent = { epsilon = 0.3 }\n",
        )
        .unwrap();
        let first = s.resolve(ContinualMethod::Packnet, 1, 0).unwrap();
        let c = first.continual.as_ref().unwrap();
        assert_eq!((c.task_index, c.tasks, c.retrain_steps), (0, 3, 100));
        assert!(c.inherit.is_none());
        assert_eq!(first.run.total_env_steps, 1000);
        assert_eq!(first.agent.algorithm, iob_config::Algorithm::Sac);

        let third = s.resolve(ContinualMethod::PacknetIob, 1, 2).unwrap();
        let c = third.continual.as_ref().unwrap();
        assert_eq!(
            c.inherit.as_deref(),
            Some(
                s.task_dir(ContinualMethod::PacknetIob, 1, 1)
                    .join("checkpoints/latest.safetensors")
                    .as_path()
            )
        );
        assert_eq!(third.agent.algorithm, iob_config::Algorithm::Iob);
        assert_eq!(third.agent.epsilon, 0.3);
        assert_eq!(third.sources.len(), 2);
        assert_eq!(third.env.task, "hammer-v3");

        let fine = s.resolve(ContinualMethod::Finetune, 1, 1).unwrap();
        assert!(fine.sources.is_empty());
        assert_eq!(fine.continual.unwrap().retrain_steps, 0, "no pruning");
        // What a task run writes is what it reads back.
        assert_eq!(
            RunConfig::parse(&third.to_toml(), Path::new("x")).unwrap(),
            third
        );
    }

    #[test]
    fn every_shipped_continual_suite_resolves_and_validates() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/continual");
        let mut seen = 0;
        for entry in fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_none_or(|e| e != "toml") {
                continue;
            }
            let s = ContinualSuite::load(&path).unwrap_or_else(|e| panic!("{e:#}"));
            for &m in &s.methods {
                for &seed in &s.seeds {
                    for i in 0..s.tasks.len() {
                        s.resolve(m, seed, i)
                            .unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
                    }
                }
            }
            seen += 1;
        }
        assert!(seen >= 2, "cpu-mini.toml and paper.toml at least");
    }

    #[test]
    fn a_suite_may_not_set_what_it_sets_for_every_task() {
        let dir = tempfile::tempdir().unwrap();
        let err = suite(dir.path(), "[config.env]\ntask = \"push-v3\"\n").unwrap_err();
        assert!(format!("{err:#}").contains("config.env.task"), "{err:#}");
        let err = suite(dir.path(), "[method_config.nope]\n").unwrap_err();
        assert!(format!("{err:#}").contains("method_config.nope"), "{err:#}");
    }

    #[test]
    fn packnet_iob_holds_its_guidance_keys_and_kl_form_from_the_second_task() {
        let dir = tempfile::tempdir().unwrap();
        let keys = "guidance_hold = 10\nguidance_margin = 0.01\nkl_form = \"mean\"\n";
        let s = suite(
            dir.path(),
            &format!("[method_config.packnet-iob.agent]\n{keys}"),
        )
        .unwrap();
        let of = |c: &RunConfig| {
            (
                c.agent.algorithm,
                c.agent.guidance_hold,
                c.agent.guidance_margin,
                c.agent.kl_form,
            )
        };
        let first = s.resolve(ContinualMethod::PacknetIob, 1, 0).unwrap();
        assert_eq!(
            of(&first),
            (iob_config::Algorithm::Sac, 1, 0.0, iob_config::KlForm::Full)
        );
        let second = s.resolve(ContinualMethod::PacknetIob, 1, 1).unwrap();
        assert_eq!(
            of(&second),
            (
                iob_config::Algorithm::Iob,
                10,
                0.01,
                iob_config::KlForm::Mean
            )
        );
        // The suite-wide `[config]` still may not give these keys to the SAC methods.
        for key in keys.lines() {
            let s = suite(dir.path(), &format!("[config.agent]\n{key}\n")).unwrap();
            let err = s.resolve(ContinualMethod::Packnet, 1, 1).unwrap_err();
            let name = key.split(' ').next().unwrap();
            assert!(format!("{err:#}").contains(name), "{err:#}");
        }
    }

    #[test]
    fn a_task_whose_earlier_networks_are_gone_names_each_missing_file() {
        let dir = tempfile::tempdir().unwrap();
        let s = suite(dir.path(), "").unwrap();
        let first = s.resolve(ContinualMethod::PacknetIob, 1, 0).unwrap();
        assert!(
            missing_inputs(&first).is_empty(),
            "the first task reads nothing"
        );
        let third = s.resolve(ContinualMethod::PacknetIob, 1, 2).unwrap();
        let task = |k| s.task_dir(ContinualMethod::PacknetIob, 1, k);
        assert_eq!(
            missing_inputs(&third),
            vec![
                task(0).join("actor.safetensors"),
                task(1).join("actor.safetensors"),
                task(1).join("checkpoints/latest.safetensors"),
            ]
        );
        fs::create_dir_all(task(0)).unwrap();
        fs::create_dir_all(task(1).join("checkpoints")).unwrap();
        fs::write(task(0).join("actor.safetensors"), b"x").unwrap();
        fs::write(task(1).join("actor.safetensors"), b"x").unwrap();
        fs::write(task(1).join("checkpoints/latest.safetensors"), b"x").unwrap();
        assert!(missing_inputs(&third).is_empty());
    }
}
