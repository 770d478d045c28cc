//! Shared helpers for the runtime's learner tests: transition batches and waiting for a
//! learner started in the test process.

#![allow(dead_code)]

use std::path::Path;
use std::time::{Duration, Instant};

use iob_transport::{Shape, TransitionBatch, TransitionRef};

/// The `[agent]` section of the small point-task SAC runs of the trainer tests
/// (`evaluator.rs`, `stop_at_success.rs`): fast, and it reaches success within a few
/// thousand steps.
pub const POINT_SAC_AGENT: &str = r#"
[agent]
algorithm = "sac"
actor_hidden = [64, 64]
critic_hidden = [64, 64]
critics = 2
batch_size = 128
random_steps = 500
replay_capacity = 10_000
"#;

/// Transitions per test batch.
pub const BATCH: usize = 50;

/// A well-formed batch of [`BATCH`] transitions from `actor` (the last one truncated).
pub fn batch(actor: &str, shape: Shape) -> TransitionBatch {
    let mut b = TransitionBatch::with_capacity(actor, shape, 0, BATCH);
    let obs = vec![0.1f32; shape.obs_dim];
    let action = vec![0.0f32; shape.action_dim];
    let src = vec![0.0f32; shape.num_sources * shape.action_dim];
    for i in 0..BATCH {
        b.push(&TransitionRef {
            obs: &obs,
            action: &action,
            reward: -1.0,
            next_obs: &obs,
            terminated: false,
            truncated: i == BATCH - 1,
            source_mean: &src,
            source_log_std: &src,
        });
    }
    b
}

/// The address a learner writes into its run folder once it serves (30 s at most).
pub fn wait_for_addr(run: &Path) -> String {
    let start = Instant::now();
    loop {
        if let Ok(a) = std::fs::read_to_string(run.join("learner.addr")) {
            return a;
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the learner did not start"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}
