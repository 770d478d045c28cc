//! Helpers shared by the tests that run the real `iob` binary (tests/distributed.rs,
//! tests/health.rs): configs, processes killed on drop, the learner on a free port.

// Each test crate uses its own subset.
#![allow(dead_code)]

use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

pub const BATCH: u64 = 50;

pub fn iob() -> Command {
    Command::new(env!("CARGO_BIN_EXE_iob"))
}

/// A tiny IOB run on the point task; the learner listens on any free port.
pub fn config(name: &str, transport: &str, total: u64, extra: &str) -> String {
    format!(
        r#"
[run]
name = "{name}"
total_env_steps = {total}
eval_every = 500
eval_episodes = 3
checkpoint_every = 400
log_every = 200
threads = 1
[env]
task = "point-reach"
envs_per_actor = 2
[agent]
algorithm = "iob"
actor_hidden = [16, 16]
critic_hidden = [16, 16]
critics = 2
batch_size = 32
random_steps = 200
guidance_start = 300
replay_capacity = 20000
[[sources]]
kind = "scripted"
task = "point-reach"
sigma = 0.3
[distributed]
transport = "{transport}"
listen = "127.0.0.1:0"
batch_transitions = {BATCH}
weights_every = 25
rate_tolerance = 200
{extra}
"#
    )
}

/// Kills the process on drop, so a failed assertion leaves nothing running.
pub struct Guard(Option<Child>);

impl Guard {
    pub fn child(&mut self) -> &mut Child {
        self.0.as_mut().expect("process present")
    }

    /// Waits for the process to exit by itself, up to `limit`.
    pub fn wait(&mut self, limit: Duration) -> std::process::ExitStatus {
        let start = Instant::now();
        loop {
            if let Some(status) = self.child().try_wait().unwrap() {
                self.0 = None;
                return status;
            }
            assert!(
                start.elapsed() < limit,
                "process did not exit within {limit:?}"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    pub fn signal(&mut self, signal: &str) {
        let pid = self.child().id().to_string();
        assert!(
            Command::new("kill")
                .args([signal, &pid])
                .status()
                .unwrap()
                .success()
        );
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        if let Some(child) = self.0.as_mut() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

pub fn spawn(cmd: &mut Command, log: &Path) -> Guard {
    let out = std::fs::File::create(log).unwrap();
    let err = out.try_clone().unwrap();
    Guard(Some(
        cmd.stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .unwrap(),
    ))
}

/// `iob learner` on a free local port into `run`, and the address it serves on.
pub fn spawn_learner(cfg: &Path, run: &Path, log: &Path) -> (Guard, String) {
    let learner = spawn(
        iob()
            .args(["learner", "--listen", "127.0.0.1:0", "--config"])
            .arg(cfg)
            .arg("--out")
            .arg(run),
        log,
    );
    let addr = wait_for_file(&run.join("learner.addr"), Duration::from_secs(60));
    (learner, addr)
}

pub fn wait_for_file(path: &Path, limit: Duration) -> String {
    let start = Instant::now();
    loop {
        if let Ok(text) = std::fs::read_to_string(path) {
            return text.trim().to_owned();
        }
        assert!(
            start.elapsed() < limit,
            "{} did not appear within {limit:?}",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A finished process's exit code and both streams, for assertion messages.
pub fn output_text(o: &Output) -> String {
    format!(
        "exit {:?}\nstdout: {}\nstderr: {}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

pub fn read_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{} is not JSON: {e}", path.display()))
}

/// The `summary.json` of a run that was stopped at `saved` env steps, resumed from that
/// checkpoint, and then trained to its `total`.
pub fn assert_resumed_and_finished(summary: &serde_json::Value, saved: u64, total: u64) {
    assert_eq!(
        summary["resumed_from_step"].as_u64(),
        Some(saved),
        "{summary}"
    );
    assert!(summary["env_steps"].as_u64().unwrap() >= total, "{summary}");
    assert_eq!(summary["interrupted"], false, "{summary}");
}
