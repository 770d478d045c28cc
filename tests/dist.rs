//! `make dist`'s relocatable install: `deploy/dist.sh` writes it from the built binaries,
//! the folder is moved elsewhere, and with the setup venv hidden (a tmpfs mounted over it
//! in a private mount namespace) and an empty environment, `bin/iob` still steps Meta-World
//! and runs a libtorch actor from another working folder. The build tree's launcher, in the
//! same namespace, must fail to find libtorch: that shows the venv was really out of reach.
//! Needs `unshare -m` (root or user namespaces); it fails, not skips, where that is refused.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod common;
use common::output_text as text;

/// Runs `script` with `sh` in a new mount namespace where `hidden` is an empty tmpfs;
/// `args` are the script's `$1`, `$2`, ...
fn with_hidden(hidden: &Path, script: &str, args: &[&Path]) -> Output {
    let full = format!("mount -t tmpfs none \"$0\" || exit 97\n{script}");
    Command::new("unshare")
        .args(["--mount", "--", "sh", "-c", &full])
        .arg(hidden)
        .args(args)
        .output()
        .expect("unshare runs (util-linux)")
}

#[test]
fn dist_runs_from_another_folder_without_the_setup_venv() {
    // The setup venv (`make setup` sets it for cargo in .cargo/config.toml).
    let venv = PathBuf::from(env!("VIRTUAL_ENV"));
    let bin_dir = Path::new(env!("CARGO_BIN_EXE_iob")).parent().unwrap();
    let work = Path::new(env!("CARGO_TARGET_TMPDIR")).join("dist-test");
    let _ = std::fs::remove_dir_all(&work);
    std::fs::create_dir_all(&work).unwrap();

    let out = Command::new("bash")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/deploy/dist.sh"))
        .arg("--out")
        .arg(work.join("out"))
        .arg("--bin-dir")
        .arg(bin_dir)
        .arg("--link")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "deploy/dist.sh failed: {}",
        text(&out)
    );
    let written: Vec<_> = std::fs::read_dir(work.join("out"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(written.len(), 1, "one install folder: {written:?}");
    let name = written[0].file_name().unwrap().to_str().unwrap().to_owned();
    assert!(
        name.starts_with("iob-") && name.ends_with("-linux-x86_64"),
        "{name}"
    );

    // Moved: nothing may depend on where it was written.
    let dist = work.join("moved").join(&name);
    std::fs::create_dir_all(dist.parent().unwrap()).unwrap();
    std::fs::rename(&written[0], &dist).unwrap();
    let elsewhere = work.join("elsewhere");
    std::fs::create_dir_all(&elsewhere).unwrap();

    // No absolute run path is left in the binaries.
    for exe in ["iob", "iob-core"] {
        let out = Command::new("readelf")
            .args(["-d"])
            .arg(dist.join("bin").join(exe))
            .output()
            .expect("readelf runs (binutils)");
        let dynamic = String::from_utf8_lossy(&out.stdout);
        let paths: Vec<&str> = dynamic
            .lines()
            .filter(|l| l.contains("(RPATH)") || l.contains("(RUNPATH)"))
            .collect();
        assert_eq!(paths.len(), 1, "{exe}: one run path entry: {dynamic}");
        assert!(paths[0].contains("[$ORIGIN/../lib]"), "{exe}: {}", paths[0]);
    }

    let script = r#"
cd "$2" || exit 98
env -i PATH=/usr/bin:/bin HOME="$HOME" "$1/bin/iob" env bench --task reach-v3 --steps 300 --json || exit 11
cd "$1" || exit 98
env -i PATH=/usr/bin:/bin HOME="$HOME" bin/iob sources eval --source sources/reach-v3.safetensors --task reach-v3 --episodes 1 --json || exit 12
echo "--- ldd"
ldd "$1/bin/iob-core"
echo "--- build tree"
env -i PATH=/usr/bin:/bin HOME="$HOME" "$3" env bench --task reach-v3 --steps 10 && exit 13
exit 0
"#;
    let out = with_hidden(
        &venv,
        script,
        &[&dist, &elsewhere, Path::new(env!("CARGO_BIN_EXE_iob"))],
    );
    let all = text(&out);
    assert_eq!(
        out.status.code(),
        Some(0),
        "exit 97: the tmpfs could not be mounted (no mount namespace here); 11: env bench \
         failed; 12: sources eval failed; 13: the build tree ran without the venv, so it \
         was not hidden: {all}"
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let mut lines = stdout.lines();
    let bench: serde_json::Value = serde_json::from_str(lines.next().unwrap()).unwrap();
    assert_eq!(bench["task"], "reach-v3", "{all}");
    assert_eq!(bench["steps"], 300, "{all}");
    assert!(bench["steps_per_sec"].as_f64().unwrap() > 0.0, "{all}");
    let eval: serde_json::Value = serde_json::from_str(lines.next().unwrap()).unwrap();
    assert_eq!(eval["episodes"], 1, "{all}");
    assert!(eval["mean_return"].as_f64().unwrap().is_finite(), "{all}");

    // libtorch and libmujoco came from the install's lib/, nothing was missing.
    let ldd = stdout.split("--- ldd").nth(1).unwrap();
    assert!(!ldd.contains("not found"), "{ldd}");
    for lib in ["libtorch_cpu.so", "libc10.so", "libmujoco.so.3.17.0"] {
        let line = ldd.lines().find(|l| l.contains(lib)).unwrap_or_else(|| {
            panic!("{lib} not in ldd's output: {ldd}");
        });
        assert!(
            line.contains(&format!("{}/bin/../lib/{lib}", dist.display())),
            "{line}"
        );
    }
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("libtorch (torch==2.13.0) is missing") && stderr.contains("make setup"),
        "the build tree's launcher names what is missing and how to fix it: {all}"
    );
    let _ = std::fs::remove_dir_all(&work);
}
