//! `iob` launcher: checks that the shared libraries the real program links (libtorch and
//! libmujoco, installed by `make setup`) are present, then `exec`s `iob-core` beside it.
//! Without this, a missing library would stop the program in the dynamic loader, before any
//! of our code runs, with a message that does not say how to fix it.

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

/// Library folders and files the build linked against (from `.cargo/config.toml`).
const REQUIRED: &[(&str, Option<&str>, &str)] = &[
    (
        "libtorch (torch==2.13.0)",
        option_env!("IOB_TORCH_LIB"),
        "libtorch_cpu.so",
    ),
    (
        "libmujoco 3.17.0 (mujoco==3.17.0)",
        option_env!("MUJOCO_DYNAMIC_LINK_DIR"),
        "libmujoco.so",
    ),
];

fn main() -> ExitCode {
    for (piece, dir, file) in REQUIRED {
        let Some(dir) = dir else { continue };
        let path = Path::new(dir).join(file);
        if !path.exists() {
            eprintln!(
                "error: {piece} is missing: {} does not exist.\nInstall it with: make setup",
                path.display()
            );
            return ExitCode::FAILURE;
        }
    }
    let core = match core_path() {
        Ok(path) => path,
        Err(message) => {
            eprintln!("error: {message}");
            return ExitCode::FAILURE;
        }
    };
    let err = Command::new(&core).args(std::env::args_os().skip(1)).exec();
    eprintln!("error: cannot start {}: {err}", core.display());
    ExitCode::FAILURE
}

fn core_path() -> Result<PathBuf, String> {
    let me =
        std::env::current_exe().map_err(|e| format!("cannot locate the iob executable: {e}"))?;
    let core = me.with_file_name("iob-core");
    if core.is_file() {
        Ok(core)
    } else {
        Err(format!(
            "{} is missing; build it with: make build",
            core.display()
        ))
    }
}
