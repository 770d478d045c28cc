//! A run folder: the resolved config, metrics, checkpoints, logs and a summary, so that a
//! run can be inspected, resumed or compared after the fact. Every metrics row goes to a
//! CSV and, as scalars, to the process's TensorBoard event file (`tensorboard/`).

use std::fs::{self, File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use anyhow::{Context, Result};
use iob_config::RunConfig;
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::tensorboard::EventWriter;

/// The one event file of this process, shared by its metrics logs.
type SharedEvents = Arc<Mutex<EventWriter>>;

/// The CSV column that orders rows: the step of resume, and TensorBoard's x axis.
const STEP_COLUMN: &str = "env_step";

/// Layout of one run folder.
#[derive(Debug, Clone)]
pub struct RunDir {
    root: PathBuf,
    /// Opened by the first metrics log (or rewind), so that a process writes one file.
    events: Arc<Mutex<Option<SharedEvents>>>,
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
        let dir = Self {
            root,
            events: Arc::default(),
        };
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
            events: Arc::default(),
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
    pub fn tensorboard(&self) -> PathBuf {
        self.root.join("tensorboard")
    }

    /// The metrics log `<name>.csv`, whose rows are also written to this process's
    /// TensorBoard event file as scalars `<name>/<column>` at step `env_step`.
    pub fn metrics_log(&self, name: &str) -> Result<CsvLog> {
        let mut log = CsvLog::open(self.metrics_path(name))?;
        log.mirror = Some((name.to_owned(), self.events(0)?));
        Ok(log)
    }

    /// Before a resume from the checkpoint at `env_step` (and before any
    /// [`Self::metrics_log`]): drops the CSV rows logged after it (the resumed process logs
    /// those steps again), and opens the event file with a session start just after it, so
    /// that TensorBoard drops those rows of the older files too. The metrics then read as
    /// if the run never stopped.
    pub fn rewind_metrics(&self, env_step: u64) -> Result<()> {
        anyhow::ensure!(
            self.events
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .is_none(),
            "metrics of {} rewound after they were opened",
            self.root.display()
        );
        let entries = fs::read_dir(&self.root)
            .with_context(|| format!("cannot list run folder {}", self.root.display()))?;
        for entry in entries {
            let path = entry?.path();
            if path.extension().is_some_and(|e| e == "csv") {
                truncate_csv_after(&path, env_step)?;
            }
        }
        self.events(env_step + 1)?;
        Ok(())
    }

    /// This process's event file, opened on first use with its session start at
    /// `session_start` (see [`EventWriter::create`]).
    fn events(&self, session_start: u64) -> Result<SharedEvents> {
        let mut slot = self.events.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(events) = &*slot {
            return Ok(events.clone());
        }
        let hostname = hostname();
        let writer = EventWriter::create(&self.tensorboard(), &hostname, session_start)?;
        tracing::debug!(path = %writer.path().display(), "TensorBoard event file");
        let events = Arc::new(Mutex::new(writer));
        *slot = Some(events.clone());
        Ok(events)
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

/// Keeps the header of the CSV at `path` and the rows whose `env_step` is at most
/// `env_step`, rewriting it atomically when that drops any. A torn last line (a process
/// killed mid-write) is dropped too; a CSV without an `env_step` column is left alone.
fn truncate_csv_after(path: &Path, env_step: u64) -> Result<()> {
    let text =
        fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    // Only lines ended by a newline were written whole.
    let whole = &text[..text.rfind('\n').map_or(0, |i| i + 1)];
    let mut lines = whole.lines();
    let Some(header) = lines.next() else {
        return Ok(());
    };
    let columns = header.split(',').count();
    let Some(step_at) = header.split(',').position(|c| c == STEP_COLUMN) else {
        return Ok(());
    };
    let keep = |line: &str| {
        let fields: Vec<&str> = line.split(',').collect();
        fields.len() == columns
            && fields[step_at]
                .parse::<f64>()
                .is_ok_and(|t| t <= env_step as f64)
    };
    let kept: Vec<&str> = lines.filter(|l| keep(l)).collect();
    let mut out = String::with_capacity(text.len());
    for line in std::iter::once(header).chain(kept) {
        out.push_str(line);
        out.push('\n');
    }
    if out != text {
        tracing::info!(path = %path.display(), env_step, "dropping metrics rows logged after the checkpoint");
        write_atomic(path, out.as_bytes())?;
    }
    Ok(())
}

/// Append-only CSV of one kind of record; the header comes from the first row's keys and
/// every later row must have the same keys. Flushed after each row so a crash loses nothing.
/// A run resumed by a build that logs more columns keeps its file's header: the new
/// columns go to TensorBoard only (with a warning), so the CSV stays one table.
pub struct CsvLog {
    path: PathBuf,
    out: BufWriter<File>,
    columns: Option<Vec<String>>,
    /// Whether the warning about columns left out of the file's header was given.
    warned_extra: bool,
    /// The CSV's name and the event file its rows are mirrored to ([`RunDir::metrics_log`]).
    mirror: Option<(String, SharedEvents)>,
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
            warned_extra: false,
            mirror: None,
        })
    }

    /// Appends one row of `(column, value)` pairs.
    pub fn write(&mut self, row: &[(&str, f64)]) -> Result<()> {
        let values: Vec<String> = match &self.columns {
            None => {
                let header: Vec<String> = row.iter().map(|(k, _)| (*k).to_owned()).collect();
                writeln!(self.out, "{}", header.join(","))?;
                self.columns = Some(header);
                row.iter().map(|(_, v)| format_value(*v)).collect()
            }
            Some(columns)
                if columns.len() == row.len()
                    && columns.iter().zip(row).all(|(c, (k, _))| c == k) =>
            {
                row.iter().map(|(_, v)| format_value(*v)).collect()
            }
            Some(columns) => {
                // The file's header, in its order; a column it has and the row lacks is an
                // error (the run's records would change meaning), extra ones are left out.
                let values = columns
                    .iter()
                    .map(|c| {
                        row.iter()
                            .find(|(k, _)| k == c)
                            .map(|(_, v)| format_value(*v))
                            .with_context(|| {
                                format!(
                                    "metrics row for {} has no column {c:?} of its header; \
                                     resume the run with the build that wrote it",
                                    self.path.display()
                                )
                            })
                    })
                    .collect::<Result<Vec<_>>>()?;
                if !self.warned_extra {
                    self.warned_extra = true;
                    let extra: Vec<&str> = row
                        .iter()
                        .map(|(k, _)| *k)
                        .filter(|k| !columns.iter().any(|c| c == k))
                        .collect();
                    tracing::warn!(
                        path = %self.path.display(),
                        columns = extra.join(","),
                        "the file's header predates these columns: they go to TensorBoard only"
                    );
                }
                values
            }
        };
        writeln!(self.out, "{}", values.join(","))?;
        self.out
            .flush()
            .with_context(|| format!("cannot write {}", self.path.display()))?;
        if let Some((name, events)) = &self.mirror {
            let step = row
                .iter()
                .find(|(k, _)| *k == STEP_COLUMN)
                .map(|(_, v)| *v as u64)
                .with_context(|| {
                    format!(
                        "metrics row for {} has no {STEP_COLUMN} column, TensorBoard's step",
                        self.path.display()
                    )
                })?;
            let scalars = row
                .iter()
                .filter(|(k, _)| *k != STEP_COLUMN)
                .map(|(k, v)| (format!("{name}/{k}"), *v));
            let mut events = events.lock().unwrap_or_else(|p| p.into_inner());
            events.write_scalars(step, scalars)?;
        }
        Ok(())
    }
}

fn format_value(v: f64) -> String {
    if v.fract() == 0.0 && v.abs() < 1e15 {
        format!("{}", v as i64)
    } else {
        format!("{v}")
    }
}

pub(crate) fn hostname() -> String {
    std::env::var("HOSTNAME")
        .ok()
        .or_else(|| {
            std::fs::read_to_string("/etc/hostname")
                .ok()
                .map(|h| h.trim().to_owned())
        })
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "localhost".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_log_appends_with_one_header_and_refuses_missing_columns() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.csv");
        {
            let mut log = CsvLog::open(path.clone()).unwrap();
            log.write(&[("step", 1.0), ("loss", 0.5)]).unwrap();
        }
        let mut log = CsvLog::open(path.clone()).unwrap();
        log.write(&[("step", 2.0), ("loss", 0.25)]).unwrap();
        let missing = log.write(&[("step", 3.0)]).unwrap_err();
        assert!(format!("{missing:#}").contains("\"loss\""), "{missing:#}");
        // A later build's extra column (resuming an older run) stays out of the header.
        log.write(&[("step", 4.0), ("new", 9.0), ("loss", 0.125)])
            .unwrap();
        assert_eq!(
            fs::read_to_string(&path).unwrap(),
            "step,loss\n1,0.5\n2,0.25\n4,0.125\n"
        );
    }

    #[test]
    fn rewinding_drops_rows_after_the_checkpoint_and_marks_a_restart() {
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::create(&RunConfig::default(), Some(&dir.path().join("r"))).unwrap();
        let write = |name: &str, text: &str| fs::write(run.root().join(name), text).unwrap();
        // A torn last line, as a process killed mid-write leaves it.
        write(
            "eval.csv",
            "env_step,success_rate\n100,0\n200,0.5\n300,1\n30",
        );
        write("other.csv", "a,b\n900,1\n");
        run.rewind_metrics(200).unwrap();
        let read = |name: &str| fs::read_to_string(run.root().join(name)).unwrap();
        assert_eq!(read("eval.csv"), "env_step,success_rate\n100,0\n200,0.5\n");
        assert_eq!(
            read("other.csv"),
            "a,b\n900,1\n",
            "no env_step column: untouched"
        );
        // The event file holds the version record and then the session start, at step 201.
        let files: Vec<_> = fs::read_dir(run.tensorboard()).unwrap().collect();
        assert_eq!(files.len(), 1);
        let bytes = fs::read(files[0].as_ref().unwrap().path()).unwrap();
        let first = 8
            + 4
            + usize::try_from(u64::from_le_bytes(bytes[..8].try_into().unwrap())).unwrap()
            + 4;
        // Event { wall_time: 1 (fixed64), step: 2 = 201, session_log: 7 { status: START } }
        let second = &bytes[first + 12..bytes.len() - 4];
        assert_eq!(second[0], 0x09, "wall_time first");
        assert_eq!(&second[9..], &[0x10, 0xc9, 0x01, 0x3a, 2, 0x08, 1]);
        // The file is open now: a second rewind would come too late to mark the restart.
        run.metrics_log("eval").unwrap();
        assert!(run.rewind_metrics(100).is_err());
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
