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

/// `iob train --config CONFIG --out RUN`, which must succeed.
fn train(config: &Path, run: &Path) {
    let out = iob()
        .args(["train", "--no-progress", "--config"])
        .arg(config)
        .arg("--out")
        .arg(run)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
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

#[test]
fn the_probe_scores_every_candidate_where_each_acts_with_a_runs_critics() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("probe.toml");
    std::fs::write(
        &config,
        r#"
[run]
name = "probe"
total_env_steps = 1200
eval_every = 600
eval_episodes = 2
checkpoint_every = 400
threads = 1
[env]
task = "point-reach"
[agent]
algorithm = "iob"
actor_hidden = [16, 16]
critic_hidden = [16, 16]
critics = 2
batch_size = 32
random_steps = 200
guidance_start = 300
replay_capacity = 5000
[[sources]]
kind = "scripted"
task = "point-reach"
sigma = 0.3
[[sources]]
kind = "random"
"#,
    )
    .unwrap();
    let run = dir.path().join("run");
    train(&config, &run);
    let probe = |seed: &str| {
        run_json(
            iob()
                .args([
                    "sources",
                    "probe",
                    "--episodes",
                    "2",
                    "--seed",
                    seed,
                    "--json",
                    "--run",
                ])
                .arg(&run),
        )
    };
    let v = probe("3");
    assert_eq!(
        keys(&v),
        [
            "algorithm",
            "alpha",
            "candidates",
            "env_step",
            "guidance_margin",
            "rollouts",
            "run_dir",
            "target_critics",
            "task"
        ]
    );
    assert_eq!(v["env_step"], 1200);
    assert_eq!(
        v["guidance_margin"], 0.0,
        "eq. 6's argmax unless the run sets a margin"
    );
    let candidates: Vec<&str> = v["candidates"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_str().unwrap())
        .collect();
    assert_eq!(candidates, ["point-reach", "random", "target"]);
    let rollouts = v["rollouts"].as_array().unwrap();
    assert_eq!(rollouts.len(), 3, "every candidate acts");
    // The point task's script reaches its goal; the random source's deterministic action
    // (tanh of a zero mean) stands still.
    assert_eq!(rollouts[0]["success_rate"], 1.0, "{v}");
    assert_eq!(rollouts[1]["success_rate"], 0.0, "{v}");
    for r in rollouts {
        let wins = r["wins"].as_object().unwrap();
        let total: f64 = wins.values().map(|x| x.as_f64().unwrap()).sum();
        assert!((total - 1.0).abs() < 1e-9, "shares of every state: {r}");
        assert_eq!(r["advantage_over_target"]["target"], 0.0);
        assert_eq!(r["mean_q_over_target"]["target"], 0.0);
        assert_eq!(r["mean_q_over_target"].as_object().unwrap().len(), 3);
        // A candidate that wins every state scores above the target policy on average.
        for (name, share) in wins {
            if share.as_f64().unwrap() == 1.0 && name != "target" {
                assert!(
                    r["advantage_over_target"][name].as_f64().unwrap() > 0.0,
                    "{r}"
                );
            }
        }
    }
    assert!(rollouts[0]["wins_until_success"].as_object().unwrap().len() == 3);
    // The Monte-Carlo check replays the script's successful episodes (3 states each).
    let check = &rollouts[0]["one_step"];
    assert!(check["states"].as_u64().unwrap() >= 2, "{check}");
    for key in [
        "return_gap",
        "critic_gap",
        "critic_mean_gap",
        "source_return",
        "target_return",
    ] {
        assert!(check[key].as_f64().unwrap().is_finite(), "{check}");
    }
    assert!(
        rollouts[1]["one_step"].is_null(),
        "no success, nothing to check"
    );
    assert!(
        rollouts[2]["one_step"].is_null(),
        "the target policy is checked per source instead"
    );
    // At the target policy's own states every source is checked (3 states of each of the
    // 2 episodes, fewer when an episode is shorter); following the script from there
    // reaches the goal, the random source's zero action stands still: reward −distance.
    let by_source = rollouts[2]["one_step_by_source"].as_object().unwrap();
    assert_eq!(
        by_source.keys().collect::<Vec<_>>(),
        ["point-reach", "random"]
    );
    for check in by_source.values() {
        let states = check["states"].as_u64().unwrap();
        assert!((2..=6).contains(&states), "{check}");
        assert!(check["return_gap"].as_f64().unwrap().is_finite(), "{check}");
        assert!(check["critic_gap"].as_f64().unwrap().is_finite(), "{check}");
    }
    assert!(
        by_source["point-reach"]["source_return"].as_f64().unwrap()
            > by_source["random"]["source_return"].as_f64().unwrap(),
        "{by_source:?}"
    );
    assert_eq!(
        by_source["point-reach"]["target_return"], by_source["random"]["target_return"],
        "one target policy throughout, at the same states"
    );
    for r in &rollouts[..2] {
        assert!(
            r["one_step_by_source"].as_object().unwrap().is_empty(),
            "{r}"
        );
    }
    assert!(
        rollouts[1]["wins_until_success"]
            .as_object()
            .unwrap()
            .is_empty()
    );
    assert_eq!(probe("3"), v, "the same seed probes alike");
    let lagged = run_json(
        iob()
            .args(["sources", "probe", "--episodes", "2", "--seed", "3"])
            .args(["--target-critics", "--json", "--run"])
            .arg(&run),
    );
    assert_eq!(lagged["target_critics"], true);
    assert_eq!(
        lagged["rollouts"][0]["success_rate"], 1.0,
        "the same episodes"
    );
    assert_ne!(
        lagged["rollouts"][0]["q_over_target"], v["rollouts"][0]["q_over_target"],
        "other critics, other scores"
    );

    // A SAC run has no guidance to probe.
    let sac = dir.path().join("sac.toml");
    let text = std::fs::read_to_string(&config).unwrap();
    let without_sources = &text[..text.find("[[sources]]").unwrap()];
    std::fs::write(&sac, without_sources.replace("\"iob\"", "\"sac\"")).unwrap();
    let sac_run = dir.path().join("sac-run");
    train(&sac, &sac_run);
    let out = iob()
        .args(["sources", "probe", "--run"])
        .arg(&sac_run)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("only IOB and CUP runs"), "{err}");
}
