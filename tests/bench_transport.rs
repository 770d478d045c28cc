//! `iob bench transport` at a tiny scale: the JSON carries the raw and pipeline figures,
//! the learner ingested without updating, and every process stopped cleanly. No timing
//! is asserted (the figures depend on the machine and its load).

use std::process::Command;

use serde_json::Value;

fn positive(v: &Value, path: &str) -> f64 {
    let x = path
        .split('.')
        .fold(v, |v, k| &v[k])
        .as_f64()
        .unwrap_or_else(|| panic!("{path} missing in {v}"));
    assert!(x > 0.0, "{path} = {x} in {v}");
    x
}

#[test]
fn bench_transport_reports_raw_and_pipeline_figures() {
    let dir = tempfile::tempdir().unwrap();
    let work = dir.path().join("work");
    let out = Command::new(env!("CARGO_BIN_EXE_iob"))
        .args([
            "bench",
            "transport",
            "--json",
            "--actors",
            "1",
            "--batches",
            "5",
            "--warmup",
            "1",
            "--seconds",
            "1",
            "--warmup-seconds",
            "0.5",
            "--repeats",
            "1",
        ])
        .arg("--work-dir")
        .arg(&work)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();

    for t in ["iceoryx2", "grpc"] {
        positive(&v, &format!("raw.{t}.transitions_per_sec"));
        assert_eq!(v["raw"][t]["batch_transitions"], 1000, "{v}");
    }
    let p = &v["pipeline"];
    assert_eq!(p["actors"], 1, "{v}");
    assert_eq!(p["target_ratio"], 0.9, "{v}");
    for key in [
        "baseline_env_steps_per_sec",
        "iceoryx2_env_steps_per_sec",
        "grpc_env_steps_per_sec",
        "iceoryx2_ratio",
        "grpc_ratio",
    ] {
        positive(p, key);
    }
    assert!(p["iceoryx2_pass"].is_boolean(), "{v}");
    let runs = p["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 3, "{v}");
    for run in runs {
        let shipped = run["arm"] != "baseline";
        let ingested = run["learner_transitions_per_sec"].as_f64().unwrap();
        assert_eq!(ingested > 0.0, shipped, "{run}");
    }

    for arm in ["baseline", "iceoryx2", "grpc"] {
        let arm_dir = work.join(format!("{arm}-0"));
        // The learner took batches in (none for the baseline) and never updated.
        let summary: Value = serde_json::from_slice(
            &std::fs::read(arm_dir.join("run/summary.json"))
                .unwrap_or_else(|e| panic!("{arm}: no learner summary ({e})")),
        )
        .unwrap();
        assert_eq!(summary["updates"], 0, "{arm}: {summary}");
        assert_eq!(
            summary["env_steps"].as_u64().unwrap() > 0,
            arm != "baseline"
        );
        // The actor stopped on SIGTERM and said so.
        let log = std::fs::read_to_string(arm_dir.join("actor-0.log")).unwrap();
        let report: Value = serde_json::from_str(log.lines().last().unwrap()).unwrap();
        assert_eq!(report["exit"], "interrupted", "{arm}: {log}");
        assert!(report["batches"].as_u64().unwrap() >= 1, "{arm}: {report}");
    }
}
