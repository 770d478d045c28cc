//! Cross-host transport over gRPC (tonic), plus registration and status for
//! every transport.
//!
//! - [`server`]: the learner service the learner runtime embeds. Registration and
//!   status come from the runtime through [`LearnerControl`]; validated batches go
//!   into a bounded channel ([`GrpcTransitionReceiver`]); weights go out through a
//!   `watch` of the latest blob ([`GrpcWeightsPublisher`]).
//! - [`client`]: the actor side, [`GrpcActorClient`], with connect timeouts,
//!   reconnects with exponential backoff, a pipelined [`GrpcTransitionSender`] and a
//!   background-following [`GrpcWeightsReceiver`].
//!
//! A shared token, when configured, travels as `authorization: Bearer <token>`
//! metadata on every call. TLS is optional on both sides (PEM files).

use std::path::Path;
use std::time::Duration;

use tonic::metadata::MetadataValue;
use tonic::service::Interceptor;
use tonic::{Request, Status};

use crate::TransportError;

pub mod client;
pub mod server;

pub use client::{
    ActorInfo, GrpcActorClient, GrpcClientConfig, GrpcTransitionSender, GrpcWeightsReceiver,
    fetch_status,
};
pub use server::{
    GrpcLearnerServer, GrpcServerConfig, GrpcTransitionReceiver, GrpcWeightsPublisher,
    LearnerControl, LearnerEndpoints, StreamKind,
};

/// Generous by default: weights of a large policy exceed tonic's 4 MiB default.
pub const DEFAULT_MAX_MESSAGE_BYTES: usize = 256 * 1024 * 1024;

/// HTTP/2 flow-control windows, sized for a few in-flight batches per stream.
pub(crate) const STREAM_WINDOW: u32 = 4 * 1024 * 1024;
pub(crate) const CONNECTION_WINDOW: u32 = 16 * 1024 * 1024;

/// Exponential backoff between reconnect attempts.
#[derive(Debug, Clone, Copy)]
pub struct Backoff {
    pub initial: Duration,
    pub max: Duration,
    pub multiplier: f64,
}

impl Default for Backoff {
    fn default() -> Self {
        Self {
            initial: Duration::from_millis(100),
            max: Duration::from_secs(5),
            multiplier: 2.0,
        }
    }
}

/// Iterator-like state of a [`Backoff`]: each `next_delay` is `multiplier` times the
/// previous, capped at `max`; `reset` after a success.
#[derive(Debug, Clone)]
pub(crate) struct BackoffState {
    policy: Backoff,
    next: Duration,
}

impl BackoffState {
    pub(crate) fn new(policy: Backoff) -> Self {
        Self {
            policy,
            next: policy.initial,
        }
    }

    pub(crate) fn next_delay(&mut self) -> Duration {
        let delay = self.next;
        self.next = self
            .next
            .mul_f64(self.policy.multiplier.max(1.0))
            .min(self.policy.max);
        delay
    }

    pub(crate) fn reset(&mut self) {
        self.next = self.policy.initial;
    }
}

/// PEM material for the learner's TLS.
#[derive(Debug, Clone)]
pub struct ServerTls {
    pub cert_pem: Vec<u8>,
    pub key_pem: Vec<u8>,
    /// When set, actors must present a certificate signed by this CA (mutual TLS).
    pub client_ca_pem: Option<Vec<u8>>,
}

impl ServerTls {
    pub fn from_files(
        cert: &Path,
        key: &Path,
        client_ca: Option<&Path>,
    ) -> Result<Self, TransportError> {
        Ok(Self {
            cert_pem: read_pem(cert, "TLS certificate")?,
            key_pem: read_pem(key, "TLS key")?,
            client_ca_pem: client_ca.map(|p| read_pem(p, "client CA")).transpose()?,
        })
    }
}

/// PEM material for an actor's TLS.
#[derive(Debug, Clone)]
pub struct ClientTls {
    /// CA that signed the learner's certificate.
    pub ca_pem: Vec<u8>,
    /// Name to check the learner's certificate against; default: the endpoint's host.
    pub domain: Option<String>,
    /// Client certificate and key, for a learner that requires mutual TLS.
    pub identity: Option<(Vec<u8>, Vec<u8>)>,
}

impl ClientTls {
    pub fn from_ca_file(ca: &Path) -> Result<Self, TransportError> {
        Ok(Self {
            ca_pem: read_pem(ca, "TLS CA certificate")?,
            domain: None,
            identity: None,
        })
    }
}

fn read_pem(path: &Path, what: &str) -> Result<Vec<u8>, TransportError> {
    std::fs::read(path)
        .map_err(|e| TransportError::Tls(format!("reading {what} {}: {e}", path.display())))
}

/// Server side: refuses calls without the configured token. Compares in constant
/// time so the token cannot be guessed byte by byte from response times.
#[derive(Clone)]
pub(crate) struct TokenCheck {
    pub(crate) token: Option<std::sync::Arc<str>>,
}

impl Interceptor for TokenCheck {
    fn call(&mut self, request: Request<()>) -> Result<Request<()>, Status> {
        let Some(expected) = &self.token else {
            return Ok(request);
        };
        let presented = request
            .metadata()
            .get("authorization")
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "));
        match presented {
            Some(got) if constant_time_eq(got.as_bytes(), expected.as_bytes()) => Ok(request),
            Some(_) => Err(Status::unauthenticated(
                "wrong token (check distributed.token on the actor)",
            )),
            None => Err(Status::unauthenticated(
                "missing token: this learner requires `authorization: Bearer <token>` (distributed.token)",
            )),
        }
    }
}

pub(crate) fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Client side: attaches the token to every call.
#[derive(Clone)]
pub struct AddToken {
    header: Option<MetadataValue<tonic::metadata::Ascii>>,
}

impl AddToken {
    pub(crate) fn new(token: Option<&str>) -> Result<Self, TransportError> {
        let header = token
            .map(|t| {
                format!("Bearer {t}")
                    .parse()
                    .map_err(|_| TransportError::Tls("token must be printable ASCII".into()))
            })
            .transpose()?;
        Ok(Self { header })
    }
}

impl Interceptor for AddToken {
    fn call(&mut self, mut request: Request<()>) -> Result<Request<()>, Status> {
        if let Some(h) = &self.header {
            request.metadata_mut().insert("authorization", h.clone());
        }
        Ok(request)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_grows_to_cap_and_resets() {
        let mut b = BackoffState::new(Backoff {
            initial: Duration::from_millis(10),
            max: Duration::from_millis(35),
            multiplier: 2.0,
        });
        let delays: Vec<_> = (0..4).map(|_| b.next_delay().as_millis()).collect();
        assert_eq!(delays, [10, 20, 35, 35]);
        b.reset();
        assert_eq!(b.next_delay().as_millis(), 10);
    }

    #[test]
    fn token_comparison() {
        assert!(constant_time_eq(b"secret", b"secret"));
        assert!(!constant_time_eq(b"secret", b"secreT"));
        assert!(!constant_time_eq(b"secret", b"secret2"));
    }
}
