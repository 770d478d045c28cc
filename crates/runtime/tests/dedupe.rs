//! Exactly-once ingestion over gRPC: a learner (in this process) and the real actor
//! client. A batch sent again with the same instance and sequence number, as the client
//! does after a lost ack, is acked, dropped and counted; a learner resumed from the
//! checkpoint still knows what it stored.

mod common;

use std::path::Path;
use std::time::{Duration, Instant};

use common::{BATCH, wait_for_addr};
use iob_config::RunConfig;
use iob_runtime::{LearnerOptions, make_env, resume_learner, run_learner};
use iob_transport::grpc::{ActorInfo, GrpcActorClient, GrpcClientConfig};
use iob_transport::{Shape, TransitionBatch, TransitionSender};

const INSTANCE: u64 = 0x5eed;

fn config_text(total: u64) -> String {
    format!(
        r#"
        [run]
        name = "dedupe"
        total_env_steps = {total}
        eval_every = 0
        checkpoint_every = 0
        eval_episodes = 0
        log_every = 100
        threads = 1
        [env]
        task = "point-reach"
        [agent]
        algorithm = "sac"
        actor_hidden = [8]
        critic_hidden = [8]
        critics = 1
        batch_size = 8
        random_steps = 100000
        replay_capacity = 1000
        [distributed]
        transport = "grpc"
        listen = "127.0.0.1:0"
        batch_transitions = {BATCH}
    "#
    )
}

fn shape() -> Shape {
    let env = make_env("point-reach").unwrap();
    Shape {
        obs_dim: env.obs_dim(),
        action_dim: env.action_dim(),
        num_sources: 0,
    }
}

fn batch(seq: u64) -> TransitionBatch {
    let mut b = common::batch("actor-0", shape());
    (b.instance, b.seq) = (INSTANCE, seq);
    b
}

fn connect(addr: &str) -> GrpcActorClient {
    let info = ActorInfo {
        actor_id: "actor-0".into(),
        shape: shape(),
        hostname: "test".into(),
    };
    GrpcActorClient::connect(GrpcClientConfig::new(addr), info).unwrap()
}

/// Polls the status until `env_steps` reaches `steps` (or 10 s pass).
fn status_at(client: &GrpcActorClient, steps: u64) -> iob_proto::v1::StatusReply {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let s = client.status().unwrap();
        if s.env_steps >= steps || Instant::now() > deadline {
            return s;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn a_batch_sent_twice_is_stored_once_also_after_a_resume() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let config = RunConfig::parse(&config_text(200), Path::new("dedupe.toml")).unwrap();
    let options = LearnerOptions {
        out: Some(out.clone()),
        ..Default::default()
    };
    let learner = {
        let options = options.clone();
        std::thread::spawn(move || run_learner(&config, &options))
    };
    let client = connect(&wait_for_addr(&out));
    let mut sender = client.transition_sender();
    // Batch 1, then batch 1 again: what the client sends after its ack was lost.
    sender.send(&batch(1)).unwrap();
    sender.send(&batch(1)).unwrap();
    sender.flush().unwrap();
    sender.send(&batch(2)).unwrap();
    sender.flush().unwrap();
    let status = status_at(&client, 2 * BATCH as u64);
    assert_eq!(status.env_steps, 2 * BATCH as u64, "{status:?}");
    assert_eq!(status.replay_size, 2 * BATCH as u64, "{status:?}");
    assert_eq!(status.duplicates_dropped, 1, "{status:?}");
    assert!(status.rejected_batches.is_empty(), "{status:?}");
    assert_eq!(status.actors[0].env_steps, 2 * BATCH as u64, "{status:?}");
    // Two more end the run (200 steps) with a final checkpoint.
    for seq in 3..=4 {
        sender.send(&batch(seq)).unwrap();
    }
    sender.flush().unwrap();
    drop((sender, client));
    let summary = learner.join().unwrap().unwrap();
    assert_eq!(summary.run.env_steps, 4 * BATCH as u64);
    assert_eq!(summary.duplicates_dropped, 1);

    // A longer run resumed from the checkpoint: batch 4 again (its ack lost as the learner
    // stopped) is dropped, batches 5 and 6 are new.
    std::fs::write(out.join("config.toml"), config_text(300)).unwrap();
    std::fs::remove_file(out.join("learner.addr")).unwrap();
    let learner = {
        let out = out.clone();
        std::thread::spawn(move || resume_learner(&out, &options))
    };
    let client = connect(&wait_for_addr(&out));
    let mut sender = client.transition_sender();
    sender.send(&batch(4)).unwrap();
    sender.send(&batch(5)).unwrap();
    sender.flush().unwrap();
    let status = status_at(&client, 5 * BATCH as u64);
    assert_eq!(status.env_steps, 5 * BATCH as u64, "{status:?}");
    assert_eq!(status.duplicates_dropped, 2, "{status:?}");
    sender.send(&batch(6)).unwrap();
    sender.flush().unwrap();
    drop((sender, client));
    let summary = learner.join().unwrap().unwrap();
    assert_eq!(summary.run.env_steps, 6 * BATCH as u64);
    assert_eq!(summary.duplicates_dropped, 2);
}
