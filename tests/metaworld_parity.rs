//! The Meta-World port against the Python original: runs the parity harness
//! (`tests/parity/parity.py`) on a small subset through the real `iob` binary. The full run
//! (all tasks, 50 seeds) is `make parity`.

use std::process::Command;

const TASKS: [&str; 3] = ["reach-v3", "push-v3", "pick-place-v3"];

#[test]
fn rust_port_matches_python_metaworld() {
    let python = std::env::var("IOB_PYTHON")
        .ok()
        .or_else(|| option_env!("IOB_PYTHON").map(str::to_owned))
        .expect("IOB_PYTHON is not set: run `make setup` (it writes .cargo/config.toml)");
    let harness = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/parity/parity.py");
    let output = Command::new(&python)
        .args([
            harness,
            "--iob",
            env!("CARGO_BIN_EXE_iob"),
            "--seeds",
            "3",
            "--steps",
            "150",
            "--json",
            "--tasks",
        ])
        .args(TASKS)
        .output()
        .unwrap_or_else(|err| panic!("could not run {python}: {err}; run `make setup`"));
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    let report: serde_json::Value = serde_json::from_str(&stdout)
        .unwrap_or_else(|err| panic!("harness printed no JSON ({err}):\n{stdout}\n{stderr}"));
    for task in TASKS {
        let result = &report["tasks"][task];
        assert_eq!(
            result["pass"], true,
            "{task} deviates from Python: {result}"
        );
        // The episodes must exercise the task, not only hover: Python saw successes.
        assert!(
            result["py_successes"].as_u64().unwrap_or(0) > 0,
            "{task}: no successes in the episodes: {result}"
        );
    }
    assert!(
        output.status.success(),
        "harness failed:\n{stdout}\n{stderr}"
    );
}
