//! A suite file: its parsing and validation, and the run config of each of its cells.

use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use iob_config::RunConfig;
use serde::Deserialize;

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
    /// Run-config keys set over the base for every method (before the methods' own), so
    /// that a suite can change the base, a budget say, without a copy of it.
    #[serde(default)]
    config: toml::Table,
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
    /// The base config with the suite's `[suite.config]` merged over it.
    pub base: toml::Table,
    pub out_dir: PathBuf,
    pub targets: Vec<String>,
    pub seeds: Vec<u64>,
    pub methods: Vec<Method>,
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
        let grid_key_set = |config: &toml::Table| {
            GRID_KEYS.iter().find(|(table, key)| {
                config
                    .get(*table)
                    .and_then(|t| t.as_table())
                    .is_some_and(|t| t.contains_key(*key))
            })
        };
        if let Some((table, key)) = grid_key_set(&suite.config) {
            return Err(err(
                &format!("suite.config.{table}.{key}"),
                "is set by the grid for every run (targets, seeds and run names); remove it".into(),
            ));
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
            if let Some((table, key)) = grid_key_set(&method.config) {
                return Err(err(
                    &format!("methods[{i}].config.{table}.{key}"),
                    "is set by the grid for every run (targets, seeds and run names); remove it"
                        .into(),
                ));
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
        let (base_path, mut base) = read_base_config(path, &suite.base)?;
        deep_merge(&mut base, &suite.config);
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

    /// The run config of one cell: base (with the suite's keys), deep-merged with the
    /// method's keys, then the target, seed and run name; parsed and validated.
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
}

/// `<suite>-<target>-<method>-s<seed>`, the `run.name` of one cell.
pub fn run_name(suite: &str, target: &str, method: &str, seed: u64) -> String {
    format!("{suite}-{target}-{method}-s{seed}")
}

/// The base run config a suite file names (`suite.base`, relative to the suite's folder):
/// its path and its TOML table, for the methods' overrides to merge into.
pub fn read_base_config(suite_path: &Path, base: &Path) -> Result<(PathBuf, toml::Table)> {
    let base_path = suite_path.parent().unwrap_or(Path::new("")).join(base);
    let base_text = fs::read_to_string(&base_path).with_context(|| {
        format!(
            "cannot read base config {} (`suite.base` in {})",
            base_path.display(),
            suite_path.display()
        )
    })?;
    let table = toml::from_str(&base_text)
        .with_context(|| format!("base config {} is not valid TOML", base_path.display()))?;
    Ok((base_path, table))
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

    fn suite_in(dir: &Path, suite_section_extra: &str) -> Result<Suite> {
        fs::write(
            dir.join("base.toml"),
            "[run]\ntotal_env_steps = 25_000\neval_every = 1_000\n[agent]\nalgorithm = \"sac\"\n",
        )
        .unwrap();
        let path = dir.join("suite.toml");
        fs::write(
            &path,
            format!(
                "[suite]\nname = \"s\"\nbase = \"base.toml\"\nout_dir = \"out\"\n\
                 targets = [\"point-reach\"]\nseeds = [1]\n{suite_section_extra}\n\
                 [[methods]]\nname = \"sac\"\n[methods.config]\nagent = {{ algorithm = \"sac\" }}\n\
                 sources = []\n"
            ),
        )
        .unwrap();
        Suite::load(&path)
    }

    #[test]
    fn suite_config_sets_keys_over_the_base_for_every_method() {
        let dir = tempfile::tempdir().unwrap();
        let plain = suite_in(dir.path(), "").unwrap();
        let method = plain.methods[0].clone();
        let run = plain.resolve(&method, "point-reach", 1).unwrap();
        assert_eq!(run.run.total_env_steps, 25_000);
        let longer =
            suite_in(dir.path(), "[suite.config.run]\ntotal_env_steps = 50_000\n").unwrap();
        let run = longer.resolve(&method, "point-reach", 1).unwrap();
        assert_eq!(run.run.total_env_steps, 50_000);
        assert_eq!(run.run.eval_every, 1_000, "the rest of the base stays");
        let err = suite_in(dir.path(), "[suite.config.run]\nseed = 3\n").unwrap_err();
        assert!(
            format!("{err:#}").contains("`suite.config.run.seed`"),
            "{err:#}"
        );
    }
}
