//! A run folder: the resolved config, metrics, checkpoints, logs and a summary, so that a
//! run can be inspected, resumed or compared after the fact.

use std::fs::{self, File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use iob_config::RunConfig;
use serde::Serialize;
use serde::de::DeserializeOwned;

/// Layout of one run folder.
#[derive(Debug, Clone)]
pub struct RunDir {
    root: PathBuf,
}

impl RunDir {
    /// Creates `<out>/<name>-<unix seconds>` (or `explicit` when given) with its subfolders,
    /// and writes the resolved config into it.
    pub fn create(config: &RunConfig, explicit: Option<&Path>) -> Result<Self> {
        let root = match explicit {
            Some(dir) => dir.to_owned(),
            None => {
                let stamp = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map(|d| d.as_secs())
                    .unwrap_or(0);
                config
                    .run
                    .out_dir
                    .join(format!("{}-{stamp}", config.run.name))
            }
        };
        let dir = Self { root };
        for sub in [dir.root.clone(), dir.checkpoints(), dir.logs()] {
            fs::create_dir_all(&sub)
                .with_context(|| format!("cannot create run folder {}", sub.display()))?;
        }
        write_atomic(&dir.root.join("config.toml"), config.to_toml().as_bytes())?;
        Ok(dir)
    }

    /// Opens an existing run folder (for resume).
    pub fn open(root: &Path) -> Result<Self> {
        anyhow::ensure!(
            root.join("config.toml").is_file(),
            "{} is not a run folder (no config.toml)",
            root.display()
        );
        Ok(Self {
            root: root.to_owned(),
        })
    }

    pub fn root(&self) -> &Path {
        &self.root
    }
    pub fn checkpoints(&self) -> PathBuf {
        self.root.join("checkpoints")
    }
    pub fn logs(&self) -> PathBuf {
        self.root.join("logs")
    }
    pub fn metrics_path(&self, name: &str) -> PathBuf {
        self.root.join(format!("{name}.csv"))
    }

    /// Writes `summary.json` atomically.
    pub fn write_summary(&self, summary: &impl Serialize) -> Result<()> {
        let text =
            serde_json::to_vec_pretty(summary).context("cannot serialise the run summary")?;
        write_atomic(&self.root.join("summary.json"), &text)
    }
}

/// Writes a file via a temporary sibling and a rename, so a crash never leaves half a file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    {
        let mut f =
            File::create(&tmp).with_context(|| format!("cannot write {}", tmp.display()))?;
        f.write_all(bytes)
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        f.sync_all().ok();
    }
    fs::rename(&tmp, path).with_context(|| format!("cannot move {} into place", path.display()))
}

/// Where a checkpoint's agent file is written before it replaces the current one.
const NEXT_AGENT: &str = "next.safetensors";

/// `trainer.json` -> `trainer.next.json`: where counters wait to be moved into place.
fn next_name(state_file: &str) -> String {
    match state_file.strip_suffix(".json") {
        Some(stem) => format!("{stem}.next.json"),
        None => format!("{state_file}.next"),
    }
}

/// Writes a checkpoint, which is two files in `dir`: the agent's (`agent_file`, written by
/// `save_agent` to the path it is given) and a role's counters (`state_file`, JSON). Both
/// are written beside the current pair and then moved into place, so a crash at any point
/// leaves a pair [`read_checkpoint_state`] can use: the old one, or the new agent file with
/// its counters still waiting in `<state>.next.json`. Returns the agent file's path.
pub fn write_checkpoint(
    dir: &Path,
    agent_file: &str,
    state_file: &str,
    save_agent: impl FnOnce(&Path) -> Result<()>,
    state: &impl Serialize,
) -> Result<PathBuf> {
    let (next_agent, next_state) = (dir.join(NEXT_AGENT), dir.join(next_name(state_file)));
    save_agent(&next_agent)
        .with_context(|| format!("cannot write checkpoint {}", next_agent.display()))?;
    write_atomic(&next_state, &serde_json::to_vec_pretty(state)?)?;
    let agent_path = dir.join(agent_file);
    for (from, to) in [
        (&next_agent, &agent_path),
        (&next_state, &dir.join(state_file)),
    ] {
        fs::rename(from, to)
            .with_context(|| format!("cannot move {} to {}", from.display(), to.display()))?;
    }
    Ok(agent_path)
}

/// The counters in `dir` that belong to the agent checkpoint just loaded (`belongs` says
/// whether they do, and why not): those in `state_file`, or, if the process died between
/// moving a new checkpoint's two files into place (see [`write_checkpoint`]), those it had
/// yet to move.
pub fn read_checkpoint_state<T: DeserializeOwned>(
    dir: &Path,
    state_file: &str,
    belongs: impl Fn(&T) -> Result<()>,
) -> Result<T> {
    let read = |name: &str| -> Result<T> {
        let path = dir.join(name);
        let text = fs::read_to_string(&path)
            .with_context(|| format!("the checkpoint has no {} beside it", path.display()))?;
        let state: T = serde_json::from_str(&text)
            .with_context(|| format!("{} is corrupt", path.display()))?;
        belongs(&state)
            .with_context(|| format!("{} does not belong to the checkpoint", path.display()))?;
        Ok(state)
    };
    let next = next_name(state_file);
    read(state_file).or_else(|e| {
        read(&next).map_err(|_| e).inspect(|_| {
            tracing::warn!("the last checkpoint was cut short; using its counters from {next}")
        })
    })
}

/// Append-only CSV of one kind of record; the header comes from the first row's keys and
/// every later row must have the same keys. Flushed after each row so a crash loses nothing.
pub struct CsvLog {
    path: PathBuf,
    out: BufWriter<File>,
    columns: Option<Vec<String>>,
}

impl CsvLog {
    pub fn open(path: PathBuf) -> Result<Self> {
        let existing_header = fs::read_to_string(&path).ok().and_then(|t| {
            t.lines()
                .next()
                .map(|h| h.split(',').map(str::to_owned).collect::<Vec<_>>())
        });
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .with_context(|| format!("cannot open metrics file {}", path.display()))?;
        Ok(Self {
            path,
            out: BufWriter::new(file),
            columns: existing_header,
        })
    }

    /// Appends one row of `(column, value)` pairs.
    pub fn write(&mut self, row: &[(&str, f64)]) -> Result<()> {
        match &self.columns {
            None => {
                let header: Vec<String> = row.iter().map(|(k, _)| (*k).to_owned()).collect();
                writeln!(self.out, "{}", header.join(","))?;
                self.columns = Some(header);
            }
            Some(columns) => {
                let same =
                    columns.len() == row.len() && columns.iter().zip(row).all(|(c, (k, _))| c == k);
                anyhow::ensure!(
                    same,
                    "metrics row for {} has columns that differ from its header",
                    self.path.display()
                );
            }
        }
        let values: Vec<String> = row.iter().map(|(_, v)| format_value(*v)).collect();
        writeln!(self.out, "{}", values.join(","))?;
        self.out
            .flush()
            .with_context(|| format!("cannot write {}", self.path.display()))
    }
}

fn format_value(v: f64) -> String {
    if v.fract() == 0.0 && v.abs() < 1e15 {
        format!("{}", v as i64)
    } else {
        format!("{v}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_log_appends_with_one_header_and_refuses_other_columns() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.csv");
        {
            let mut log = CsvLog::open(path.clone()).unwrap();
            log.write(&[("step", 1.0), ("loss", 0.5)]).unwrap();
        }
        let mut log = CsvLog::open(path.clone()).unwrap();
        log.write(&[("step", 2.0), ("loss", 0.25)]).unwrap();
        assert!(log.write(&[("step", 3.0)]).is_err());
        assert_eq!(
            fs::read_to_string(&path).unwrap(),
            "step,loss\n1,0.5\n2,0.25\n"
        );
    }

    #[test]
    fn run_dir_holds_the_resolved_config() {
        let dir = tempfile::tempdir().unwrap();
        let config = RunConfig::default();
        let run = RunDir::create(&config, Some(&dir.path().join("r"))).unwrap();
        let text = fs::read_to_string(run.root().join("config.toml")).unwrap();
        assert!(text.contains("[agent]"));
        assert!(run.checkpoints().is_dir());
        RunDir::open(run.root()).unwrap();
    }
}
