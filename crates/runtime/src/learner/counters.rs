//! The learner's counters, saved beside each checkpoint so that `--resume` continues them.

use std::path::Path;

use anyhow::Result;
use serde::{Deserialize, Serialize};

use super::exactly_once::Delivered;
use crate::metrics::EvalRecord;
use crate::rate_limiter::RateLimiter;
use crate::run_dir::read_checkpoint_state;
use crate::run_end::Counters;

/// The learner's counters, saved beside each checkpoint.
pub const LEARNER_STATE: &str = "learner.json";

/// The learner's counters, part of a checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub(super) struct LearnerCounters {
    pub(super) env_steps: u64,
    pub(super) updates: u64,
    pub(super) episodes: u64,
    pub(super) weights_version: u64,
    pub(super) limiter: RateLimiter,
    #[serde(flatten)]
    pub(super) eval: EvalRecord,
    /// What replay already holds of each actor, so that a batch sent again (its ack was
    /// lost) is dropped, by this process or by one resumed from the checkpoint.
    #[serde(default)]
    pub(super) delivered: Delivered,
    #[serde(default)]
    pub(super) duplicates_dropped: u64,
}

impl Counters for LearnerCounters {
    fn eval_record(&mut self) -> &mut EvalRecord {
        &mut self.eval
    }
}

/// The counters that belong to the agent checkpoint just loaded from `dir`, which was
/// taken at env step `env_steps` after `updates` updates.
pub(super) fn read_counters(dir: &Path, env_steps: u64, updates: u64) -> Result<LearnerCounters> {
    read_checkpoint_state(dir, LEARNER_STATE, |c: &LearnerCounters| {
        anyhow::ensure!(
            c.env_steps == env_steps && c.updates == updates,
            "step {}, update {} there, but step {env_steps}, update {updates} in the checkpoint",
            c.env_steps,
            c.updates,
        );
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::super::exactly_once::batch;
    use super::*;

    #[test]
    fn a_checkpoint_cut_short_resumes_with_the_counters_it_had_yet_to_move() {
        // The pair read back belongs to an agent checkpoint taken at step 0, update 0.
        let counters = |env_steps| LearnerCounters {
            env_steps,
            updates: 0,
            episodes: 0,
            weights_version: 1,
            limiter: RateLimiter::new(1.0, 0.1),
            eval: EvalRecord::default(),
            delivered: Delivered::default(),
            duplicates_dropped: 0,
        };
        let dir = tempfile::tempdir().unwrap();
        let write = |name: &str, c: &LearnerCounters| {
            std::fs::write(dir.path().join(name), serde_json::to_vec(c).unwrap()).unwrap()
        };
        // The old pair's counters beside the new agent checkpoint: refused.
        write(LEARNER_STATE, &counters(500));
        let err = read_counters(dir.path(), 0, 0).unwrap_err();
        assert!(format!("{err:#}").contains("does not belong"), "{err:#}");
        // With the new counters not yet moved into place: those.
        write("learner.next.json", &counters(0));
        assert_eq!(read_counters(dir.path(), 0, 0).unwrap(), counters(0));
    }

    #[test]
    fn counters_keep_what_was_delivered_across_a_checkpoint() {
        let mut counters = LearnerCounters {
            env_steps: 5,
            updates: 1,
            episodes: 0,
            weights_version: 2,
            limiter: RateLimiter::new(1.0, 0.1),
            eval: EvalRecord::default(),
            delivered: Delivered::default(),
            duplicates_dropped: 3,
        };
        assert!(counters.delivered.first_time(&batch("actor-0", 9, 4)));
        let json = serde_json::to_string(&counters).unwrap();
        let mut back: LearnerCounters = serde_json::from_str(&json).unwrap();
        assert_eq!(back, counters);
        assert!(!back.delivered.first_time(&batch("actor-0", 9, 4)));
        // Counters written before deduplication existed still load.
        let mut old: serde_json::Value = serde_json::from_str(&json).unwrap();
        let map = old.as_object_mut().unwrap();
        map.remove("delivered");
        map.remove("duplicates_dropped");
        let old: LearnerCounters = serde_json::from_value(old).unwrap();
        assert_eq!(old.delivered, Delivered::default());
        assert_eq!(old.duplicates_dropped, 0);
    }
}
