//! The single-process trainer on the point task: run folder contents, and exact resume.

use iob_config::RunConfig;
use iob_runtime::{TrainOptions, resume, train};

fn tiny_config() -> RunConfig {
    let text = r#"
        [run]
        name = "t"
        total_env_steps = 600
        eval_every = 200
        eval_episodes = 2
        checkpoint_every = 300
        log_every = 100
        checkpoint_replay = true
        # One intra-op thread: the tests run side by side, and competing libtorch thread
        # pools on a small machine make them 20x slower.
        threads = 1
        [env]
        task = "point-reach"
        envs_per_actor = 2
        [agent]
        algorithm = "iob"
        actor_hidden = [32, 32]
        critic_hidden = [32, 32]
        critics = 2
        batch_size = 32
        random_steps = 100
        guidance_start = 200
        replay_capacity = 10_000
        [[sources]]
        kind = "scripted"
        task = "point-reach"
        sigma = 0.3
    "#;
    RunConfig::parse(text, std::path::Path::new("tiny.toml")).unwrap()
}

#[test]
fn a_run_folder_holds_config_metrics_checkpoint_actor_and_summary() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let summary = train(
        &tiny_config(),
        &TrainOptions {
            out: Some(out.clone()),
            progress: false,
        },
    )
    .unwrap();
    assert_eq!(summary.env_steps, 600);
    assert!(summary.updates > 400, "{summary:?}");
    for file in [
        "config.toml",
        "updates.csv",
        "eval.csv",
        "episodes.csv",
        "summary.json",
        "actor.safetensors",
    ] {
        assert!(out.join(file).is_file(), "{file} missing");
    }
    assert!(out.join("checkpoints/latest.safetensors").is_file());
    let updates = std::fs::read_to_string(out.join("updates.csv")).unwrap();
    let header = updates.lines().next().unwrap();
    assert!(
        header.contains("guidance_point-reach") && header.contains("guidance_target"),
        "{header}"
    );
    assert_eq!(updates.lines().count(), 1 + 6, "one row per 100 steps");
    // Behavior-π's per-candidate shares sum to its guided fraction, row by row, and some
    // steps were guided once guidance began (ε = 0.2 over 200 steps per window of 2 envs).
    let columns: Vec<&str> = header.split(',').collect();
    let at = |name: &str| {
        columns
            .iter()
            .position(|c| *c == name)
            .unwrap_or_else(|| panic!("{name} missing from {header}"))
    };
    let (fraction, by_source, by_target) = (
        at("behavior_guided_fraction"),
        at("behavior_point-reach"),
        at("behavior_target"),
    );
    let mut guided = 0.0;
    for line in updates.lines().skip(1) {
        let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        assert!(
            (v[by_source] + v[by_target] - v[fraction]).abs() < 1e-9,
            "{line}"
        );
        guided += v[fraction];
    }
    assert!(guided > 0.0, "{updates}");
    // 600 steps / 50-step episodes * 2 envs... = 12 episodes, each logged once.
    let episodes = std::fs::read_to_string(out.join("episodes.csv")).unwrap();
    assert_eq!(episodes.lines().count(), 1 + 12);
}

#[test]
fn resuming_from_a_checkpoint_continues_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let straight = dir.path().join("straight");
    let config = tiny_config();
    train(
        &config,
        &TrainOptions {
            out: Some(straight.clone()),
            progress: false,
        },
    )
    .unwrap();

    // The same run stopped at its first checkpoint, then resumed to the end.
    let split = dir.path().join("split");
    let mut first_half = config.clone();
    first_half.run.total_env_steps = 300;
    train(
        &first_half,
        &TrainOptions {
            out: Some(split.clone()),
            progress: false,
        },
    )
    .unwrap();
    std::fs::write(split.join("config.toml"), config.to_toml()).unwrap();
    let summary = resume(
        &split,
        &TrainOptions {
            out: None,
            progress: false,
        },
    )
    .unwrap();
    assert_eq!(summary.env_steps, 600);

    let a = std::fs::read(straight.join("actor.safetensors")).unwrap();
    let b = std::fs::read(split.join("actor.safetensors")).unwrap();
    assert!(
        a == b,
        "the resumed run's final actor differs from the uninterrupted run's"
    );
    let tail = |p: &std::path::Path| {
        let text = std::fs::read_to_string(p.join("updates.csv")).unwrap();
        text.lines()
            .filter(|l| l.starts_with("400,") || l.starts_with("600,"))
            .map(|l| {
                // steps_per_sec (column 3) is wall-clock; compare the rest.
                let mut cols: Vec<&str> = l.split(',').collect();
                cols.remove(2);
                cols.join(",")
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(tail(&straight), tail(&split));
}

#[test]
fn resume_refuses_a_folder_without_a_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("config.toml"), tiny_config().to_toml()).unwrap();
    let err = resume(dir.path(), &TrainOptions::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("no checkpoint to resume from"), "{err}");
}
