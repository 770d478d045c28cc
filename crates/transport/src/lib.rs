//! Moving transitions from actors to the learner and weights back, behind four
//! transport-agnostic traits with two implementations: [`iceoryx`] (shared memory,
//! zero copy, same host) and [`grpc`] (tonic, across hosts; also carries
//! registration and status for both).
//!
//! The traits are synchronous on purpose: actors step environments and the learner
//! runs tch updates on ordinary threads, and iceoryx2 is a synchronous API. The
//! gRPC implementation bridges to its own tokio runtime internally, so callers never
//! need one. Every receiver validates batches ([`TransitionBatch::validate`]) and
//! counts rejections in shared [`RejectCounters`]; rejected batches never reach the
//! learner.

use std::time::Duration;

pub mod batch;
pub mod bench;
pub mod error;
pub mod grpc;
pub mod iceoryx;
pub mod select;
pub mod weights;

pub use batch::{
    ActorRegistry, EpisodeStats, RejectCounters, RejectKind, RejectReason, Shape, TransitionBatch,
    TransitionRef,
};
pub use error::TransportError;
pub use iob_proto::PROTOCOL_VERSION;
pub use weights::{LayoutEntry, WeightsBlob};

/// Actor side: ships batches to the learner.
pub trait TransitionSender: Send {
    /// Sends one batch. Blocks while the learner is behind (backpressure), up to the
    /// implementation's send timeout; never drops a batch silently.
    fn send(&mut self, batch: &TransitionBatch) -> Result<(), TransportError>;

    /// Waits until every batch sent so far has been delivered (and, where the
    /// transport has acks, accepted), returning the first rejection.
    fn flush(&mut self) -> Result<(), TransportError> {
        Ok(())
    }
}

/// Actor side: follows the learner's weights.
pub trait WeightsReceiver: Send {
    /// The newest weights not returned before, skipping stale versions; `None` when
    /// nothing newer arrived. Never blocks.
    fn latest(&mut self) -> Result<Option<WeightsBlob>, TransportError>;
}

/// Learner side: validated batches from all actors.
pub trait TransitionReceiver: Send {
    /// The next valid batch, or `None` after `timeout` without one. Invalid batches
    /// are counted and skipped, never returned.
    fn recv_timeout(
        &mut self,
        timeout: Duration,
    ) -> Result<Option<TransitionBatch>, TransportError>;
}

/// Learner side: broadcasts weights to every actor.
pub trait WeightsPublisher: Send {
    /// Makes `blob` the latest version; actors that connect later still get it.
    fn publish(&mut self, blob: &WeightsBlob) -> Result<(), TransportError>;

    /// Hands the newest version to actors that subscribed since the last publish,
    /// where the transport needs the publisher's help for that (iceoryx2 delivers
    /// history from the publisher's side). Cheap; call it from the learner loop now
    /// and then.
    fn serve_new_subscribers(&mut self) -> Result<(), TransportError> {
        Ok(())
    }
}
