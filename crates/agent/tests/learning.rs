//! Learning on PointReach: SAC solves it; IOB with a good source solves it faster.

mod common;

use common::{agent, small_cfg};
use iob_agent::run_loop::{LoopOptions, run_loop};
use iob_config::Algorithm;
use iob_env::PointReach;

fn steps_to_solve(algorithm: Algorithm, seed: u64, budget: u64) -> (Option<u64>, u64) {
    let cfg = small_cfg(algorithm);
    let mut a = agent(&cfg, seed);
    let mut env = PointReach::new(seed);
    let mut eval_env = PointReach::new(1000 + seed);
    let opts = LoopOptions {
        env_steps: budget,
        eval_every: 250,
        eval_episodes: 10,
        stop_at_success: Some(0.9),
    };
    let r = run_loop(&mut a, &mut env, &mut eval_env, &opts).unwrap();
    eprintln!(
        "{algorithm:?} seed {seed}: solved at {:?}, evals {:?}",
        r.solved_at,
        r.evals
            .iter()
            .map(|(t, e)| (t, e.success_rate))
            .collect::<Vec<_>>()
    );
    (r.solved_at, r.guided_steps)
}

#[test]
fn probe_sac() {
    let t = std::time::Instant::now();
    let (s, _) = steps_to_solve(Algorithm::Sac, 0, 6000);
    eprintln!("{s:?} {:?}", t.elapsed());
}
#[test]
fn probe_iob() {
    let t = std::time::Instant::now();
    let (i, g) = steps_to_solve(Algorithm::Iob, 0, 6000);
    eprintln!("{i:?} {g} {:?}", t.elapsed());
}
