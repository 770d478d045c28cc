//! Errors of the transport layer.

use std::time::Duration;

use crate::batch::{RejectKind, RejectReason};

/// What went wrong moving transitions or weights. Messages name the peer
/// (address or service name) and what was expected, so they can be acted on.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The batch was refused locally before sending (iceoryx2 has no way back to
    /// the sender, so it validates on the way out).
    #[error("batch rejected: {0}")]
    Invalid(#[from] RejectReason),
    /// The learner refused a batch; `seq` is the sender's sequence number.
    #[error("learner rejected batch {seq} ({kind}): {message}")]
    Rejected {
        seq: u64,
        kind: RejectKind,
        message: String,
    },
    #[error("iceoryx2 service {service}: {message}")]
    Iceoryx { service: String, message: String },
    #[error("cannot connect to learner at {endpoint}: {message}")]
    Connect { endpoint: String, message: String },
    #[error("learner at {endpoint} refused the call: {status}")]
    Rpc {
        endpoint: String,
        status: Box<tonic::Status>,
    },
    #[error("{what} timed out after {after:?}")]
    Timeout { what: String, after: Duration },
    #[error("TLS setup: {0}")]
    Tls(String),
    #[error("corrupt message: {0}")]
    Corrupt(String),
    /// The other end is gone for good (channel closed, server shut down).
    #[error("closed: {0}")]
    Closed(String),
    #[error("{0}")]
    Io(#[from] std::io::Error),
}

impl TransportError {
    pub(crate) fn iceoryx(service: &str, message: impl std::fmt::Display) -> Self {
        TransportError::Iceoryx {
            service: service.to_owned(),
            message: message.to_string(),
        }
    }
}
