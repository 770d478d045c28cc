//! The learner's rate limiter, in the spirit of Reverb's `SampleToInsertRatio`: it keeps
//! gradient updates per environment step at `agent.updates_per_step`, the ratio
//! `iob train` keeps too (Algorithm 2 takes that many updates after every step), however
//! fast the actors and the learner happen to be, by making the faster side wait.
//!
//! Reverb's `samples_per_insert` counts sampled items per inserted item. Here the unit is
//! the update: one update samples a whole batch (`agent.batch_size` transitions), and it is
//! owed per inserted transition (env step), so Reverb's figure for the same run would be
//! `updates_per_step · batch_size`. (`distributed.samples_per_insert` was an earlier key
//! for this same ratio; the config crate still accepts it when it agrees.)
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

use iob_config::RunConfig;
use serde::{Deserialize, Serialize};

/// Decides which side of the learner loop may run.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RateLimiter {
    /// Target updates per counted env step (`agent.updates_per_step`; learner checkpoints
    /// written before the rename call it `samples_per_insert`).
    #[serde(alias = "samples_per_insert")]
    updates_per_step: f64,
    tolerance: f64,
    /// Env steps inserted while the agent was ready to update.
    inserted: u64,
    /// Updates done since counting began.
    updates: u64,
}

impl RateLimiter {
    pub fn new(updates_per_step: f64, tolerance: f64) -> Self {
        Self {
            updates_per_step,
            tolerance,
            inserted: 0,
            updates: 0,
        }
    }

    /// The limiter a run asks for: `agent.updates_per_step` updates per env step, with
    /// `distributed.rate_tolerance` env steps of slack.
    pub fn for_run(config: &RunConfig) -> Self {
        Self::new(
            config.agent.updates_per_step,
            config.distributed.rate_tolerance,
        )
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
        self.updates_per_step * self.inserted as f64 - self.updates as f64
    }

    /// Env steps inserted but not yet matched by updates.
    pub fn lag_steps(&self) -> f64 {
        self.owed_updates() / self.updates_per_step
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

    /// The settings come from the config (as in [`RateLimiter::for_run`]), the counters from
    /// a checkpoint: a resumed run may change the ratio or tolerance.
    pub fn with_settings_of(mut self, config: &RunConfig) -> Self {
        let fresh = Self::for_run(config);
        self.updates_per_step = fresh.updates_per_step;
        self.tolerance = fresh.tolerance;
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(text: &str) -> RunConfig {
        RunConfig::parse(
            &format!("[agent]\nalgorithm = \"sac\"\n{text}"),
            std::path::Path::new("limiter.toml"),
        )
        .unwrap()
    }

    #[test]
    fn the_target_is_agent_updates_per_step() {
        let c = config("updates_per_step = 2.0\n[distributed]\nrate_tolerance = 7.0\n");
        let r = RateLimiter::for_run(&c);
        assert_eq!(r, RateLimiter::new(2.0, 7.0));
        // A config that still spells the ratio the old way, as earlier runs' configs do.
        let old = config("updates_per_step = 0.5\n[distributed]\nsamples_per_insert = 0.5\n");
        assert_eq!(RateLimiter::for_run(&old).updates_per_step, 0.5);
        // On resume the counters are kept and the ratio is the config's.
        let mut counted = RateLimiter::new(1.0, 100.0);
        counted.inserted(10);
        counted.updated();
        let resumed = counted.clone().with_settings_of(&c);
        assert_eq!(resumed.ratio(), counted.ratio());
        assert_eq!(resumed.owed_updates(), 2.0 * 10.0 - 1.0);
        assert_eq!(resumed.tolerance, 7.0);
    }

    #[test]
    fn counters_checkpointed_under_the_old_field_name_still_load() {
        let json = r#"{"samples_per_insert": 1.0, "tolerance": 5.0, "inserted": 4, "updates": 3}"#;
        let r: RateLimiter = serde_json::from_str(json).unwrap();
        assert_eq!(r.owed_updates(), 1.0);
        let again = serde_json::to_string(&r).unwrap();
        assert!(again.contains("\"updates_per_step\""), "{again}");
    }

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
