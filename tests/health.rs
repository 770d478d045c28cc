//! The learner's standard gRPC health service and server reflection through a client
//! that is not iob's: Python's grpcio (`tests/grpc_probe.py`, with grpcio-health-checking
//! and grpcio-reflection) against the real `iob learner`. Health answers without the
//! token, reflection only with it; after SIGTERM health turns NOT_SERVING (or the server
//! goes). Every wait is a bounded poll; processes are killed on failure.

use std::path::Path;
use std::process::{Command, Output};
use std::time::Duration;

mod common;
use common::{config, output_text as text, spawn_learner};

const PROBE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/grpc_probe.py");
const MODULES: &str =
    "import grpc, grpc_health.v1.health_pb2, grpc_reflection.v1alpha.reflection_pb2";

/// A Python with grpcio, grpcio-health-checking and grpcio-reflection: `IOB_GRPC_PYTHON`,
/// else the setup venv's (`IOB_PYTHON`), else `python3`, the first that imports them.
fn python() -> String {
    let candidates = [
        std::env::var("IOB_GRPC_PYTHON").ok(),
        std::env::var("IOB_PYTHON").ok(),
        option_env!("IOB_PYTHON").map(str::to_owned),
        Some("python3".to_owned()),
    ];
    candidates
        .into_iter()
        .flatten()
        .find(|py| {
            Command::new(py)
                .args(["-c", MODULES])
                .output()
                .is_ok_and(|o| o.status.success())
        })
        .expect(
            "no Python with grpcio's health checking and reflection: \
             `pip install grpcio grpcio-health-checking grpcio-reflection` \
             (or point IOB_GRPC_PYTHON at a Python that has them)",
        )
}

fn probe(python: &str, args: &[&str]) -> Output {
    Command::new(python)
        .arg(PROBE)
        .args(args)
        .output()
        .expect("python runs tests/grpc_probe.py")
}

#[test]
fn health_and_reflection_answer_grpcio_and_health_goes_down_on_sigterm() {
    let python = python();
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("run.toml");
    // Far more steps than the test lets it take: it serves until SIGTERM.
    let extra = r#"token = "s3cret""#;
    std::fs::write(&cfg, config("health", "grpc", 1_000_000, extra)).unwrap();
    let log = dir.path().join("learner.log");
    let (mut learner, addr) = spawn_learner(&cfg, &dir.path().join("run"), &log);
    let log_text = |log: &Path| std::fs::read_to_string(log).unwrap_or_default();

    // Ready: SERVING for the server ("") and for the learner service, asked with no token.
    for service in ["", "iob.v1.Learner"] {
        let out = probe(
            &python,
            &[
                "check",
                &addr,
                "--want",
                "SERVING",
                "--service",
                service,
                "--timeout",
                "60",
            ],
        );
        assert!(
            out.status.success(),
            "{service:?}: {}\n{}",
            text(&out),
            log_text(&log)
        );
    }
    // A name the server does not have is not SERVING (NOT_FOUND): the check can fail.
    let out = probe(
        &python,
        &[
            "check",
            &addr,
            "--want",
            "SERVING",
            "--service",
            "no.such.Service",
            "--timeout",
            "1",
        ],
    );
    assert!(!out.status.success(), "{}", text(&out));

    // Reflection lists the learner service, with the token only.
    let out = probe(&python, &["list", &addr, "--token", "s3cret"]);
    assert!(out.status.success(), "{}", text(&out));
    let names = String::from_utf8_lossy(&out.stdout);
    for want in ["iob.v1.Learner", "grpc.health.v1.Health"] {
        assert!(names.lines().any(|l| l == want), "{want} not in {names:?}");
    }
    let out = probe(&python, &["list", &addr]);
    assert!(
        !out.status.success(),
        "reflection without the token: {}",
        text(&out)
    );
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("UNAUTHENTICATED"),
        "{}",
        text(&out)
    );

    // SIGTERM: the learner stops (final checkpoint); health is NOT_SERVING or gone.
    learner.signal("-TERM");
    let out = probe(&python, &["down", &addr, "--timeout", "60"]);
    assert!(out.status.success(), "{}\n{}", text(&out), log_text(&log));
    let status = learner.wait(Duration::from_secs(60));
    assert!(status.success(), "{}", log_text(&log));
}
