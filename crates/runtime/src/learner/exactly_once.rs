//! Exactly-once ingestion: what replay holds of each actor instance, so resends are dropped.

use std::collections::BTreeMap;

#[cfg(test)]
use iob_transport::Shape;
use iob_transport::TransitionBatch;
use serde::{Deserialize, Serialize};

/// Instances remembered per actor id: more than one, because batches of an actor's
/// previous process may still be queued when its restart (same id) sends its first.
const INSTANCES_PER_ACTOR: usize = 4;

/// The newest stored [`TransitionBatch::seq`] of one actor instance.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
struct SeqMark {
    instance: u64,
    seq: u64,
}

/// Newest stored sequence number per actor id and instance (most recent instance first).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq, Eq)]
#[serde(transparent)]
pub(super) struct Delivered(BTreeMap<String, Vec<SeqMark>>);

impl Delivered {
    /// Whether `batch` is new, remembering it if so. Senders number an instance's batches
    /// upwards and deliver them in order, so a `seq` at or below the newest stored one is
    /// a resend. Unsequenced batches (instance 0) are always new.
    pub(super) fn first_time(&mut self, batch: &TransitionBatch) -> bool {
        if batch.instance == 0 {
            return true;
        }
        let marks = self.0.entry(batch.actor_id.clone()).or_default();
        let position = marks.iter().position(|m| m.instance == batch.instance);
        if let Some(i) = position
            && batch.seq <= marks[i].seq
        {
            return false;
        }
        if let Some(i) = position {
            marks.remove(i);
        }
        marks.insert(
            0,
            SeqMark {
                instance: batch.instance,
                seq: batch.seq,
            },
        );
        marks.truncate(INSTANCES_PER_ACTOR);
        true
    }
}

#[cfg(test)]
pub(super) fn batch(actor: &str, instance: u64, seq: u64) -> TransitionBatch {
    let shape = Shape {
        obs_dim: 1,
        action_dim: 1,
        num_sources: 0,
    };
    let mut b = TransitionBatch::with_capacity(actor, shape, 0, 0);
    (b.instance, b.seq) = (instance, seq);
    b
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resent_batches_are_seen_once_per_actor_instance() {
        let mut d = Delivered::default();
        assert!(d.first_time(&batch("a", 7, 1)));
        assert!(!d.first_time(&batch("a", 7, 1)), "a resend");
        assert!(d.first_time(&batch("a", 7, 2)));
        assert!(!d.first_time(&batch("a", 7, 1)), "older than the newest");
        assert!(d.first_time(&batch("b", 7, 1)), "another actor");
        // A restarted actor (same id, new instance) counts from 1 again; batches of its
        // previous process that were still queued are told apart by their instance.
        assert!(d.first_time(&batch("a", 8, 1)));
        assert!(d.first_time(&batch("a", 7, 3)));
        assert!(!d.first_time(&batch("a", 8, 1)));
        // Unsequenced batches are never duplicates.
        assert!(d.first_time(&batch("a", 0, 0)));
        assert!(d.first_time(&batch("a", 0, 0)));
        // Only the newest few instances per actor are remembered.
        for instance in 100..110 {
            assert!(d.first_time(&batch("a", instance, 1)));
        }
        assert_eq!(d.0["a"].len(), INSTANCES_PER_ACTOR);
    }
}
