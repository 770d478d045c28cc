//! A learner (in this process) against a raw gRPC client that sends bad batches: wrong
//! shapes, NaN and inf, an unknown actor and another protocol version are refused with their
//! reason, counted in the status, and never reach replay; the valid batches around them do.

mod common;

use std::time::{Duration, Instant};

use common::{BATCH, batch, wait_for_addr};
use iob_config::RunConfig;
use iob_proto::PROTOCOL_VERSION;
use iob_proto::v1;
use iob_proto::v1::learner_client::LearnerClient;
use iob_runtime::{LearnerOptions, make_env, run_learner};
use iob_transport::Shape;
use tonic::codegen::tokio_stream::wrappers::ReceiverStream;

fn config() -> RunConfig {
    let text = r#"
        [run]
        name = "rejects"
        total_env_steps = 200
        eval_every = 0
        checkpoint_every = 0
        log_every = 100
        threads = 1
        [env]
        task = "point-reach"
        [agent]
        algorithm = "iob"
        actor_hidden = [8]
        critic_hidden = [8]
        critics = 1
        batch_size = 8
        random_steps = 100000
        replay_capacity = 1000
        [[sources]]
        kind = "scripted"
        task = "point-reach"
        [distributed]
        transport = "grpc"
        listen = "127.0.0.1:0"
        batch_transitions = 50
    "#;
    RunConfig::parse(text, std::path::Path::new("rejects.toml")).unwrap()
}

fn register(actor: &str, shape: Shape, version: u32) -> v1::RegisterRequest {
    v1::RegisterRequest {
        protocol_version: version,
        actor_id: actor.into(),
        obs_dim: shape.obs_dim as u32,
        action_dim: shape.action_dim as u32,
        num_sources: shape.num_sources as u32,
        hostname: "test".into(),
        token: None,
    }
}

#[test]
fn bad_batches_are_refused_counted_and_kept_out_of_replay() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let env = make_env("point-reach").unwrap();
    let shape = Shape {
        obs_dim: env.obs_dim(),
        action_dim: env.action_dim(),
        num_sources: 1,
    };
    let options = LearnerOptions {
        out: Some(out.clone()),
        listen: None,
        progress: false,
        ingest_only: false,
        token: None,
    };
    let learner = std::thread::spawn(move || run_learner(&config(), &options));
    let addr = wait_for_addr(&out);

    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let mut client = LearnerClient::connect(format!("http://{addr}"))
            .await
            .unwrap();
        let refused = client
            .register(register("old", shape, PROTOCOL_VERSION + 1))
            .await
            .unwrap()
            .into_inner();
        assert!(
            !refused.accepted && refused.message.contains("protocol version"),
            "{refused:?}"
        );
        let mut wrong = shape;
        wrong.obs_dim += 1;
        let refused = client
            .register(register("wrong", wrong, PROTOCOL_VERSION))
            .await
            .unwrap()
            .into_inner();
        assert!(
            !refused.accepted && refused.message.contains("shape mismatch"),
            "{refused:?}"
        );
        assert!(
            client
                .register(register("good", shape, PROTOCOL_VERSION))
                .await
                .unwrap()
                .into_inner()
                .accepted
        );

        let mut short = batch("good", shape);
        short.obs.pop();
        let mut declared = batch("good", shape);
        declared.shape.obs_dim += 1;
        let mut nan = batch("good", shape);
        nan.rewards[3] = f32::NAN;
        let mut inf = batch("good", shape);
        inf.source_mean[7] = f32::INFINITY;
        let ghost = batch("ghost", shape);
        let mut old = batch("good", shape);
        old.protocol_version = PROTOCOL_VERSION + 1;
        let good = batch("good", shape);
        let sent = [
            (&good, v1::RejectCode::None),
            (&short, v1::RejectCode::WrongShape),
            (&declared, v1::RejectCode::WrongShape),
            (&nan, v1::RejectCode::NonFinite),
            (&inf, v1::RejectCode::NonFinite),
            (&ghost, v1::RejectCode::UnknownActor),
            (&old, v1::RejectCode::ProtocolVersion),
            (&good, v1::RejectCode::None),
        ];
        let (tx, rx) = tokio::sync::mpsc::channel(16);
        let mut acks = client
            .send_transitions(ReceiverStream::new(rx))
            .await
            .unwrap()
            .into_inner();
        for (seq, (b, want)) in sent.iter().enumerate() {
            tx.send(b.to_proto(seq as u64)).await.unwrap();
            let ack = tokio::time::timeout(Duration::from_secs(10), acks.message())
                .await
                .unwrap()
                .unwrap()
                .unwrap();
            assert_eq!(ack.seq, seq as u64);
            assert_eq!(
                ack.accepted,
                *want == v1::RejectCode::None,
                "batch {seq}: {ack:?}"
            );
            assert_eq!(ack.reject_code, *want as i32, "batch {seq}: {ack:?}");
        }

        // Two valid batches in replay, every refusal counted by reason.
        let deadline = Instant::now() + Duration::from_secs(10);
        let status = loop {
            let s = client
                .status(v1::StatusRequest {})
                .await
                .unwrap()
                .into_inner();
            if s.env_steps == 2 * BATCH as u64 || Instant::now() > deadline {
                break s;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        assert_eq!(status.env_steps, 2 * BATCH as u64, "{status:?}");
        assert_eq!(status.replay_size, 2 * BATCH as u64, "{status:?}");
        let r = &status.rejected_batches;
        assert_eq!(r.get("wrong_shape"), Some(&2), "{r:?}");
        assert_eq!(r.get("non_finite"), Some(&2), "{r:?}");
        assert_eq!(r.get("unknown_actor"), Some(&1), "{r:?}");
        assert_eq!(r.get("protocol_version"), Some(&1), "{r:?}");
        assert_eq!(
            status.actors.len(),
            1,
            "only the registered actor is listed: {:?}",
            status.actors
        );
        assert_eq!(status.actors[0].env_steps, 2 * BATCH as u64);

        // Two more valid batches end the run (200 steps).
        for seq in 8..10u64 {
            tx.send(good.to_proto(seq)).await.unwrap();
            let ack = tokio::time::timeout(Duration::from_secs(10), acks.message())
                .await
                .unwrap()
                .unwrap()
                .unwrap();
            assert!(ack.accepted, "{ack:?}");
        }
        drop(tx);
    });
    let summary = learner.join().unwrap().unwrap();
    assert_eq!(summary.run.env_steps, 4 * BATCH as u64);
    assert_eq!(
        summary.rejected_batches.values().sum::<u64>(),
        6,
        "{:?}",
        summary.rejected_batches
    );
}
