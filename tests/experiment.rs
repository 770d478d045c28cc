//! `iob experiment` with the real binary on the point task: a grid of 2 methods × 2 seeds
//! run with `--jobs 2`, run again (everything skipped, nothing rewritten), a run stopped
//! with SIGTERM and resumed (not restarted), and every shipped suite resolving.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant, SystemTime};

fn iob(cwd: &Path) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_iob"));
    command.current_dir(cwd);
    command
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn show(out: &Output) -> String {
    format!(
        "status {}\nstdout:\n{}\nstderr:\n{}",
        out.status,
        text(&out.stdout),
        text(&out.stderr)
    )
}

fn json(path: &Path) -> serde_json::Value {
    let body = fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&body).unwrap()
}

/// A tiny point-reach base config: `steps` env steps, a checkpoint every 100 (every episode).
fn write_base(dir: &Path, steps: u64, beta: f64) {
    let base = format!(
        r#"
        [run]
        total_env_steps = {steps}
        eval_every = 200
        eval_episodes = 2
        checkpoint_every = 100
        log_every = 100
        threads = 1
        [env]
        task = "point-reach"
        [agent]
        algorithm = "sac"
        actor_hidden = [32, 32]
        critic_hidden = [32, 32]
        critics = 2
        batch_size = 32
        random_steps = 100
        guidance_start = 100
        replay_capacity = 10_000
        beta = {beta:?}
        "#
    );
    fs::write(dir.join("base.toml"), base).unwrap();
}

const SUITE: &str = r#"
[suite]
name = "mini"
base = "base.toml"
out_dir = "results"
targets = ["point-reach"]
seeds = [1, 2]

[[methods]]
name = "sac"
[methods.config]
agent = { algorithm = "sac" }
sources = []

[[methods]]
name = "iob"
[methods.config.agent]
algorithm = "iob"
[[methods.config.sources]]
kind = "scripted"
task = "point-reach"
sigma = 0.3
"#;

/// Every file under `dir` with its modification time.
fn mtimes(dir: &Path) -> BTreeMap<PathBuf, SystemTime> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for entry in fs::read_dir(&d).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else {
                out.insert(
                    path.clone(),
                    fs::metadata(&path).unwrap().modified().unwrap(),
                );
            }
        }
    }
    out
}

#[test]
fn a_grid_runs_every_cell_then_skips_them_all() {
    let dir = tempfile::tempdir().unwrap();
    write_base(dir.path(), 300, 30.0);
    fs::write(dir.path().join("suite.toml"), SUITE).unwrap();
    // A cell that died before its first checkpoint: moved aside and started afresh.
    let crashed = dir.path().join("results/point-reach/sac/seed-2");
    fs::create_dir_all(&crashed).unwrap();
    fs::write(crashed.join("leftover"), "x").unwrap();

    let out = iob(dir.path())
        .args(["experiment", "run", "--suite", "suite.toml", "--jobs", "2"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", show(&out));
    let stdout = text(&out.stdout);
    assert_eq!(stdout.matches("started results/").count(), 4, "{stdout}");
    assert_eq!(stdout.matches("finished results/").count(), 4, "{stdout}");
    assert!(
        stdout.contains("4 started, 0 resumed; 4 finished, 0 stopped, 0 failed"),
        "{stdout}"
    );
    assert!(text(&out.stderr).contains("moved it to"), "{}", show(&out));
    let aside: Vec<_> = fs::read_dir(dir.path().join("results/point-reach/sac"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.starts_with("seed-2.failed-"))
        .collect();
    assert_eq!(aside.len(), 1, "{aside:?}");

    for seed in [1, 2] {
        for method in ["sac", "iob"] {
            let run = dir
                .path()
                .join(format!("results/point-reach/{method}/seed-{seed}"));
            let record = json(&run.join("experiment.json"));
            assert_eq!(record["suite"], "mini");
            assert_eq!(record["method"], method);
            assert_eq!(record["target"], "point-reach");
            assert_eq!(record["seed"], seed);
            // The temporary folder is no git checkout.
            assert!(record["commit"].is_null() && record["dirty"].is_null());
            assert_eq!(record["iob_version"], env!("CARGO_PKG_VERSION"));
            assert!(record["started_at"].as_str().unwrap().ends_with('Z'));
            let summary = json(&run.join("summary.json"));
            assert_eq!(summary["env_steps"], 300);
            assert_eq!(summary["interrupted"], false);
            assert_eq!(summary["algorithm"], method);
            let config = fs::read_to_string(run.join("config.toml")).unwrap();
            assert!(
                config.contains(&format!("name = \"mini-point-reach-{method}-s{seed}\"")),
                "{config}"
            );
            assert!(config.contains(&format!("seed = {seed}")), "{config}");
            assert!(run.join("logs/train.log").is_file());
        }
    }
    assert!(
        !dir.path()
            .join("results/point-reach/sac/seed-2/leftover")
            .exists()
    );

    let before = mtimes(&dir.path().join("results"));
    let again = iob(dir.path())
        .args(["experiment", "run", "--suite", "suite.toml", "--jobs", "2"])
        .output()
        .unwrap();
    assert!(again.status.success(), "{}", show(&again));
    assert!(
        text(&again.stdout)
            .contains("4 of 4 runs skipped: 4 already done, 0 being trained by another grid"),
        "{}",
        show(&again)
    );
    assert_eq!(mtimes(&dir.path().join("results")), before);

    let status = iob(dir.path())
        .args(["experiment", "status", "--suite", "suite.toml"])
        .output()
        .unwrap();
    assert!(status.status.success(), "{}", show(&status));
    let table = text(&status.stdout);
    assert!(
        table.contains("4 runs (4 done, 0 partial, 0 pending)"),
        "{table}"
    );
    assert!(table.contains("results/point-reach/iob/seed-2"), "{table}");
}

/// The `env_step` column of a metrics CSV.
fn env_steps_column(path: &Path) -> Vec<u64> {
    let body = fs::read_to_string(path).unwrap();
    let mut lines = body.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = header.iter().position(|h| *h == "env_step").unwrap();
    lines
        .map(|l| l.split(',').nth(col).unwrap().parse().unwrap())
        .collect()
}

#[test]
fn a_stopped_run_is_resumed_not_restarted() {
    let dir = tempfile::tempdir().unwrap();
    write_base(dir.path(), 2000, 30.0);
    fs::write(dir.path().join("suite.toml"), SUITE).unwrap();
    let run = dir.path().join("results/point-reach/sac/seed-1");
    let select = ["--method", "sac", "--seed", "1"];

    let grid = iob(dir.path())
        .args(["experiment", "run", "--suite", "suite.toml"])
        .args(select)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let began = Instant::now();
    while !run.join("checkpoints/latest.safetensors").is_file() {
        assert!(
            began.elapsed() < Duration::from_secs(60),
            "no checkpoint after 60 s"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let killed = Command::new("kill")
        .args(["-TERM", &grid.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let out = grid.wait_with_output().unwrap();
    assert!(!out.status.success(), "a stopped grid exits non-zero");
    assert!(
        text(&out.stdout).contains("stopped results/"),
        "{}",
        show(&out)
    );
    let summary = json(&run.join("summary.json"));
    assert_eq!(summary["interrupted"], true);
    let stopped_at = summary["env_steps"].as_u64().unwrap();
    assert!(stopped_at > 0 && stopped_at < 2000, "{stopped_at}");
    let started_at = json(&run.join("experiment.json"))["started_at"].clone();

    let status = iob(dir.path())
        .args(["experiment", "status", "--suite", "suite.toml"])
        .output()
        .unwrap();
    let table = text(&status.stdout);
    assert!(
        table.contains(&format!("partial (step {stopped_at} of 2000)")),
        "{table}"
    );
    assert!(
        table.contains("4 runs (0 done, 1 partial, 3 pending)"),
        "{table}"
    );

    // The suite changed under the partial run: refused, naming the folder and the key.
    write_base(dir.path(), 2000, 10.0);
    let refused = iob(dir.path())
        .args(["experiment", "run", "--suite", "suite.toml"])
        .args(select)
        .output()
        .unwrap();
    assert!(!refused.status.success());
    let err = text(&refused.stderr);
    assert!(
        err.contains("results/point-reach/sac/seed-1") && err.contains("`agent.beta`"),
        "{err}"
    );
    let status = iob(dir.path())
        .args(["experiment", "status", "--suite", "suite.toml"])
        .output()
        .unwrap();
    assert!(
        text(&status.stdout).contains("seed-1 holds a config that differs from the suite's"),
        "{}",
        show(&status)
    );
    write_base(dir.path(), 2000, 30.0);

    let out = iob(dir.path())
        .args(["experiment", "run", "--suite", "suite.toml"])
        .args(select)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", show(&out));
    assert!(
        text(&out.stdout).contains("0 started, 1 resumed; 1 finished"),
        "{}",
        show(&out)
    );
    let summary = json(&run.join("summary.json"));
    assert_eq!(summary["interrupted"], false);
    assert_eq!(summary["env_steps"], 2000);
    let record = json(&run.join("experiment.json"));
    assert_eq!(record["started_at"], started_at);
    assert_eq!(record["resumed_at"].as_array().unwrap().len(), 1);
    // A restart would have logged steps from 0 again after the stop.
    let steps = env_steps_column(&run.join("updates.csv"));
    assert!(steps.windows(2).all(|w| w[0] < w[1]), "{steps:?}");
    assert_eq!(steps.last(), Some(&2000));
}

#[test]
fn every_shipped_suite_resolves_and_validates() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut suites: Vec<PathBuf> = fs::read_dir(root.join("configs/experiments"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            // Suites are the files with a [suite] table; the rest are their base configs.
            fs::read_to_string(p).is_ok_and(|t| t.lines().any(|l| l.trim() == "[suite]"))
        })
        .collect();
    suites.sort();
    let names: Vec<_> = suites
        .iter()
        .map(|p| p.file_stem().unwrap().to_str().unwrap().to_owned())
        .collect();
    for wanted in [
        "ablation-epsilon",
        "ablation-random",
        "ablation-sources",
        "cpu-mini",
        "paper",
    ] {
        assert!(
            names.iter().any(|n| n == wanted),
            "{wanted} missing: {names:?}"
        );
    }
    let scratch = tempfile::tempdir().unwrap();
    for suite in &suites {
        // Run from an empty folder so that no results of a real grid count as done.
        let out = iob(scratch.path())
            .args(["experiment", "run", "--dry-run", "--suite"])
            .arg(suite)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}: {}", suite.display(), show(&out));
        let stdout = text(&out.stdout);
        assert!(stdout.contains("resolve and validate"), "{stdout}");
        assert!(
            !scratch.path().join("results").exists(),
            "a dry run wrote files"
        );
    }
    let paper = iob(scratch.path())
        .args(["experiment", "run", "--dry-run", "--suite"])
        .arg(root.join("configs/experiments/paper.toml"))
        .output()
        .unwrap();
    assert!(
        text(&paper.stdout).contains("all 180 runs (0 done, 0 partial, 180 pending)"),
        "{}",
        show(&paper)
    );
}

#[test]
fn a_failed_run_is_reported_with_its_log_and_provenance_names_the_commit() {
    let dir = tempfile::tempdir().unwrap();
    write_base(dir.path(), 300, 30.0);
    // A task no environment exists for: the config validates, the child fails at once.
    let suite = SUITE
        .replace(
            "targets = [\"point-reach\"]",
            "targets = [\"no-such-task-v3\"]",
        )
        .replace("seeds = [1, 2]", "seeds = [1]");
    fs::write(dir.path().join("suite.toml"), suite).unwrap();
    let git = |args: &[&str]| {
        let ok = Command::new("git")
            .args(["-c", "user.name=t", "-c", "user.email=t@t"])
            .args(args)
            .current_dir(dir.path())
            .output()
            .unwrap();
        assert!(ok.status.success(), "git {args:?}: {}", show(&ok));
        text(&ok.stdout).trim().to_owned()
    };
    git(&["init", "-q"]);
    git(&["commit", "-q", "--allow-empty", "-m", "empty"]);
    let head = git(&["rev-parse", "HEAD"]);

    let out = iob(dir.path())
        .args([
            "experiment",
            "run",
            "--suite",
            "suite.toml",
            "--method",
            "sac",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success(), "{}", show(&out));
    let log = "results/no-such-task-v3/sac/seed-1/logs/train.log";
    assert!(
        text(&out.stdout).contains(&format!("log: {log}")),
        "{}",
        show(&out)
    );
    assert!(text(&out.stderr).contains(log), "{}", show(&out));
    let log_text = fs::read_to_string(dir.path().join(log)).unwrap();
    assert!(log_text.contains("no-such-task-v3"), "{log_text}");
    let record = json(
        &dir.path()
            .join("results/no-such-task-v3/sac/seed-1/experiment.json"),
    );
    assert_eq!(record["commit"], head.as_str());
    // base.toml and suite.toml are untracked.
    assert_eq!(record["dirty"], true);
    // The binary was built from this repository's HEAD, not the test checkout's: the record
    // names the code that ran, and the grid says that the two differ.
    let built = Command::new("git")
        .args(["rev-parse", "HEAD"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| text(&o.stdout).trim().to_owned());
    match built {
        Some(built) => {
            assert_eq!(record["build_commit"], built.as_str());
            assert!(
                text(&out.stderr).contains(&format!(
                    "built from commit {built}, the checkout is at {head}"
                )),
                "{}",
                show(&out)
            );
        }
        None => assert!(record["build_commit"].is_null()),
    }
}

/// Two grids on one suite at once (e.g. one per core, started a minute apart) share the
/// runs out: each run is trained by exactly one of them, even though both planned it as
/// pending, and both end with every run done.
#[test]
fn two_grids_on_one_suite_train_each_run_once() {
    let dir = tempfile::tempdir().unwrap();
    write_base(dir.path(), 300, 30.0);
    fs::write(dir.path().join("suite.toml"), SUITE).unwrap();
    let grid = || {
        iob(dir.path())
            .args(["experiment", "run", "--suite", "suite.toml", "--jobs", "1"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let first = grid();
    // The second grid plans while the first trains its first run.
    let lock = dir.path().join("results/point-reach/sac/seed-1.lock");
    let deadline = Instant::now() + Duration::from_secs(60);
    while !lock.exists() {
        assert!(
            Instant::now() < deadline,
            "the first grid never claimed a run"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let second = grid();
    let (first, second) = (
        first.wait_with_output().unwrap(),
        second.wait_with_output().unwrap(),
    );
    assert!(first.status.success(), "{}", show(&first));
    assert!(second.status.success(), "{}", show(&second));
    let both = format!("{}{}", text(&first.stdout), text(&second.stdout));
    for seed in [1, 2] {
        for method in ["sac", "iob"] {
            let run = format!("results/point-reach/{method}/seed-{seed}");
            assert_eq!(
                both.matches(&format!("started {run} ")).count(),
                1,
                "{run} started once in all: {both}"
            );
            let log = fs::read_to_string(dir.path().join(&run).join("logs/train.log")).unwrap();
            assert_eq!(log.matches("training").count(), 1, "{run}: {log}");
            let summary = json(&dir.path().join(&run).join("summary.json"));
            assert_eq!(summary["env_steps"], 300, "{run}");
            assert_eq!(summary["interrupted"], false, "{run}");
        }
    }
}

#[test]
fn a_grid_with_a_haar_method_runs_it_with_its_sources_as_options() {
    let dir = tempfile::tempdir().unwrap();
    write_base(dir.path(), 300, 30.0);
    let suite = r#"
[suite]
name = "mini-haar"
base = "base.toml"
out_dir = "results"
targets = ["point-reach"]
seeds = [1]

[[methods]]
name = "haar"
[methods.config.agent]
algorithm = "haar"
haar_interval = 5
[[methods.config.sources]]
kind = "scripted"
task = "point-reach"
sigma = 0.3
[[methods.config.sources]]
kind = "random"
"#;
    fs::write(dir.path().join("suite.toml"), suite).unwrap();
    let out = iob(dir.path())
        .args(["experiment", "run", "--suite", "suite.toml"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", show(&out));
    assert!(
        text(&out.stdout).contains("1 started, 0 resumed; 1 finished, 0 stopped, 0 failed"),
        "{}",
        show(&out)
    );
    let run = dir.path().join("results/point-reach/haar/seed-1");
    let summary = json(&run.join("summary.json"));
    assert_eq!(summary["algorithm"], "haar");
    assert_eq!(summary["env_steps"], 300);
    assert!(summary["final_success_rate"].is_number(), "{summary}");
    let config = fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(config.contains("haar_interval = 5"), "{config}");
}
