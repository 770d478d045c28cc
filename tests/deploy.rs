//! The deployment files are checked offline, strictly, with tools that are not iob's own:
//! deploy/Dockerfile by hadolint (the default rules; ignores are inline, with a reason);
//! deploy/k8s by kubernetes-validate against the Kubernetes schemas (unknown fields are
//! errors). Both tools come from deploy/requirements-test.txt, installed by `make setup`.

use std::path::{Path, PathBuf};
use std::process::Command;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// A tool installed in the setup venv's `bin/` (`make setup`).
fn venv_tool(name: &str) -> PathBuf {
    let tool = Path::new(env!("VIRTUAL_ENV")).join("bin").join(name);
    assert!(
        tool.is_file(),
        "{} is missing: run `make setup` (deploy/requirements-test.txt)",
        tool.display()
    );
    tool
}

#[test]
fn the_dockerfile_passes_hadolint() {
    let out = Command::new(venv_tool("hadolint"))
        .args(["--no-color", "--failure-threshold", "info"])
        .arg(Path::new(ROOT).join("deploy/Dockerfile"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "hadolint:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn hadolint_does_fail_a_bad_dockerfile() {
    // The check above is only worth something if hadolint rejects what it should.
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("Dockerfile");
    std::fs::write(&bad, "FROM debian\nRUN apt-get install curl\n").unwrap();
    let out = Command::new(venv_tool("hadolint"))
        .args(["--no-color", "--failure-threshold", "info"])
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("DL3006") || text.contains("DL3008"), "{text}");
}
