//! `run.evaluator`: evaluations on the evaluator thread give the run that inline
//! evaluations give, byte for byte (point task, SAC), with and without
//! `run.stop_at_success`.

mod common;

use std::path::Path;

use iob_config::{EvaluatorMode, RunConfig};
use iob_runtime::{TrainOptions, TrainSummary, train};

fn config(evaluator: EvaluatorMode, stop_at_success: Option<f64>) -> RunConfig {
    let text = r#"
        [run]
        name = "evaluator"
        total_env_steps = 4000
        eval_every = 250
        eval_episodes = 5
        checkpoint_every = 1000
        log_every = 500
        threads = 1
        [env]
        task = "point-reach"
        envs_per_actor = 2
    "#;
    let text = format!("{text}{}", common::POINT_SAC_AGENT);
    let mut c = RunConfig::parse(&text, Path::new("evaluator.toml")).unwrap();
    c.run.evaluator = evaluator;
    c.run.stop_at_success = stop_at_success;
    c
}

/// Trains `config` into `dir/name`.
fn run(config: &RunConfig, dir: &Path, name: &str) -> (TrainSummary, std::path::PathBuf) {
    let out = dir.join(name);
    let summary = train(
        config,
        &TrainOptions {
            out: Some(out.clone()),
            progress: false,
        },
    )
    .unwrap();
    (summary, out)
}

/// Runs `config` with either evaluator and checks that they agree on everything that does
/// not depend on the clock; returns the thread run's summary and eval.csv.
fn both_agree(stop_at_success: Option<f64>) -> (TrainSummary, String) {
    let dir = tempfile::tempdir().unwrap();
    let (inline, a) = run(
        &config(EvaluatorMode::Inline, stop_at_success),
        dir.path(),
        "inline",
    );
    let (thread, b) = run(
        &config(EvaluatorMode::Thread, stop_at_success),
        dir.path(),
        "thread",
    );
    let read = |run: &Path, file: &str| std::fs::read(run.join(file)).unwrap();
    let eval_csv = String::from_utf8(read(&b, "eval.csv")).unwrap();
    assert!(
        read(&a, "eval.csv") == eval_csv.as_bytes(),
        "eval.csv differs:\n{}\n{eval_csv}",
        String::from_utf8_lossy(&read(&a, "eval.csv"))
    );
    for file in ["actor.safetensors", "checkpoints/trainer.json"] {
        assert!(read(&a, file) == read(&b, file), "{file} differs");
    }
    let figures = |s: &TrainSummary| {
        (
            s.env_steps,
            s.updates,
            s.first_success_step,
            s.best_success_rate,
            s.final_success_rate,
            s.final_mean_return,
            s.stopped_at_success,
        )
    };
    assert_eq!(figures(&inline), figures(&thread));
    (thread, eval_csv)
}

#[test]
fn the_evaluator_thread_gives_the_run_inline_evaluation_gives() {
    let (summary, eval_csv) = both_agree(None);
    assert_eq!(summary.env_steps, 4000);
    assert_eq!(eval_csv.lines().count(), 1 + 16, "{eval_csv}");
    assert!(
        summary.best_success_rate.is_some_and(|s| s > 0.0),
        "{summary:?}"
    );
}

#[test]
fn with_stop_at_success_both_stop_at_the_same_evaluation() {
    let (summary, eval_csv) = both_agree(Some(0.2));
    assert!(summary.stopped_at_success, "{summary:?}");
    let last = eval_csv.lines().last().unwrap();
    assert!(
        last.starts_with(&format!("{},", summary.env_steps)),
        "{eval_csv}"
    );
}
