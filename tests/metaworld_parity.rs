//! The Meta-World port against the Python original: runs the parity harness
//! (`tests/parity/parity.py`) on a small subset of every ported task (2 seeds x 150 steps
//! each) through the real `iob` binary. The full run (all tasks, 50 seeds, and the
//! scripted-policy success rates of `tests/parity/success_rates.py`) is `make parity`.

use std::process::Command;

const SEEDS: &str = "2";
const STEPS: &str = "150";

fn python() -> String {
    std::env::var("IOB_PYTHON")
        .ok()
        .or_else(|| option_env!("IOB_PYTHON").map(str::to_owned))
        .expect("IOB_PYTHON is not set: run `make setup` (it writes .cargo/config.toml)")
}

/// The tasks `iob env list` names: every ported task is checked.
fn tasks() -> Vec<String> {
    let output = Command::new(env!("CARGO_BIN_EXE_iob"))
        .args(["env", "list"])
        .output()
        .expect("running `iob env list`");
    assert!(output.status.success(), "`iob env list` failed: {output:?}");
    String::from_utf8(output.stdout)
        .expect("task names are UTF-8")
        .split_whitespace()
        .map(str::to_owned)
        .collect()
}

#[test]
fn rust_port_matches_python_metaworld_on_every_task() {
    let tasks = tasks();
    assert_eq!(tasks.len(), 11, "the 11 ported v3 tasks: {tasks:?}");
    let python = python();
    let harness = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/parity/parity.py");
    let output = Command::new(&python)
        .args([
            harness,
            "--iob",
            env!("CARGO_BIN_EXE_iob"),
            "--seeds",
            SEEDS,
            "--steps",
            STEPS,
            "--json",
            "--tasks",
        ])
        .args(&tasks)
        .output()
        .unwrap_or_else(|err| panic!("could not run {python}: {err}; run `make setup`"));
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    let report: serde_json::Value = serde_json::from_str(&stdout)
        .unwrap_or_else(|err| panic!("harness printed no JSON ({err}):\n{stdout}\n{stderr}"));
    for task in &tasks {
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
