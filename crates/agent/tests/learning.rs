//! Learning on PointReach: SAC solves it; IOB with a good source solves it in fewer steps.

mod common;

use common::{agent, small_cfg};
use iob_agent::run_loop::{LoopOptions, run_loop};
use iob_config::Algorithm;
use iob_env::PointReach;

const BUDGET: u64 = 3000;
const SEEDS: [u64; 6] = [0, 1, 2, 3, 4, 5];
/// IOB must learn in at most this fraction of SAC's steps (summed over the seeds).
const MARGIN: f64 = 0.75;

/// Environment steps until the deterministic policy succeeds on 90% of 10 evaluation
/// episodes (evaluated every 125 steps); `BUDGET` if it never does.
fn steps_to_solve(algorithm: Algorithm, seed: u64) -> (u64, f64) {
    let mut cfg = small_cfg(algorithm);
    // The constant β_s of Table 1: the state-dependent form (the default) learned in 77% of
    // SAC's steps here against 64% for this one (docs/transfer.md).
    cfg.beta_mode = iob_config::BetaMode::Constant;
    let mut a = agent(&cfg, seed);
    let mut env = PointReach::new(seed);
    let mut eval_env = PointReach::new(1000 + seed);
    let opts = LoopOptions {
        env_steps: BUDGET,
        eval_every: 125,
        eval_episodes: 10,
        stop_at_success: Some(0.9),
    };
    let r = run_loop(&mut a, &mut env, &mut eval_env, &opts).unwrap();
    let guided = r.guided_steps as f64 / r.env_steps as f64;
    eprintln!(
        "{algorithm:?} seed {seed}: solved at {:?}; success per eval {:?}; guided {guided:.3}",
        r.solved_at,
        r.evals
            .iter()
            .map(|(_, e)| e.success_rate)
            .collect::<Vec<_>>()
    );
    (r.solved_at.unwrap_or(BUDGET), guided)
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
    let random = small_cfg(Algorithm::Sac).random_steps;
    let learning = |steps: &[u64]| steps.iter().map(|s| s - random).sum::<u64>() as f64;
    let (sac_total, iob_total) = (learning(&sac), learning(&iob));
    eprintln!(
        "IOB learned in {:.0}% of SAC's steps after the {random} random ones",
        100.0 * iob_total / sac_total
    );
    assert!(
        iob_total <= MARGIN * sac_total,
        "IOB took {iob:?} steps vs SAC {sac:?}: it learned in {:.0}% of SAC's steps after \
         the {random} random ones; the margin is {:.0}%",
        100.0 * iob_total / sac_total,
        100.0 * MARGIN
    );
    // Behavior-π acted from the guidance at about ε = 0.2 once the random phase was over.
    for (alg, (_, guided)) in &results {
        if *alg == Algorithm::Iob {
            assert!(*guided > 0.05 && *guided < 0.2, "guided fraction {guided}");
        }
    }
}
