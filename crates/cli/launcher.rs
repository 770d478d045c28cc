//! `iob` launcher: checks that the shared libraries the real program links (libtorch and
//! libmujoco) are present, then `exec`s `iob-core` beside it. Without this, a missing
//! library would stop the program in the dynamic loader, before any of our code runs, with
//! a message that does not say how to fix it.
//!
//! Two layouts are known. In a build tree the libraries are those `make setup` installed
//! (their folders recorded at build time). In a relocatable install written by `make dist`
//! (`bin/`, `lib/`, `share/metaworld/` side by side) they are in `lib/` beside `bin/`, or in
//! the folder `IOB_LIB_DIR` names, and the Meta-World assets in `share/metaworld` unless
//! `IOB_METAWORLD_DIR` is set.

use std::ffi::OsString;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

/// What to look for: a description, the build-time folder, and a file that must be in it.
const REQUIRED: &[(&str, Option<&str>, &str)] = &[
    (
        "libtorch (torch==2.13.0)",
        option_env!("IOB_TORCH_LIB"),
        "libtorch_cpu.so",
    ),
    (
        "libmujoco 3.17.0 (mujoco==3.17.0)",
        option_env!("MUJOCO_DYNAMIC_LINK_DIR"),
        "libmujoco.so.3.17.0",
    ),
];

fn main() -> ExitCode {
    match prepare() {
        Ok(core) => {
            let err = Command::new(&core).args(std::env::args_os().skip(1)).exec();
            eprintln!("error: cannot start {}: {err}", core.display());
        }
        Err(message) => eprintln!("error: {message}"),
    }
    ExitCode::FAILURE
}

/// Checks the libraries of whichever layout this executable is in, sets the variables the
/// install layout needs, and returns the path of `iob-core`.
fn prepare() -> Result<PathBuf, String> {
    let me =
        std::env::current_exe().map_err(|e| format!("cannot locate the iob executable: {e}"))?;
    let core = me.with_file_name("iob-core");
    if !core.is_file() {
        return Err(format!(
            "{} is missing; build it with: make build",
            core.display()
        ));
    }
    let prefix = me.parent().and_then(Path::parent).map(Path::to_path_buf);
    let install_lib = prefix.as_ref().map(|p| p.join("lib"));
    let lib_override = std::env::var_os("IOB_LIB_DIR").map(PathBuf::from);

    if let Some(lib) = lib_override
        .clone()
        .or_else(|| install_lib.filter(|l| l.join(REQUIRED[0].2).exists()))
    {
        // Installed layout (or a library folder named by IOB_LIB_DIR).
        for (piece, _, file) in REQUIRED {
            let path = lib.join(file);
            if !path.exists() {
                let named = if lib_override.is_some() {
                    "IOB_LIB_DIR names"
                } else {
                    "this install has"
                };
                return Err(format!(
                    "{piece} is missing: {} does not exist ({named} {}).\n\
                     Rewrite the install with: make dist",
                    path.display(),
                    lib.display()
                ));
            }
        }
        if lib_override.is_some() {
            prepend_env("LD_LIBRARY_PATH", &lib);
        }
        let assets = prefix.map(|p| p.join("share").join("metaworld"));
        if std::env::var_os("IOB_METAWORLD_DIR").is_none()
            && let Some(assets) = assets.filter(|a| a.join("assets").is_dir())
        {
            // SAFETY: single-threaded, before exec; nothing else reads the environment.
            unsafe { std::env::set_var("IOB_METAWORLD_DIR", assets) };
        }
        return Ok(core);
    }

    // Build tree: the libraries `make setup` installed.
    for (piece, dir, file) in REQUIRED {
        let Some(dir) = dir else { continue };
        let path = Path::new(dir).join(file);
        if !path.exists() {
            return Err(format!(
                "{piece} is missing: {} does not exist.\nInstall it with: make setup \
                 (or, for an install written by `make dist`, set IOB_LIB_DIR to its lib/)",
                path.display()
            ));
        }
    }
    Ok(core)
}

/// `NAME=dir:$NAME`.
fn prepend_env(name: &str, dir: &Path) {
    let mut value = OsString::from(dir);
    if let Some(old) = std::env::var_os(name).filter(|v| !v.is_empty()) {
        value.push(":");
        value.push(old);
    }
    // SAFETY: single-threaded, before exec; nothing else reads the environment.
    unsafe { std::env::set_var(name, value) };
}
