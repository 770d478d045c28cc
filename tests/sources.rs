//! `iob sources distill / eval / train` with the real binary, on tiny budgets.

use std::path::Path;
use std::process::Command;

use iob_agent::checkpoint::load_actor;
use iob_agent::mean_log_likelihood;
use iob_agent::nets::Actor;
use iob_agent::rng::rng_for;
use iob_config::RunConfig;
use iob_metaworld::{ACTION_DIM, OBS_DIM};
use iob_runtime::sources_zoo::collect;
use serde_json::Value;

fn iob() -> Command {
    Command::new(env!("CARGO_BIN_EXE_iob"))
}

fn run_json(cmd: &mut Command) -> Value {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn keys(v: &Value) -> Vec<String> {
    let mut k: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
    k.sort();
    k
}

#[test]
fn a_distilled_push_source_loads_as_a_checkpoint_and_fits_the_expert_better() {
    let dir = tempfile::tempdir().unwrap();
    let weights = dir.path().join("push-v3.safetensors");
    let out = iob()
        .args(["sources", "distill", "--task", "push-v3", "--episodes", "2"])
        .args(["--epochs", "20", "--hidden", "32", "--eval-episodes", "1"])
        .arg("--out")
        .arg(&weights)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let record: Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("push-v3.json")).unwrap()).unwrap();
    assert_eq!(record["task"], "push-v3");
    assert_eq!(record["kind"], "distilled");
    assert_eq!(record["steps_collected"], 1000, "two 500-step episodes");
    for key in [
        "episodes",
        "noise",
        "epochs",
        "wall_seconds",
        "success_rate",
    ] {
        assert!(record[key].is_number(), "{key} in {record}");
    }
    assert_eq!(
        record["mean_sigma_per_dim"].as_array().unwrap().len(),
        ACTION_DIM
    );
    let sigma = record["mean_sigma"].as_f64().unwrap();
    assert!(
        (0.05..7.4).contains(&sigma),
        "σ within the actor's bounds: {sigma}"
    );

    // It loads the way a `kind = "checkpoint"` source does.
    let config = RunConfig::parse(
        &format!(
            "[agent]\nalgorithm = \"iob\"\n[env]\ntask = \"push-v3\"\n[[sources]]\nkind = \"checkpoint\"\npath = {:?}\n",
            weights.to_str().unwrap()
        ),
        Path::new("test.toml"),
    )
    .unwrap();
    let sources = iob_runtime::make_sources(&config, OBS_DIM, ACTION_DIM).unwrap();
    assert_eq!(sources[0].name(), "push-v3");

    // On fresh episodes of the expert (other seeds than the training data), the distilled
    // actor gives the executed actions a higher likelihood than the same net untrained.
    let cpu = iob_agent::parse_device("cpu").unwrap();
    let held_out = collect("push-v3", 1, 0.1, 77).unwrap();
    let clip = record["clip"].as_f64().unwrap();
    let trained = load_actor(&weights, OBS_DIM, ACTION_DIM, cpu).unwrap();
    let untrained = Actor::new(
        OBS_DIM,
        ACTION_DIM,
        &[32],
        (0.05f64.ln(), 2.0),
        &mut rng_for(0, 0),
        cpu,
    );
    let after = mean_log_likelihood(&trained, &held_out, clip, cpu).unwrap();
    let before = mean_log_likelihood(&untrained, &held_out, clip, cpu).unwrap();
    assert!(
        after > before + 1.0,
        "held-out log-likelihood {before} -> {after}"
    );

    // `sources eval` runs the file: exactly the documented keys.
    let eval = run_json(
        iob()
            .args([
                "sources",
                "eval",
                "--task",
                "push-v3",
                "--episodes",
                "1",
                "--json",
            ])
            .arg("--source")
            .arg(&weights),
    );
    assert_eq!(
        keys(&eval),
        ["episodes", "mean_return", "source", "success_rate", "task"]
    );
    assert_eq!(eval["source"], weights.to_str().unwrap());
    assert_eq!(eval["episodes"], 1);
}

#[test]
fn scripted_eval_is_env_rollouts_figure() {
    let args = [
        "--task",
        "push-back-v3",
        "--episodes",
        "2",
        "--seed",
        "4",
        "--json",
    ];
    let eval = run_json(
        iob()
            .args(["sources", "eval", "--source", "scripted:pick-place-v3"])
            .args(args),
    );
    let rollout = run_json(
        iob()
            .args(["env", "rollout", "--policy-task", "pick-place-v3"])
            .args(args),
    );
    assert_eq!(eval["source"], "scripted:pick-place-v3");
    assert_eq!(eval["task"], "push-back-v3");
    assert_eq!(eval["success_rate"], rollout["success_rate"]);
    assert_eq!(eval["mean_return"], rollout["mean_return"]);

    let out = iob()
        .args(["sources", "eval", "--source", "missing.safetensors"])
        .args(args)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("missing.safetensors"), "{err}");
}

#[test]
fn sac_training_of_a_source_stops_at_the_target_and_exports_it() {
    let dir = tempfile::tempdir().unwrap();
    // configs/point.toml with one intra-op thread (tests run side by side) and a tighter
    // evaluation cadence.
    let point =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/point.toml"))
            .unwrap();
    let mut base = RunConfig::parse(&point, Path::new("point.toml")).unwrap();
    base.run.threads = 1;
    base.run.eval_every = 250;
    let config = dir.path().join("point.toml");
    std::fs::write(&config, base.to_toml()).unwrap();
    let out = iob()
        .current_dir(dir.path())
        .args(["sources", "train", "--task", "point-reach", "--no-progress"])
        .args([
            "--target-success",
            "0.5",
            "--max-steps",
            "6000",
            "--eval-episodes",
            "10",
        ])
        .arg("--config")
        .arg(&config)
        .args(["--out", "zoo/point.safetensors"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let record: Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("zoo/point.json")).unwrap()).unwrap();
    assert_eq!(record["kind"], "sac");
    assert_eq!(record["reached_target"], true);
    assert!(record["success_rate"].as_f64().unwrap() >= 0.5, "{record}");
    let steps = record["steps"].as_u64().unwrap();
    assert!(steps < 6000, "stopped early: {record}");
    let run_dir = dir.path().join(record["run_dir"].as_str().unwrap());
    let summary: Value =
        serde_json::from_slice(&std::fs::read(run_dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["stopped_at_success"], true);
    assert_eq!(summary["env_steps"], steps);
    let cpu = iob_agent::parse_device("cpu").unwrap();
    load_actor(&dir.path().join("zoo/point.safetensors"), 4, 2, cpu).unwrap();
}
