//! The weights broadcaster: the learner's newest weights to every actor, over the run's transport.

use anyhow::{Context, Result};
use iob_agent::Weights;
use iob_transport::{LayoutEntry, WeightsBlob, WeightsPublisher};

/// The weights broadcaster (Reverb's "variable source"): the newest weights to every
/// actor, over the run's transport.
pub struct WeightsBroadcaster {
    pub(super) publisher: Box<dyn WeightsPublisher>,
}

impl WeightsBroadcaster {
    /// Publishes `weights` as version `version`.
    pub(super) fn publish(&mut self, weights: &Weights, version: u64) -> Result<()> {
        let blob = WeightsBlob {
            version,
            layout: weights
                .layout
                .iter()
                .map(|e| LayoutEntry {
                    name: e.name.clone(),
                    shape: e.shape.clone(),
                })
                .collect(),
            data: weights.data.clone(),
        };
        self.publisher
            .publish(&blob)
            .with_context(|| format!("cannot broadcast weights version {version}"))
    }

    /// Hands the newest version to actors that subscribed since (iceoryx2 needs this).
    pub(super) fn tick(&mut self) {
        if let Err(e) = self.publisher.serve_new_subscribers() {
            tracing::warn!(error = %e, "weights broadcaster: cannot serve new subscribers");
        }
    }
}
