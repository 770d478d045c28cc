//! The policy weights the learner broadcasts: one contiguous f32 buffer plus a
//! layout saying how it splits into tensors.

use iob_proto::v1;
use prost::bytes::Bytes;

use crate::TransportError;

/// A version of the behaviour policy's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightsBlob {
    /// Strictly increasing per learner; 0 means "none yet" on the wire.
    pub version: u64,
    /// Every parameter, tensor after tensor, in one buffer.
    pub data: Vec<f32>,
    /// How `data` splits into tensors (JSON written and read by the agent crate;
    /// opaque to the transport).
    pub layout: String,
}

impl WeightsBlob {
    /// `data` as little-endian bytes, the wire encoding.
    pub fn data_bytes(&self) -> Vec<u8> {
        let mut bytes = Vec::with_capacity(self.data.len() * 4);
        for v in &self.data {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        bytes
    }

    pub fn to_proto(&self) -> v1::Weights {
        v1::Weights {
            version: self.version,
            blob: Bytes::from(self.data_bytes()),
            layout: self.layout.clone(),
        }
    }

    pub fn from_proto(m: &v1::Weights) -> Result<Self, TransportError> {
        Ok(Self {
            version: m.version,
            data: floats_from_le_bytes(&m.blob).ok_or_else(|| {
                TransportError::Corrupt(format!(
                    "weights version {}: blob of {} bytes is not a whole number of f32s",
                    m.version,
                    m.blob.len()
                ))
            })?,
            layout: m.layout.clone(),
        })
    }
}

/// `None` when `bytes` is not a multiple of 4 long.
pub(crate) fn floats_from_le_bytes(bytes: &[u8]) -> Option<Vec<f32>> {
    if !bytes.len().is_multiple_of(4) {
        return None;
    }
    Some(
        bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use prost::Message;

    use super::*;

    #[test]
    fn weights_round_trip_through_proto() {
        let blob = WeightsBlob {
            version: 3,
            data: vec![1.5, -0.0, f32::MIN_POSITIVE, 1e30, -7.25],
            layout: r#"[{"name":"w","shape":[5]}]"#.into(),
        };
        let bytes = blob.to_proto().encode_to_vec();
        let decoded = v1::Weights::decode(bytes.as_slice()).unwrap();
        assert_eq!(decoded.blob.len(), 20);
        assert_eq!(WeightsBlob::from_proto(&decoded).unwrap(), blob);
    }

    #[test]
    fn truncated_weights_blob_is_an_error() {
        let mut m = WeightsBlob {
            version: 1,
            data: vec![1.0, 2.0],
            layout: String::new(),
        }
        .to_proto();
        m.blob.truncate(7);
        let err = WeightsBlob::from_proto(&m).unwrap_err().to_string();
        assert!(err.contains("7 bytes"), "{err}");
    }
}
