//! A run folder's metrics through the real `iob train`: its TensorBoard event files, read
//! by TensorBoard's own reader, hold exactly its CSV rows; and a run killed after a
//! checkpoint and resumed ends with the CSVs of a run that never stopped.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

/// `iob` logging only warnings, so that a failing test's output shows what matters.
fn iob() -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_iob"));
    command.args(["--log", "warn"]);
    command
}

/// The venv's python (with tensorboard), as `make setup` records it.
fn python() -> String {
    std::env::var("IOB_PYTHON")
        .ok()
        .or_else(|| option_env!("IOB_PYTHON").map(str::to_owned))
        .expect("IOB_PYTHON is not set: run `make setup` (it writes .cargo/config.toml)")
}

/// A tiny IOB run on the point task: one guidance source, so that updates.csv has the
/// guidance columns, and evaluations, logs and checkpoints every few hundred steps.
const CONFIG: &str = r#"
[run]
name = "metrics"
total_env_steps = 1600
eval_every = 200
eval_episodes = 2
checkpoint_every = 400
log_every = 100
checkpoint_replay = true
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
random_steps = 100
guidance_start = 200
replay_capacity = 10000
[[sources]]
kind = "scripted"
task = "point-reach"
sigma = 0.3
"#;

fn write_config(dir: &Path) -> PathBuf {
    let path = dir.join("metrics.toml");
    std::fs::write(&path, CONFIG).unwrap();
    path
}

fn train(config: &Path, out: &Path) {
    let status = iob()
        .args(["train", "--no-progress", "--config"])
        .arg(config)
        .arg("--out")
        .arg(out)
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success(), "iob train failed: {status}");
}

/// A CSV as its header and rows of numbers.
fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    let mut lines = text.lines();
    let header = lines
        .next()
        .unwrap()
        .split(',')
        .map(str::to_owned)
        .collect();
    let rows = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    (header, rows)
}

/// What TensorBoard should show for the run's CSVs: tag -> [(step, float32 bits)].
fn scalars_from_csvs(run: &Path) -> BTreeMap<String, Vec<(u64, u32)>> {
    let mut scalars: BTreeMap<String, Vec<(u64, u32)>> = BTreeMap::new();
    for name in ["eval", "updates", "episodes"] {
        let (header, rows) = read_csv(&run.join(format!("{name}.csv")));
        let step_at = header.iter().position(|c| c == "env_step").unwrap();
        for row in &rows {
            for (column, value) in header.iter().zip(row) {
                if column != "env_step" {
                    let point = (row[step_at] as u64, (*value as f32).to_bits());
                    scalars
                        .entry(format!("{name}/{column}"))
                        .or_default()
                        .push(point);
                }
            }
        }
    }
    scalars
}

type Points = BTreeMap<String, Vec<(u64, u32)>>;

/// The run's TensorBoard folder as TensorBoard's two readers see it (the classic and the
/// plugin EventAccumulator): the number of event files and, for each reader, tag ->
/// [(step, float32 bits)].
fn scalars_from_tensorboard(run: &Path) -> (u64, [Points; 2]) {
    let python = python();
    let output = Command::new(&python)
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/tensorboard/read_scalars.py"
        ))
        .arg(run.join("tensorboard"))
        .output()
        .unwrap_or_else(|err| panic!("could not run {python}: {err}; run `make setup`"));
    assert!(
        output.status.success(),
        "read_scalars.py failed (is tensorboard installed? run `make setup`):\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let json: Value = serde_json::from_slice(&output.stdout).unwrap();
    let points = |view: &str| -> Points {
        json[view]
            .as_object()
            .unwrap()
            .iter()
            .map(|(tag, points)| {
                let points = points
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|p| (p[0].as_u64().unwrap(), p[1].as_u64().unwrap() as u32))
                    .collect();
                (tag.clone(), points)
            })
            .collect()
    };
    let views = [points("scalars"), points("tensors")];
    (json["files"].as_u64().unwrap(), views)
}

fn assert_tensorboard_matches_csvs(run: &Path, files: u64) {
    let expected = scalars_from_csvs(run);
    let (found_files, views) = scalars_from_tensorboard(run);
    assert_eq!(found_files, files, "event files in {}", run.display());
    for (reader, found) in ["classic", "plugin"].iter().zip(&views) {
        assert_eq!(
            found.keys().collect::<Vec<_>>(),
            expected.keys().collect::<Vec<_>>(),
            "{reader} reader"
        );
        for (tag, points) in &expected {
            assert_eq!(&found[tag], points, "{tag}, {reader} reader");
        }
    }
}

#[test]
fn tensorboard_reads_back_exactly_the_csv_rows() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    train(&write_config(dir.path()), &run);
    let tags = scalars_from_csvs(&run);
    for tag in [
        "eval/success_rate",
        "eval/mean_return",
        "updates/critic_loss",
        "updates/alpha",
        "updates/entropy",
        "updates/q_mean",
        "updates/guidance_target",
        "updates/guidance_point-reach",
        "episodes/return",
        "episodes/success",
    ] {
        assert!(tags.contains_key(tag), "no {tag} in {:?}", tags.keys());
    }
    // 8 evaluations (every 200 steps), 16 update rows, 1600 / 50 * ... = 32 episodes.
    assert_eq!(tags["eval/success_rate"].len(), 8);
    assert_eq!(tags["updates/alpha"].len(), 16);
    assert_eq!(tags["episodes/return"].len(), 32);
    assert_tensorboard_matches_csvs(&run, 1);
}

/// The `env_step` of the trainer's newest checkpoint in `run`.
fn checkpoint_step(run: &Path) -> Option<u64> {
    let text = std::fs::read_to_string(run.join("checkpoints/trainer.json")).ok()?;
    serde_json::from_str::<Value>(&text).ok()?["env_steps"].as_u64()
}

fn last_eval_step(run: &Path) -> Option<u64> {
    let text = std::fs::read_to_string(run.join("eval.csv")).ok()?;
    text.lines()
        .skip(1)
        .filter_map(|l| l.split(',').next()?.parse().ok())
        .last()
}

#[test]
fn a_run_killed_after_a_checkpoint_and_resumed_logs_what_an_unbroken_run_logs() {
    let dir = tempfile::tempdir().unwrap();
    let config = write_config(dir.path());
    let (straight, broken) = (dir.path().join("straight"), dir.path().join("broken"));
    train(&config, &straight);

    // Killed (no chance to checkpoint) once it has evaluated past its first checkpoint, so
    // that rows after the checkpoint are on disk and the resumed run logs them again.
    let mut child = iob()
        .args(["train", "--no-progress", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(&broken)
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        if let (Some(c), Some(e)) = (checkpoint_step(&broken), last_eval_step(&broken))
            && e > c
        {
            break;
        }
        assert!(
            child.try_wait().unwrap().is_none(),
            "iob train ended before it could be killed mid-run"
        );
        assert!(
            Instant::now() < deadline,
            "no checkpoint and later evaluation"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let saved = checkpoint_step(&broken).unwrap();
    assert!(
        last_eval_step(&broken).unwrap() > saved,
        "the kill left no rows after the checkpoint at {saved}"
    );

    let status = iob()
        .args(["train", "--no-progress", "--resume"])
        .arg(&broken)
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success(), "iob train --resume failed: {status}");

    // Resume is exact: the same evaluations and episodes, row for row.
    for name in ["eval.csv", "episodes.csv"] {
        let read = |run: &Path| std::fs::read_to_string(run.join(name)).unwrap();
        assert_eq!(read(&broken), read(&straight), "{name}");
    }
    // Update rows too, but for steps_per_sec, which is wall-clock. (Checkpoints fall on
    // row boundaries here, so each row's means cover the same updates in both runs.)
    let without_speed = |run: &Path| {
        let (header, mut rows) = read_csv(&run.join("updates.csv"));
        let speed = header.iter().position(|c| c == "steps_per_sec").unwrap();
        for row in &mut rows {
            row.remove(speed);
        }
        rows
    };
    assert_eq!(without_speed(&broken), without_speed(&straight));
    // TensorBoard reads both processes' files and drops what the first logged after the
    // checkpoint, so it shows the CSVs.
    assert_tensorboard_matches_csvs(&broken, 2);
}
