//! The learner's rate limiter, in the spirit of Reverb's `SampleToInsertRatio`: it keeps
//! gradient updates per environment step at `samples_per_insert` (Algorithm 2 takes
//! `updates_per_step` updates after every step) however fast the actors and the learner
//! happen to be, by making the faster side wait.
//!
//! * Learner ahead (no data owed an update): it may not update, and waits for batches.
//!   Updating past the data would replay the same transitions more often than the
//!   single-process algorithm does.
//! * Learner behind by more than `tolerance` env steps: it stops draining the transport,
//!   whose bounded buffers then block the actors (backpressure), until it has caught up.
//!   (The learner checks before it drains and then takes what the transport has queued,
//!   a few batches per actor, so the lag can exceed the tolerance by that much.)
//!
//! Only steps inserted while the agent is ready to update count (the trainer gives no
//! update credit during the random-action phase or before replay holds a batch either).

use serde::{Deserialize, Serialize};

/// Decides which side of the learner loop may run.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RateLimiter {
    samples_per_insert: f64,
    tolerance: f64,
    /// Env steps inserted while the agent was ready to update.
    inserted: u64,
    /// Updates done since counting began.
    updates: u64,
}

impl RateLimiter {
    pub fn new(samples_per_insert: f64, tolerance: f64) -> Self {
        Self {
            samples_per_insert,
            tolerance,
            inserted: 0,
            updates: 0,
        }
    }

    /// Counts `n` inserted env steps that earn update credit.
    pub fn inserted(&mut self, n: u64) {
        self.inserted += n;
    }

    pub fn updated(&mut self) {
        self.updates += 1;
    }

    /// Updates owed to the data inserted so far (negative: the learner is ahead).
    pub fn owed_updates(&self) -> f64 {
        self.samples_per_insert * self.inserted as f64 - self.updates as f64
    }

    /// Env steps inserted but not yet matched by updates.
    pub fn lag_steps(&self) -> f64 {
        self.owed_updates() / self.samples_per_insert
    }

    /// Whether one more update keeps updates per step at or below the target.
    pub fn can_update(&self) -> bool {
        self.owed_updates() >= 1.0
    }

    /// Whether `n` more env steps keep the learner within `tolerance` steps of the target.
    /// With no update owed it always may, so a batch larger than the tolerance cannot
    /// deadlock the run.
    pub fn can_insert(&self, n: usize) -> bool {
        self.lag_steps() < 1.0 || self.lag_steps() + n as f64 <= self.tolerance
    }

    /// Updates per counted env step achieved so far.
    pub fn ratio(&self) -> f64 {
        if self.inserted == 0 {
            0.0
        } else {
            self.updates as f64 / self.inserted as f64
        }
    }

    /// The settings come from the config, the counters from a checkpoint: a resumed run may
    /// change the ratio or tolerance.
    pub fn with_settings(mut self, samples_per_insert: f64, tolerance: f64) -> Self {
        self.samples_per_insert = samples_per_insert;
        self.tolerance = tolerance;
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn learner_waits_for_data_when_ahead() {
        let mut r = RateLimiter::new(1.0, 100.0);
        assert!(!r.can_update(), "no data, no update");
        r.inserted(3);
        for _ in 0..3 {
            assert!(r.can_update());
            r.updated();
        }
        assert!(!r.can_update(), "one update per step, no more");
        assert_eq!(r.ratio(), 1.0);
    }

    #[test]
    fn actors_wait_when_the_learner_is_behind_by_more_than_the_tolerance() {
        let mut r = RateLimiter::new(1.0, 100.0);
        assert!(r.can_insert(64));
        r.inserted(64);
        assert!(!r.can_insert(64), "64 + 64 > 100 steps of lag");
        assert!(r.can_insert(36));
        for _ in 0..30 {
            r.updated();
        }
        assert!(r.can_insert(64), "34 + 64 <= 100");
    }

    #[test]
    fn a_batch_larger_than_the_tolerance_still_goes_in_when_nothing_is_owed() {
        let r = RateLimiter::new(1.0, 10.0);
        assert!(r.can_insert(64));
    }

    #[test]
    fn fractional_ratios_are_kept_over_time() {
        let mut r = RateLimiter::new(0.25, 1000.0);
        let mut updates = 0;
        for _ in 0..100 {
            r.inserted(1);
            while r.can_update() {
                r.updated();
                updates += 1;
            }
        }
        assert_eq!(updates, 25);
        let mut r = RateLimiter::new(2.0, 1000.0);
        r.inserted(10);
        while r.can_update() {
            r.updated();
        }
        assert_eq!(r.ratio(), 2.0);
        // Lag is measured in env steps: 2 updates owed per step.
        r.inserted(5);
        assert_eq!(r.lag_steps(), 5.0);
    }
}
