//! The Meta-World port against the Python original: runs the parity harness
//! (`tests/parity/parity.py`) on a small subset of every ported task (2 seeds x 150 steps
//! each) through the real `iob` binary, and compares scripted-policy success rates on three
//! quick tasks (`tests/parity/success_rates.py`, 30 episodes each). The full runs (all
//! tasks, 50 seeds; success rates over 200 episodes per task) are `make parity`.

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

/// Success rates of the scripted policies over random episodes, Rust against Python (3.17),
/// on three tasks whose episodes are short (the whole test takes seconds). The scripted
/// policies solve these nearly always, so the 0.1 tolerance leaves no room for noise to fail.
#[test]
fn scripted_success_rates_match_python_metaworld() {
    const QUICK_TASKS: [&str; 3] = ["reach-v3", "pick-place-v3", "coffee-button-v3"];
    let python = python();
    let tool = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/parity/success_rates.py");
    let output = Command::new(&python)
        .args([
            tool,
            "--iob",
            env!("CARGO_BIN_EXE_iob"),
            "--episodes",
            "30",
            "--seed",
            "0",
            "--json",
            "--tasks",
        ])
        .args(QUICK_TASKS)
        .output()
        .unwrap_or_else(|err| panic!("could not run {python}: {err}; run `make setup`"));
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap_or_else(|err| {
        panic!("success_rates.py printed no JSON ({err}):\n{stdout}\n{stderr}")
    });
    for task in QUICK_TASKS {
        let result = &report["tasks"][task];
        assert_eq!(
            result["pass"], true,
            "{task}: success rates differ: {result}"
        );
        let rust = result["rust"]["success_rate"].as_f64().unwrap_or(0.0);
        assert!(
            rust >= 0.9,
            "{task}: the scripted policy rarely succeeds in Rust: {result}"
        );
    }
    assert!(
        output.status.success(),
        "success_rates.py failed:\n{stdout}\n{stderr}"
    );
}
