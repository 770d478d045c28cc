//! Learning on PointReach through `iob train`'s own loop ([`train`] with a TOML
//! [`RunConfig`]): SAC solves it, and IOB with the scripted oracle as its source solves it
//! in fewer steps.

use std::path::Path;

use iob_config::{Algorithm, RunConfig};
use iob_runtime::{TrainOptions, train};

const BUDGET: u64 = 3000;
const RANDOM_STEPS: u64 = 500;
const SEEDS: [u64; 6] = [0, 1, 2, 3, 4, 5];
/// IOB must learn in at most this fraction of SAC's steps (summed over the seeds).
const MARGIN: f64 = 0.75;

/// 2x64 networks, batch 128, K = 4: a few milliseconds per update on one core. Faster than
/// the paper's 3e-4 / 1.0 / one update per step, so that small nets learn in about a
/// thousand environment steps; log-std in [-5, 2] starts the policy at std e^-1.5 rather
/// than e^-9. The constant β_s of Table 1 (the state-dependent default learns a little
/// slower here, docs/transfer.md). IOB's one source is the straight-to-the-goal oracle.
fn config(algorithm: Algorithm, seed: u64) -> RunConfig {
    let (name, sources) = match algorithm {
        Algorithm::Sac => ("sac", ""),
        Algorithm::Iob => (
            "iob",
            "[[sources]]\nkind = \"scripted\"\ntask = \"point-reach\"\nsigma = 0.3\n",
        ),
        other => panic!("no configuration for {other:?}"),
    };
    let text = format!(
        r#"
        [run]
        name = "learning-{name}-{seed}"
        seed = {seed}
        total_env_steps = {BUDGET}
        eval_every = 125
        eval_episodes = 10
        stop_at_success = 0.9
        checkpoint_every = 0
        log_every = 125
        threads = 1
        [env]
        task = "point-reach"
        [agent]
        algorithm = "{name}"
        actor_hidden = [64, 64]
        critic_hidden = [64, 64]
        critics = 4
        batch_size = 128
        guidance_start = 0
        random_steps = {RANDOM_STEPS}
        replay_capacity = 50_000
        learning_rate = 1e-3
        init_alpha = 0.1
        updates_per_step = 4.0
        log_std_min = -5.0
        beta_mode = "constant"
        {sources}
    "#
    );
    RunConfig::parse(&text, Path::new("learning.toml")).unwrap()
}

/// The rows of a run's CSV file, as `(header, rows)`.
fn csv(path: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(path).unwrap();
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

fn column(header: &[String], name: &str) -> usize {
    header.iter().position(|h| h == name).unwrap()
}

/// Environment steps until the deterministic policy succeeds on 90% of 10 evaluation
/// episodes (evaluated every 125 steps); `BUDGET` if it never does before it. Also the
/// fraction of the steps after the random phase at which Behavior-π acted from the guidance
/// policy.
fn steps_to_solve(algorithm: Algorithm, seed: u64) -> (u64, f64) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let options = TrainOptions {
        out: Some(out.clone()),
        progress: false,
    };
    let summary = train(&config(algorithm, seed), &options).unwrap();
    let (header, evals) = csv(&out.join("eval.csv"));
    let (step, success) = (column(&header, "env_step"), column(&header, "success_rate"));
    let solved_at = evals
        .iter()
        .find(|e| e[success] >= 0.9)
        .map(|e| e[step] as u64);
    // The trainer stops at the first evaluation that reaches `run.stop_at_success`, unless
    // that is the last one of the budget.
    let stopped = solved_at.filter(|&s| s < BUDGET);
    assert_eq!(summary.stopped_at_success, stopped.is_some(), "{summary:?}");
    if let Some(s) = stopped {
        assert_eq!(summary.env_steps, s, "{summary:?}");
    }
    // Each updates.csv row covers the 125 steps up to its own (log_every = eval_every).
    let (header, updates) = csv(&out.join("updates.csv"));
    let (step, fraction) = (
        column(&header, "env_step"),
        column(&header, "behavior_guided_fraction"),
    );
    let after_random: Vec<f64> = updates
        .iter()
        .filter(|r| r[step] as u64 > RANDOM_STEPS)
        .map(|r| r[fraction])
        .collect();
    let guided = after_random.iter().sum::<f64>() / after_random.len().max(1) as f64;
    eprintln!(
        "{algorithm:?} seed {seed}: solved at {solved_at:?}; success per eval {:?}; guided {guided:.3}",
        evals.iter().map(|e| e[success]).collect::<Vec<_>>()
    );
    (solved_at.unwrap_or(BUDGET), guided)
}

#[test]
fn sac_solves_point_reach_and_iob_with_an_oracle_source_solves_it_in_fewer_steps() {
    // Every (algorithm, seed) run on its own thread; each uses one intra-op thread.
    let runs: Vec<_> = [Algorithm::Sac, Algorithm::Iob]
        .into_iter()
        .flat_map(|alg| SEEDS.map(|seed| (alg, seed)))
        .map(|(alg, seed)| std::thread::spawn(move || (alg, steps_to_solve(alg, seed))))
        .collect();
    let results: Vec<(Algorithm, (u64, f64))> =
        runs.into_iter().map(|h| h.join().unwrap()).collect();
    let steps = |alg| {
        results
            .iter()
            .filter(|r| r.0 == alg)
            .map(|r| r.1.0)
            .collect::<Vec<_>>()
    };
    let (sac, iob) = (steps(Algorithm::Sac), steps(Algorithm::Iob));
    eprintln!("steps to solve: SAC {sac:?}, IOB {iob:?}");
    assert!(
        sac.iter().all(|&s| s < BUDGET),
        "SAC must solve PointReach within {BUDGET} steps on every seed: {sac:?}"
    );
    assert!(
        iob.iter().all(|&s| s < BUDGET),
        "IOB did not solve PointReach on every seed: {iob:?}"
    );
    // The margin, on the steps after the random phase (which both spend alike): IOB learns
    // in at most MARGIN of SAC's steps, summed over the seeds.
    let learning = |steps: &[u64]| {
        steps
            .iter()
            .map(|s| s.saturating_sub(RANDOM_STEPS))
            .sum::<u64>() as f64
    };
    let (sac_total, iob_total) = (learning(&sac), learning(&iob));
    eprintln!(
        "IOB learned in {:.0}% of SAC's steps after the {RANDOM_STEPS} random ones",
        100.0 * iob_total / sac_total
    );
    assert!(
        iob_total <= MARGIN * sac_total,
        "IOB took {iob:?} steps vs SAC {sac:?}: it learned in {:.0}% of SAC's steps after \
         the {RANDOM_STEPS} random ones; the margin is {:.0}%",
        100.0 * iob_total / sac_total,
        100.0 * MARGIN
    );
    // Behavior-π acted from the guidance at about ε = 0.2 once the random phase was over
    // (SAC never).
    for (alg, (_, guided)) in &results {
        match alg {
            Algorithm::Iob => assert!(*guided > 0.1 && *guided < 0.3, "guided fraction {guided}"),
            _ => assert_eq!(*guided, 0.0, "{alg:?} acted from a guidance policy"),
        }
    }
}
