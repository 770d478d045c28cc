//! Picks the transitions + weights transport from the run's choice. Registration and
//! status always use gRPC; only the two data paths switch.

use std::sync::Arc;

use crate::grpc::{GrpcActorClient, LearnerEndpoints};
use crate::iceoryx::{
    IceoryxConfig, IceoryxTransitionReceiver, IceoryxTransitionSender, IceoryxWeightsPublisher,
    IceoryxWeightsReceiver,
};
use crate::{
    ActorRegistry, TransitionReceiver, TransitionSender, TransportError, WeightsPublisher,
    WeightsReceiver,
};

/// Which transport carries transitions and weights.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataPath {
    /// Shared memory; every actor on the learner's host.
    Iceoryx2,
    /// The gRPC streams of the learner service.
    Grpc,
}

/// An actor's two data channels.
pub struct ActorChannels {
    pub transitions: Box<dyn TransitionSender>,
    pub weights: Box<dyn WeightsReceiver>,
}

/// The learner's two data channels.
pub struct LearnerChannels {
    pub transitions: Box<dyn TransitionReceiver>,
    pub weights: Box<dyn WeightsPublisher>,
}

/// Opens an actor's channels. `client` is the actor's (already registered) gRPC
/// connection; `iceoryx` is used only for [`DataPath::Iceoryx2`].
pub fn actor_channels(
    path: DataPath,
    client: &GrpcActorClient,
    iceoryx: &IceoryxConfig,
) -> Result<ActorChannels, TransportError> {
    Ok(match path {
        DataPath::Grpc => ActorChannels {
            transitions: Box::new(client.transition_sender()),
            weights: Box::new(client.weights_receiver()),
        },
        DataPath::Iceoryx2 => ActorChannels {
            transitions: Box::new(IceoryxTransitionSender::new(iceoryx)?),
            weights: Box::new(IceoryxWeightsReceiver::new(iceoryx)?),
        },
    })
}

/// Opens the learner's channels. With [`DataPath::Iceoryx2`] the gRPC server still
/// serves Register and Status; its transition receiver and weights publisher are
/// dropped, and the iceoryx2 receiver counts rejections in the same counters that
/// Status reports. `registry` is normally the same object as the server's
/// `LearnerControl`.
pub fn learner_channels(
    path: DataPath,
    endpoints: LearnerEndpoints,
    iceoryx: &IceoryxConfig,
    registry: Arc<dyn ActorRegistry>,
) -> Result<(crate::grpc::GrpcLearnerServer, LearnerChannels), TransportError> {
    let LearnerEndpoints {
        server,
        transitions,
        weights,
        counters,
    } = endpoints;
    let channels = match path {
        DataPath::Grpc => LearnerChannels {
            transitions: Box::new(transitions),
            weights: Box::new(weights),
        },
        DataPath::Iceoryx2 => LearnerChannels {
            transitions: Box::new(IceoryxTransitionReceiver::new(
                iceoryx,
                Some(registry),
                counters,
            )?),
            weights: Box::new(IceoryxWeightsPublisher::new(iceoryx)?),
        },
    };
    Ok((server, channels))
}
