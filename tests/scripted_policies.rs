//! Parity of the Rust scripted policies (`iob_metaworld::policies`) with Meta-World's
//! Python `get_action`, on observations from real Python environment rollouts.
//!
//! `tests/parity/make_policy_fixtures.py` runs the rollouts (random goals, scripted policy
//! plus noise), probes jittered copies of the observations near the policies' thresholds,
//! and writes (observation, action) pairs as float64 bit patterns into a temp
//! dir; nothing large is committed. Run with `-- --nocapture` to see the per-task table.

use std::path::Path;
use std::process::Command;

use iob_metaworld::OBS_DIM;
use iob_metaworld::policies::{policy_for, tasks_with_policies};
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

/// Worst deviations of `raw_action` from `get_action` and of `act` from its clip.
struct Deviations {
    raw: Worst,
    act: Worst,
}

fn compare(task: &str, observations: &Value, actions: &Value) -> (usize, Deviations) {
    let policy = policy_for(task).unwrap();
    let (observations, actions) = (
        observations.as_array().unwrap(),
        actions.as_array().unwrap(),
    );
    assert_eq!(observations.len(), actions.len(), "{task}");
    let (mut raw, mut act) = (Worst::default(), Worst::default());
    for (i, (obs, action)) in observations.iter().zip(actions).enumerate() {
        let obs = floats(obs);
        assert_eq!(obs.len(), OBS_DIM, "{task} sample {i}");
        let python: [f64; 4] = floats(action).try_into().expect("4-d action");
        raw.update(i, policy.raw_action(&obs), python);
        // What the environment executes: `np.clip(action, -1, 1)` in `SawyerXYZEnv.step`.
        act.update(i, policy.act(&obs), python.map(|a| a.clamp(-1.0, 1.0)));
    }
    (observations.len(), Deviations { raw, act })
}

#[test]
fn scripted_policies_match_python_get_action() {
    let dir = tempfile::tempdir().unwrap();
    let fixtures = make_fixtures(&dir.path().join("policy_fixtures.json"));
    let tasks = fixtures["tasks"].as_object().expect("`tasks` object");

    let mut failures = Vec::new();
    println!(
        "{:<20} {:>8} {:>7} {:>12} {:>12} {:>12} {:>12}",
        "", "rollout", "probe", "rollout", "rollout", "probe", "probe"
    );
    println!(
        "{:<20} {:>8} {:>7} {:>12} {:>12} {:>12} {:>12}",
        "task", "samples", "samples", "|raw-py|", "|act-clip|", "|raw-py|", "|act-clip|"
    );
    for &task in tasks_with_policies() {
        let Some(fixture) = tasks.get(task) else {
            failures.push(format!("{task}: no fixtures"));
            continue;
        };
        let (rollout_samples, rollout) = compare(task, &fixture["obs"], &fixture["action"]);
        let (probe_samples, probe) = compare(task, &fixture["probe_obs"], &fixture["probe_action"]);
        println!(
            "{task:<20} {rollout_samples:>8} {probe_samples:>7} {:>12.3e} {:>12.3e} {:>12.3e} {:>12.3e}",
            rollout.raw.deviation, rollout.act.deviation, probe.raw.deviation, probe.act.deviation
        );

        if rollout_samples < MIN_SAMPLES_PER_TASK {
            failures.push(format!("{task}: only {rollout_samples} rollout samples"));
        }
        let missed = fixture["missed_branches"].as_array().unwrap();
        if !missed.is_empty() {
            failures.push(format!(
                "{task}: rollouts never reached Python branches {missed:?}"
            ));
        }
        let all = [
            ("rollout raw_action", &rollout.raw),
            ("rollout act", &rollout.act),
            ("probe raw_action", &probe.raw),
            ("probe act", &probe.act),
        ];
        for (what, worst) in all {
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
