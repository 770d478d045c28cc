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

/// The Kubernetes version the manifests are checked against (the oldest still supported
/// upstream when they were written; Indexed Jobs' backoffLimitPerIndex is GA from 1.33).
const KUBERNETES: &str = "1.33.0";

fn k8s_dir() -> PathBuf {
    Path::new(ROOT).join("deploy/k8s")
}

fn kubernetes_validate(files: &[PathBuf]) -> std::process::Output {
    Command::new(venv_tool("kubernetes-validate"))
        .args(["--strict", "--no-warn", "-k", KUBERNETES])
        .args(files)
        .output()
        .unwrap()
}

/// The resources `kustomization.yaml` lists, and the files its generators read (a line
/// `  - NAME` under `resources:`, `files:` or `envs:`).
fn kustomization_entries() -> (Vec<String>, Vec<String>) {
    let text = std::fs::read_to_string(k8s_dir().join("kustomization.yaml")).unwrap();
    let (mut resources, mut generated) = (Vec::new(), Vec::new());
    let mut section = "";
    for line in text.lines() {
        let trimmed = line.trim();
        if let Some(key) = trimmed.strip_suffix(':') {
            section = key;
        } else if let Some(item) = trimmed.strip_prefix("- ") {
            match section {
                "resources" => resources.push(item.to_owned()),
                "files" | "envs" => generated.push(item.to_owned()),
                _ => {}
            }
        }
    }
    (resources, generated)
}

#[test]
fn the_kubernetes_manifests_validate_strictly() {
    let (resources, generated) = kustomization_entries();
    assert!(
        resources.len() >= 4 && generated.contains(&"run.toml".to_owned()),
        "{resources:?} {generated:?}"
    );
    let mut files = Vec::new();
    for name in resources.iter().chain(&generated) {
        let path = k8s_dir().join(name);
        assert!(
            path.is_file(),
            "kustomization.yaml names {name}, which is missing"
        );
        if name.ends_with(".yaml") {
            files.push(path);
        }
    }
    // Every manifest in the folder is listed (nothing left out of `kubectl apply -k`).
    for entry in std::fs::read_dir(k8s_dir()).unwrap() {
        let name = entry.unwrap().file_name().into_string().unwrap();
        if name.ends_with(".yaml") && name != "kustomization.yaml" {
            assert!(
                resources.contains(&name),
                "{name} is not in kustomization.yaml"
            );
        }
    }
    let out = kubernetes_validate(&files);
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "kubernetes-validate:\n{text}");
    for kind in ["service/iob-learner", "job/iob-learner", "job/iob-actors"] {
        assert!(text.contains(kind), "{kind} was not validated:\n{text}");
    }

    // What the pods rely on: gRPC probes on the learner's port, the GPU limit, the token
    // from the Secret, the requeue-safe learner command, the actors' index.
    let learner = std::fs::read_to_string(k8s_dir().join("learner.yaml")).unwrap();
    for needle in [
        "readinessProbe:",
        "livenessProbe:",
        "grpc:",
        "nvidia.com/gpu: 1",
        "--or-resume",
        "secretKeyRef:",
        "claimName: iob-runs",
    ] {
        assert!(learner.contains(needle), "learner.yaml lacks {needle}");
    }
    let actors = std::fs::read_to_string(k8s_dir().join("actors.yaml")).unwrap();
    for needle in [
        "completionMode: Indexed",
        "$(JOB_COMPLETION_INDEX)",
        "iob-learner:50051",
    ] {
        assert!(actors.contains(needle), "actors.yaml lacks {needle}");
    }
}

#[test]
fn kubernetes_validate_does_reject_an_unknown_field() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(k8s_dir().join("actors.yaml")).unwrap();
    let bad = dir.path().join("actors.yaml");
    std::fs::write(
        &bad,
        text.replace(
            "  completionMode: Indexed",
            "  completionMode: Indexed\n  parallelsim: 4",
        ),
    )
    .unwrap();
    assert!(!kubernetes_validate(&[bad]).status.success());
}

#[test]
fn the_run_config_the_manifests_mount_is_valid_and_matches_them() {
    let config = iob_config::RunConfig::load(k8s_dir().join("run.toml")).unwrap();
    let d = &config.distributed;
    assert_eq!(d.transport, iob_config::Transport::Grpc);
    assert_eq!(d.listen, "0.0.0.0:50051");
    assert!(
        d.token.is_empty(),
        "the token comes from the Secret, not the ConfigMap"
    );
    let actors = std::fs::read_to_string(k8s_dir().join("actors.yaml")).unwrap();
    assert!(
        actors.contains(&format!("completions: {} ", d.actors)),
        "actors.yaml's completions = distributed.actors = {}",
        d.actors
    );
    for source in &config.sources {
        if let iob_config::SourceConfig::Checkpoint { path } = source {
            assert!(
                Path::new(ROOT).join(path).is_file(),
                "{} (shipped in the image's sources/)",
                path.display()
            );
        }
    }
}
