//! Parity of the Rust scripted policies (`iob_metaworld::policies`) with Meta-World's
//! Python `get_action`, on observations from real Python environment rollouts.
//!
//! `tests/parity/make_policy_fixtures.py` runs the rollouts (random goals, scripted policy
//! plus noise) and writes (observation, action) pairs as float64 bit patterns into a temp
//! dir; nothing large is committed. Run with `-- --nocapture` to see the per-task table.

use std::path::Path;
use std::process::Command;

use iob_metaworld::policies::{OBS_DIM, policy_for, tasks_with_policies};
use serde_json::Value;

/// Largest allowed |Rust - Python| per action component.
const TOLERANCE: f64 = 1e-9;
const MIN_SAMPLES_PER_TASK: usize = 200;

fn python() -> String {
    std::env::var("IOB_PYTHON").unwrap_or_else(|_| {
        panic!(
            "IOB_PYTHON is not set: it names the Python with Meta-World installed and is \
             written into .cargo/config.toml by `make setup`; run `make setup`"
        )
    })
}

fn make_fixtures(out: &Path) -> Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/parity/make_policy_fixtures.py");
    let output = Command::new(python())
        .arg(&script)
        .arg("--out")
        .arg(out)
        .arg("--tasks")
        .arg(tasks_with_policies().join(","))
        .output()
        .unwrap_or_else(|e| panic!("cannot run {} with IOB_PYTHON: {e}", script.display()));
    assert!(
        output.status.success(),
        "{} failed ({}):\n{}",
        script.display(),
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    let text = std::fs::read_to_string(out).expect("fixture file written");
    serde_json::from_str(&text).expect("fixture file is JSON")
}

/// Decodes a JSON array of float64 bit patterns.
fn floats(value: &Value) -> Vec<f64> {
    value
        .as_array()
        .expect("array of bit patterns")
        .iter()
        .map(|bits| f64::from_bits(bits.as_u64().expect("u64 bit pattern")))
        .collect()
}

/// The largest per-component deviation of one comparison, and where it happened.
#[derive(Default)]
struct Worst {
    deviation: f64,
    sample: usize,
    rust: [f64; 4],
    python: [f64; 4],
}

impl Worst {
    fn update(&mut self, sample: usize, rust: [f64; 4], python: [f64; 4]) {
        let deviation = rust
            .iter()
            .zip(&python)
            .map(|(r, p)| (r - p).abs())
            .fold(0.0, f64::max);
        // f64::max skips NaN, so a NaN must be made to count as the worst deviation.
        let deviation = if rust.iter().chain(&python).any(|v| v.is_nan()) {
            f64::INFINITY
        } else {
            deviation
        };
        if deviation > self.deviation || sample == 0 {
            *self = Self {
                deviation,
                sample,
                rust,
                python,
            };
        }
    }
}

#[test]
fn scripted_policies_match_python_get_action() {
    let dir = tempfile::tempdir().unwrap();
    let fixtures = make_fixtures(&dir.path().join("policy_fixtures.json"));
    let tasks = fixtures["tasks"].as_object().expect("`tasks` object");

    let mut failures = Vec::new();
    println!(
        "{:<20} {:>7} {:>14} {:>14}",
        "task", "samples", "max|raw-py|", "max|act-clip|"
    );
    for &task in tasks_with_policies() {
        let Some(fixture) = tasks.get(task) else {
            failures.push(format!("{task}: no fixtures"));
            continue;
        };
        let policy = policy_for(task).unwrap();
        let observations = fixture["obs"].as_array().unwrap();
        let actions = fixture["action"].as_array().unwrap();
        assert_eq!(observations.len(), actions.len(), "{task}");

        let (mut raw_worst, mut act_worst) = (Worst::default(), Worst::default());
        for (i, (obs, action)) in observations.iter().zip(actions).enumerate() {
            let obs = floats(obs);
            assert_eq!(obs.len(), OBS_DIM, "{task} sample {i}");
            let python: [f64; 4] = floats(action).try_into().expect("4-d action");
            raw_worst.update(i, policy.raw_action(&obs), python);
            // What the environment executes: `np.clip(action, -1, 1)` in `SawyerXYZEnv.step`.
            act_worst.update(i, policy.act(&obs), python.map(|a| a.clamp(-1.0, 1.0)));
        }
        println!(
            "{task:<20} {:>7} {:>14.3e} {:>14.3e}",
            observations.len(),
            raw_worst.deviation,
            act_worst.deviation
        );

        if observations.len() < MIN_SAMPLES_PER_TASK {
            failures.push(format!("{task}: only {} samples", observations.len()));
        }
        let missed = fixture["missed_branches"].as_array().unwrap();
        if !missed.is_empty() {
            failures.push(format!(
                "{task}: rollouts never reached Python branches {missed:?}"
            ));
        }
        for (what, worst) in [("raw_action", &raw_worst), ("act", &act_worst)] {
            if worst.deviation > TOLERANCE {
                failures.push(format!(
                    "{task}: {what} deviates by {:e} at sample {}: rust {:?}, python {:?}",
                    worst.deviation, worst.sample, worst.rust, worst.python
                ));
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} failures:\n{}",
        failures.len(),
        failures.join("\n")
    );
}
