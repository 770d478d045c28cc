//! `run.stop_at_success`: the trainer stops at the first evaluation that reaches it, and
//! trains for the whole budget when no evaluation can (point task, SAC).

mod common;

use iob_config::RunConfig;
use iob_runtime::{TrainOptions, train};

fn config(eval_every: u64, stop: f64) -> RunConfig {
    let text = format!(
        r#"
        [run]
        name = "stop"
        total_env_steps = 6000
        eval_every = {eval_every}
        eval_episodes = 10
        checkpoint_every = 0
        log_every = 500
        threads = 1
        stop_at_success = {stop}
        [env]
        task = "point-reach"
        {agent}
    "#,
        agent = common::POINT_SAC_AGENT
    );
    RunConfig::parse(&text, std::path::Path::new("stop.toml")).unwrap()
}

/// `(env_step, success_rate)` per row of a run's eval.csv.
fn evaluations(run: &std::path::Path) -> Vec<(u64, f64)> {
    let text = std::fs::read_to_string(run.join("eval.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (step, success) = (col("env_step"), col("success_rate"));
    lines
        .map(|l| {
            let v: Vec<&str> = l.split(',').collect();
            (
                v[step].parse::<f64>().unwrap() as u64,
                v[success].parse().unwrap(),
            )
        })
        .collect()
}

#[test]
fn training_stops_at_the_first_evaluation_that_reaches_the_target() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let options = TrainOptions {
        out: Some(out.clone()),
        progress: false,
    };
    let summary = train(&config(250, 0.5), &options).unwrap();
    assert!(summary.stopped_at_success, "{summary:?}");
    assert!(summary.env_steps < 6000, "{summary:?}");
    let evals = evaluations(&out);
    let first = evals.iter().position(|&(_, s)| s >= 0.5).unwrap();
    assert_eq!(
        first,
        evals.len() - 1,
        "no evaluation after the stop: {evals:?}"
    );
    assert_eq!(evals[first].0, summary.env_steps);
    assert_eq!(summary.final_success_rate, Some(evals[first].1));
    assert!(out.join("actor.safetensors").is_file());
    let written: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(written["stopped_at_success"], true);
}

#[test]
fn an_unreachable_target_trains_for_the_whole_budget() {
    // No evaluation before the end of the budget: nothing can stop the run early.
    let dir = tempfile::tempdir().unwrap();
    let mut c = config(1_000_000, 0.01);
    c.run.total_env_steps = 1500;
    let summary = train(
        &c,
        &TrainOptions {
            out: Some(dir.path().join("run")),
            progress: false,
        },
    )
    .unwrap();
    assert_eq!(summary.env_steps, 1500);
    assert!(!summary.stopped_at_success, "{summary:?}");
}
