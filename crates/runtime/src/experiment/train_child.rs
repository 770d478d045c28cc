//! The `train` child of a grid cell or a continual task: how its folder is prepared, how it
//! is started, and what is done with a folder whose child died before its first checkpoint.
//! Grids and continual suites share it so that their run folders look the same.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result};
use iob_config::RunConfig;

use super::plan::RUNNING_FILE;
use crate::run_dir::write_atomic;

/// `<run_dir>/logs/train.log`: the child's stdout and stderr.
pub(crate) fn train_log(dir: &Path) -> PathBuf {
    dir.join("logs").join("train.log")
}

/// The `exe train` command for run folder `dir`: resumed from its latest checkpoint when
/// `fresh` is `None`; else a first start, for which the folder is created and `fresh` is
/// written as its `config.toml` (the child reads it, and `RunDir::create` writes the same
/// text back).
pub(crate) fn train_command(exe: &Path, dir: &Path, fresh: Option<&RunConfig>) -> Result<Command> {
    let mut command = Command::new(exe);
    command.arg("train");
    fs::create_dir_all(dir.join("logs"))
        .with_context(|| format!("cannot create run folder {}", dir.display()))?;
    match fresh {
        None => {
            command.arg("--resume").arg(dir);
        }
        Some(config) => {
            let config_path = dir.join("config.toml");
            write_atomic(&config_path, config.to_toml().as_bytes())?;
            command
                .arg("--config")
                .arg(&config_path)
                .arg("--out")
                .arg(dir);
        }
    }
    command.arg("--no-progress");
    Ok(command)
}

/// Starts `command` (from [`train_command`]) with its output in [`train_log`], and writes
/// its pid to `<dir>/running.pid`, which the status commands read to say the run is
/// training now.
pub(crate) fn spawn_train(mut command: Command, dir: &Path) -> Result<Child> {
    let (out, err) = crate::launch::log_file(&train_log(dir))?;
    let child = command
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .spawn()
        .with_context(|| format!("cannot start {}", command.get_program().to_string_lossy()))?;
    write_atomic(&dir.join(RUNNING_FILE), child.id().to_string().as_bytes())?;
    Ok(child)
}

/// Moves a run folder whose child died before its first checkpoint aside
/// (`seed-1.failed-<unix time>`), so that the next start begins afresh and the crash's
/// logs are kept.
pub(crate) fn set_aside(dir: &Path) -> Result<()> {
    let stamp = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let mut aside = dir.as_os_str().to_owned();
    aside.push(format!(".failed-{stamp}"));
    fs::rename(dir, &aside)
        .with_context(|| format!("cannot move the crashed run {} aside", dir.display()))?;
    eprintln!(
        "{} died before its first checkpoint; moved it to {} and starting afresh",
        dir.display(),
        PathBuf::from(&aside).display()
    );
    Ok(())
}
