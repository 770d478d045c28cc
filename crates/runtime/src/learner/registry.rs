//! The actor registry and status snapshot that the learner loop shares with its gRPC service.

use std::collections::BTreeMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use iob_proto::v1;
use iob_transport::grpc::{LearnerControl, StreamKind};
use iob_transport::{ActorRegistry, TransitionBatch};

/// An actor is shown as connected if it was heard from within this long before the learner
/// last looked for batches (iceoryx2 has no per-actor stream to watch).
const SEEN_RECENTLY: Duration = Duration::from_secs(5);

/// One registered actor, as the status service shows it.
#[derive(Debug, Clone)]
pub(super) struct ActorEntry {
    pub(super) index: u32,
    hostname: String,
    weights_version: u64,
    env_steps: u64,
    episodes: u64,
    last_seen: Instant,
    open_streams: u32,
}

/// The learner's state as the gRPC service sees it: the actor registry and the latest
/// status snapshot, shared between the learner loop and the service's workers.
pub(super) struct LearnerShared {
    session_id: String,
    actors: Mutex<BTreeMap<String, ActorEntry>>,
    pub(super) snapshot: Mutex<v1::StatusReply>,
    /// When the learner last looked for batches: while it is behind and does not, the
    /// actors' silence is its own doing, not a sign that they are gone.
    pub(super) looked_at: Mutex<Instant>,
}

impl LearnerShared {
    pub(super) fn new(session_id: String) -> Self {
        Self {
            session_id,
            actors: Mutex::new(BTreeMap::new()),
            snapshot: Mutex::new(v1::StatusReply::default()),
            looked_at: Mutex::new(Instant::now()),
        }
    }

    pub(super) fn actors(&self) -> std::sync::MutexGuard<'_, BTreeMap<String, ActorEntry>> {
        // A panic elsewhere must not take the status service down with it.
        self.actors.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub(super) fn note_batch(&self, batch: &TransitionBatch) {
        if let Some(a) = self.actors().get_mut(&batch.actor_id) {
            a.weights_version = a.weights_version.max(batch.weights_version);
            a.env_steps += batch.count as u64;
            a.episodes += batch.episodes.len() as u64;
            a.last_seen = Instant::now();
        }
    }

    fn actor_table(&self, learner_version: u64) -> (Vec<v1::ActorStatus>, u32) {
        let looked_at = *self.looked_at.lock().unwrap_or_else(|p| p.into_inner());
        let actors = self.actors();
        let now = Instant::now();
        let mut connected = 0;
        let table = actors
            .iter()
            .map(|(id, a)| {
                let since = now.duration_since(a.last_seen);
                // Heard from shortly before the learner last looked for batches.
                let is_connected = a.open_streams > 0 || a.last_seen + SEEN_RECENTLY >= looked_at;
                connected += u32::from(is_connected);
                v1::ActorStatus {
                    actor_id: id.clone(),
                    connected: is_connected,
                    weights_version: a.weights_version,
                    lag: learner_version.saturating_sub(a.weights_version),
                    env_steps: a.env_steps,
                    episodes: a.episodes,
                    last_seen_ms: since.as_millis() as u64,
                }
            })
            .collect();
        (table, connected)
    }

    pub(super) fn any_stream_open(&self) -> bool {
        self.actors().values().any(|a| a.open_streams > 0)
    }
}

impl ActorRegistry for LearnerShared {
    fn is_registered(&self, actor_id: &str) -> bool {
        self.actors().contains_key(actor_id)
    }
}

impl LearnerControl for LearnerShared {
    fn register(&self, request: &v1::RegisterRequest) -> Result<v1::RegisterReply, tonic::Status> {
        let mut actors = self.actors();
        let next = actors.len() as u32;
        let entry = actors.entry(request.actor_id.clone()).or_insert_with(|| {
            tracing::info!(actor = %request.actor_id, host = %request.hostname, index = next, "actor registered");
            ActorEntry {
                index: next,
                hostname: request.hostname.clone(),
                weights_version: 0,
                env_steps: 0,
                episodes: 0,
                last_seen: Instant::now(),
                open_streams: 0,
            }
        });
        entry.last_seen = Instant::now();
        entry.hostname.clone_from(&request.hostname);
        Ok(v1::RegisterReply {
            accepted: true,
            actor_index: entry.index,
            session_id: self.session_id.clone(),
            // The service fills in the newest published version.
            weights_version: 0,
            message: format!("welcome, {} (actor {})", request.actor_id, entry.index),
        })
    }

    fn status(&self) -> v1::StatusReply {
        let mut reply = self
            .snapshot
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone();
        let (actors, connected) = self.actor_table(reply.weights_version);
        reply.actors = actors;
        reply.actors_connected = connected;
        reply.session_id.clone_from(&self.session_id);
        reply
    }

    fn on_stream(&self, actor_id: &str, _kind: StreamKind, open: bool) {
        if let Some(a) = self.actors().get_mut(actor_id) {
            a.open_streams = if open {
                a.open_streams + 1
            } else {
                a.open_streams.saturating_sub(1)
            };
            a.last_seen = Instant::now();
        }
    }

    fn on_weights_sent(&self, actor_id: &str, version: u64) {
        if let Some(a) = self.actors().get_mut(actor_id) {
            a.weights_version = a.weights_version.max(version);
        }
    }
}
