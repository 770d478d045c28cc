//! Env steps and updates per second over a sliding window, for the learner's status.

use std::time::{Duration, Instant};

/// Env steps and updates per second over the last [`RATE_WINDOW`], for the status line.
/// A sliding window rather than the last interval: batches arrive in bursts (and with
/// `run.evaluator = "inline"` the loop pauses to evaluate), so a short interval often reads
/// 0 steps/s between them.
pub(super) struct Rates {
    /// `(when, env steps, updates)`, oldest first, one sample per [`RATE_SAMPLE`].
    samples: std::collections::VecDeque<(Instant, u64, u64)>,
}

const RATE_WINDOW: Duration = Duration::from_secs(10);
const RATE_SAMPLE: Duration = Duration::from_millis(250);

impl Rates {
    pub(super) fn new(at: Instant, env_steps: u64, updates: u64) -> Self {
        Self {
            samples: [(at, env_steps, updates)].into(),
        }
    }

    pub(super) fn tick(&mut self, env_steps: u64, updates: u64) -> (f64, f64) {
        self.tick_at(Instant::now(), env_steps, updates)
    }

    fn tick_at(&mut self, now: Instant, env_steps: u64, updates: u64) -> (f64, f64) {
        let newest = self.samples.back().map(|s| s.0);
        if newest.is_none_or(|t| now.duration_since(t) >= RATE_SAMPLE) {
            self.samples.push_back((now, env_steps, updates));
        }
        // Keep one sample at or beyond the window's start, so the span covers it.
        while self.samples.len() > 2 && now.duration_since(self.samples[1].0) >= RATE_WINDOW {
            self.samples.pop_front();
        }
        let (t0, e0, u0) = self.samples[0];
        let dt = now.duration_since(t0).as_secs_f64();
        if dt < 0.2 {
            return (0.0, 0.0);
        }
        (
            env_steps.saturating_sub(e0) as f64 / dt,
            updates.saturating_sub(u0) as f64 / dt,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_status_rate_is_smooth_over_bursts_and_pauses() {
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        let mut r = Rates::new(t0, 0, 0);
        // A batch of 100 steps every 2 s: between batches the rate stays near 50/s.
        let mut steps = 0;
        let mut seen = Vec::new();
        for ms in (250..=20_000).step_by(250) {
            if ms % 2000 == 0 {
                steps += 100;
            }
            seen.push(r.tick_at(at(ms), steps, steps / 2).0);
        }
        let late = &seen[seen.len() - 40..];
        assert!(
            late.iter().all(|&v| (40.0..=60.0).contains(&v)),
            "between batches the rate must not drop to 0: {late:?}"
        );
        // After the window passes with no steps at all, it reads 0.
        let idle = (20_250..=32_000)
            .step_by(250)
            .map(|ms| r.tick_at(at(ms), steps, steps / 2).0)
            .last()
            .unwrap();
        assert_eq!(idle, 0.0);
    }
}
