//! What a scheduler does to a learner (deploy/slurm, deploy/k8s): it starts the same
//! command again after a preemption or a pod restart. `iob learner --out DIR --or-resume`
//! must then continue the run in DIR from its checkpoint, refuse a DIR that holds a run of
//! another config, and take the shared secret from `IOB_TOKEN` (a Kubernetes Secret, a
//! Slurm environment) without writing it into the run folder; actors take it the same way.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use serde_json::Value;

mod common;
use common::{Guard, assert_resumed_and_finished, config, iob, read_json, spawn, wait_for_file};

const TOKEN: &str = "s3cret-from-the-environment";

fn learner(cfg: &Path, run: &Path, listen: &str, log: &Path) -> Guard {
    spawn(
        iob()
            .env("IOB_TOKEN", TOKEN)
            .args(["learner", "--listen", listen, "--or-resume", "--config"])
            .arg(cfg)
            .arg("--out")
            .arg(run),
        log,
    )
}

fn status(addr: &str) -> Option<Value> {
    let out = iob()
        .env("IOB_TOKEN", TOKEN)
        .args(["status", "--addr", addr, "--json"])
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| serde_json::from_slice(&out.stdout).ok())
        .flatten()
}

fn wait_for_steps(addr: &str, at_least: u64, not_session: Option<&str>) -> Value {
    let start = Instant::now();
    loop {
        if let Some(s) = status(addr) {
            let new_session = not_session.is_none_or(|old| s["session_id"] != old);
            if new_session && s["env_steps"].as_u64().unwrap_or(0) >= at_least {
                return s;
            }
        }
        assert!(
            start.elapsed() < Duration::from_secs(90),
            "no status with {at_least} env steps from {addr}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

#[test]
fn the_same_learner_command_resumes_its_run_and_tokens_come_from_the_environment() {
    let dir = tempfile::tempdir().unwrap();
    let total = 1600;
    let cfg = dir.path().join("requeue.toml");
    std::fs::write(&cfg, config("requeue", "grpc", total, "")).unwrap();
    let run = dir.path().join("run");

    let mut first = learner(&cfg, &run, "127.0.0.1:0", &dir.path().join("l1.log"));
    let addr = wait_for_file(&run.join("learner.addr"), Duration::from_secs(60));
    let mut actor = spawn(
        iob()
            .env("IOB_TOKEN", TOKEN)
            .args(["actor", "--learner", &addr, "--config"])
            .arg(&cfg),
        &dir.path().join("actor.log"),
    );

    // An actor with another secret is turned away.
    let refused = iob()
        .env("IOB_TOKEN", "wrong")
        .args([
            "actor",
            "--give-up-after",
            "10",
            "--learner",
            &addr,
            "--config",
        ])
        .arg(&cfg)
        .output()
        .unwrap();
    assert!(
        !refused.status.success(),
        "a wrong IOB_TOKEN must be refused"
    );

    let before = wait_for_steps(&addr, 500, None);
    first.signal("-TERM");
    assert!(first.wait(Duration::from_secs(60)).success());
    let saved = read_json(&run.join("checkpoints/learner.json"))["env_steps"]
        .as_u64()
        .unwrap();
    assert!(saved < total, "stopped before the end: {saved}");

    // The token never reaches the run folder.
    for entry in walk(&run) {
        if let Ok(text) = std::fs::read_to_string(&entry) {
            assert!(!text.contains(TOKEN), "{} holds the token", entry.display());
        }
    }

    // A requeued job runs the same command: it resumes, the actor reconnects, the run ends.
    let mut second = learner(&cfg, &run, &addr, &dir.path().join("l2.log"));
    wait_for_steps(&addr, saved, before["session_id"].as_str());
    assert!(
        second.wait(Duration::from_secs(150)).success(),
        "{}",
        std::fs::read_to_string(dir.path().join("l2.log")).unwrap()
    );
    assert!(actor.wait(Duration::from_secs(30)).success());
    assert_resumed_and_finished(&read_json(&run.join("summary.json")), saved, total);

    // The same folder under another config is refused, naming both and the way out.
    let other = dir.path().join("other.toml");
    std::fs::write(&other, config("requeue", "grpc", total + 400, "")).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_iob"))
        .args([
            "learner",
            "--listen",
            "127.0.0.1:0",
            "--or-resume",
            "--config",
        ])
        .arg(&other)
        .arg("--out")
        .arg(&run)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("another configuration") && stderr.contains("--resume"),
        "{stderr}"
    );
}

fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            files.extend(walk(&path));
        } else {
            files.push(path);
        }
    }
    files
}
