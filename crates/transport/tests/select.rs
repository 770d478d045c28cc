//! With the iceoryx2 data path, registration and status still go over gRPC, and
//! iceoryx2 rejections show up in the gRPC Status.

use std::collections::HashSet;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use iob_proto::v1;
use iob_transport::bench::synthetic_batch;
use iob_transport::grpc::{
    ActorInfo, GrpcActorClient, GrpcClientConfig, GrpcLearnerServer, GrpcServerConfig,
    LearnerControl,
};
use iob_transport::iceoryx::{IceoryxConfig, IceoryxTransitionSender};
use iob_transport::select::{DataPath, actor_channels, learner_channels};
use iob_transport::{ActorRegistry, LayoutEntry, Shape, TransitionSender, WeightsBlob};

const SHAPE: Shape = Shape {
    obs_dim: 4,
    action_dim: 2,
    num_sources: 1,
};

#[derive(Default)]
struct Control(Mutex<HashSet<String>>);

impl ActorRegistry for Control {
    fn is_registered(&self, actor_id: &str) -> bool {
        self.0.lock().unwrap().contains(actor_id)
    }
}

impl LearnerControl for Control {
    fn register(&self, request: &v1::RegisterRequest) -> Result<v1::RegisterReply, tonic::Status> {
        self.0.lock().unwrap().insert(request.actor_id.clone());
        Ok(v1::RegisterReply {
            accepted: true,
            ..Default::default()
        })
    }
    fn status(&self) -> v1::StatusReply {
        v1::StatusReply::default()
    }
}

#[test]
fn iceoryx_data_path_with_grpc_registration_and_status() {
    let run = format!("select-{}", std::process::id());
    let ice = IceoryxConfig::new(run, SHAPE, 32);
    let control = Arc::new(Control::default());
    let endpoints = GrpcLearnerServer::serve_blocking(
        GrpcServerConfig::new(([127, 0, 0, 1], 0).into(), SHAPE),
        control.clone(),
    )
    .unwrap();
    let addr = endpoints.server.local_addr();
    let (server, mut learner) =
        learner_channels(DataPath::Iceoryx2, endpoints, &ice, control).unwrap();

    let client = GrpcActorClient::connect(
        GrpcClientConfig::new(addr.to_string()),
        ActorInfo {
            actor_id: "a0".into(),
            shape: SHAPE,
            hostname: "h".into(),
        },
    )
    .unwrap();
    let mut actor = actor_channels(DataPath::Iceoryx2, &client, &ice).unwrap();
    // An actor that skipped registration publishes too; the learner must refuse it.
    let mut rogue = IceoryxTransitionSender::new(&ice).unwrap();
    rogue.send(&synthetic_batch("rogue", SHAPE, 8, 0)).unwrap();
    actor
        .transitions
        .send(&synthetic_batch("a0", SHAPE, 8, 1))
        .unwrap();
    let got = learner
        .transitions
        .recv_timeout(Duration::from_secs(5))
        .unwrap()
        .unwrap();
    assert_eq!(got, synthetic_batch("a0", SHAPE, 8, 1));
    // Draining reads (and rejects) the rogue batch too, whichever came first.
    assert_eq!(
        learner
            .transitions
            .recv_timeout(Duration::from_millis(100))
            .unwrap(),
        None
    );

    let blob = WeightsBlob {
        version: 1,
        layout: vec![LayoutEntry {
            name: "w".into(),
            shape: vec![2, 5],
        }],
        data: vec![0.5; 10],
    };
    learner.weights.publish(&blob).unwrap();
    let deadline = Instant::now() + Duration::from_secs(5);
    let received = loop {
        if let Some(w) = actor.weights.latest().unwrap() {
            break w;
        }
        assert!(Instant::now() < deadline);
        learner.weights.serve_new_subscribers().unwrap();
        std::thread::sleep(Duration::from_millis(5));
    };
    assert_eq!(received, blob);

    let status = client.status().unwrap();
    assert_eq!(status.rejected_batches.get("unknown_actor"), Some(&1));
    server.shutdown_blocking().unwrap();
}
