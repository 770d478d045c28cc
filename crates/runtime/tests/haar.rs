//! HAAR through `iob train`'s loop on the point task: a whole run (every step counted and
//! stored, evaluations through the high level and its sources), the evaluator thread
//! agreeing with inline evaluation, and exact resume from a checkpoint.

use iob_config::{EvaluatorMode, RunConfig};
use iob_runtime::{TrainOptions, resume, train};

/// HAAR's default, fine-tuned low level; `finetune = false` in `extra` freezes the sources.
fn tiny_config(evaluator: &str, total: u64) -> RunConfig {
    tiny_config_with(evaluator, total, "")
}

fn tiny_config_with(evaluator: &str, total: u64, extra: &str) -> RunConfig {
    let text = format!(
        r#"
        [run]
        name = "haar"
        total_env_steps = {total}
        eval_every = 200
        eval_episodes = 2
        checkpoint_every = 300
        checkpoint_replay = true
        log_every = 100
        evaluator = "{evaluator}"
        # One intra-op thread: the tests run side by side on a small machine.
        threads = 1
        [env]
        task = "point-reach"
        envs_per_actor = 2
        [agent]
        algorithm = "haar"
        haar_interval = 7
        actor_hidden = [32, 32]
        critic_hidden = [32, 32]
        critics = 2
        batch_size = 32
        random_steps = 100
        replay_capacity = 10_000
        {extra}
        [[sources]]
        kind = "scripted"
        task = "point-reach"
        sigma = 0.3
        [[sources]]
        kind = "random"
    "#
    );
    RunConfig::parse(&text, std::path::Path::new("haar.toml")).unwrap()
}

fn options(out: &std::path::Path) -> TrainOptions {
    TrainOptions {
        out: Some(out.to_owned()),
        progress: false,
    }
}

/// `updates.csv` has HAAR's high-level columns: one `option_<source>` per option, whose
/// probabilities sum to 1 on every row logged after the first updates, then `high_alpha`.
fn assert_high_level_columns(updates: &str, options: usize) {
    let mut lines = updates.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let option_cols: Vec<usize> = (0..header.len())
        .filter(|&i| header[i].starts_with("option_"))
        .collect();
    assert_eq!(option_cols.len(), options, "{header:?}");
    let alpha_col = header.iter().position(|&h| h == "high_alpha").unwrap();
    assert_eq!(alpha_col, option_cols[options - 1] + 1, "{header:?}");
    let updates_col = header.iter().position(|&h| h == "updates").unwrap();
    let mut checked = 0;
    for line in lines {
        let row: Vec<f64> = line.split(',').map(|v| v.parse().unwrap()).collect();
        if row[updates_col] < 100.0 {
            continue; // rows before (or at) the first updates average in no high-level step
        }
        let total: f64 = option_cols.iter().map(|&i| row[i]).sum();
        assert!(
            (total - 1.0).abs() < 1e-4,
            "option probabilities sum to {total}: {line}"
        );
        assert!(row[alpha_col] > 0.0, "{line}");
        checked += 1;
    }
    assert!(checked > 0, "no row after the first updates:\n{updates}");
}

#[test]
fn a_haar_run_trains_evaluates_and_checkpoints_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let run = |evaluator: &str| {
        let config = tiny_config(evaluator, 600);
        let out = dir.path().join(evaluator);
        let summary = train(&config, &options(&out)).unwrap();
        (config, out, summary)
    };
    let (config, out, summary) = run("thread");
    assert_eq!(config.run.evaluator, EvaluatorMode::Thread);
    assert_eq!(summary.algorithm, "haar");
    assert_eq!(summary.env_steps, 600);
    // One high-level update per env step once replay can serve a batch.
    assert!(summary.updates > 400, "{summary:?}");
    assert!(summary.final_success_rate.is_some(), "{summary:?}");
    for file in ["eval.csv", "updates.csv", "summary.json", "episodes.csv"] {
        assert!(out.join(file).is_file(), "{file} missing");
    }
    assert!(out.join("checkpoints/latest.safetensors").is_file());
    let eval = std::fs::read_to_string(out.join("eval.csv")).unwrap();
    assert_eq!(
        eval.lines().count(),
        1 + 3,
        "evaluations at 200, 400, 600:\n{eval}"
    );
    // The checkpoint holds the high level, and every step of the run went into replay.
    let manifest = iob_agent::read_manifest(&out.join("checkpoints/latest.safetensors")).unwrap();
    let state = manifest.state.unwrap();
    assert_eq!(state.env_steps, 600);
    assert_eq!(state.haar_adam_steps.len(), 3);
    assert!(state.haar_adam_steps.iter().all(|&s| s > 0), "{state:?}");
    let updates = std::fs::read_to_string(out.join("updates.csv")).unwrap();
    let header = updates.lines().next().unwrap();
    assert!(!header.contains("guidance_"), "{header}");
    assert_high_level_columns(&updates, 2);

    // The evaluator thread's snapshots (the high level, its own sources) act as the live
    // learner does: the same eval.csv as evaluating inline, byte for byte.
    let (_, inline_out, _) = run("inline");
    assert_eq!(
        eval,
        std::fs::read_to_string(inline_out.join("eval.csv")).unwrap()
    );
}

#[test]
fn a_haar_run_resumed_from_its_checkpoint_continues_exactly() {
    for extra in ["", "haar_finetune = false"] {
        resumes(extra);
    }
}

fn resumes(extra: &str) {
    let dir = tempfile::tempdir().unwrap();
    let config = tiny_config_with("inline", 600, extra);
    assert_eq!(config.agent.haar_finetune, extra.is_empty());
    let straight = dir.path().join("straight");
    train(&config, &options(&straight)).unwrap();
    assert_high_level_columns(
        &std::fs::read_to_string(straight.join("updates.csv")).unwrap(),
        2,
    );
    // Stopped at its first checkpoint (300: every episode, and so every option block, has
    // just ended), then resumed to the end.
    let split = dir.path().join("split");
    let mut first_half = config.clone();
    first_half.run.total_env_steps = 300;
    train(&first_half, &options(&split)).unwrap();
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
    let rows = |p: &std::path::Path, file: &str| {
        let text = std::fs::read_to_string(p.join(file)).unwrap();
        text.lines()
            .filter(|l| l.starts_with("400,") || l.starts_with("600,"))
            .map(|l| {
                // steps_per_sec (column 3 of updates.csv) is wall-clock; compare the rest.
                let mut cols: Vec<&str> = l.split(',').collect();
                if file == "updates.csv" {
                    cols.remove(2);
                }
                cols.join(",")
            })
            .collect::<Vec<_>>()
    };
    for file in ["updates.csv", "eval.csv"] {
        let (a, b) = (rows(&straight, file), rows(&split, file));
        assert!(!a.is_empty(), "{file}");
        assert_eq!(a, b, "{file} after resume differs");
    }
}
