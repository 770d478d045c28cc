//! The weights snapshot the learner broadcasts, and its one byte encoding, which both
//! transports carry unchanged: gRPC as `Weights.snapshot`, iceoryx2 as the payload of the
//! weights service.
//!
//! Encoding (little endian):
//!
//! | bytes | field |
//! |---|---|
//! | 4 | magic `b"IOBW"` |
//! | 4 | format, `u32` ([`FORMAT`]) |
//! | 8 | version, `u64` |
//! | 4 | layout length `L`, `u32` |
//! | `L` | layout: JSON `[{"name": …, "shape": […]}, …]` |
//! | 4 × Σ numel | every entry's f32 values, entry after entry, in layout order |
//!
//! [`Encoder::write`] (behind [`WeightsBlob::encode`] and [`WeightsBlob::encoder`]) and
//! [`WeightsBlob::decode`] are the only writer and reader.

use serde::{Deserialize, Serialize};

use crate::TransportError;

const MAGIC: &[u8; 4] = b"IOBW";
/// Version of the encoding; [`WeightsBlob::decode`] refuses any other.
pub const FORMAT: u32 = 2;
/// Magic, format, version and layout length.
const FIXED: usize = 4 + 4 + 8 + 4;

/// One named tensor of a snapshot: `shape.iter().product()` values of the data.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct LayoutEntry {
    pub name: String,
    pub shape: Vec<i64>,
}

/// A version of the policy's parameters (and, where the actors need them, critics and α).
#[derive(Debug, Clone, PartialEq)]
pub struct WeightsBlob {
    /// Strictly increasing per learner; 0 means "none yet" on the wire.
    pub version: u64,
    /// How `data` splits into tensors.
    pub layout: Vec<LayoutEntry>,
    /// Every entry's values, entry after entry, in `layout` order.
    pub data: Vec<f32>,
}

impl WeightsBlob {
    /// The encoding (see the module docs). Fails, naming the entry, when `layout` does
    /// not describe exactly `data.len()` values.
    pub fn encode(&self) -> Result<Vec<u8>, TransportError> {
        let encoder = self.encoder()?;
        let mut out = vec![0; encoder.size()];
        encoder.write(&mut out);
        Ok(out)
    }

    /// The encoding in two steps, for a buffer that must be sized first (a shared-memory
    /// sample): [`Encoder::size`] bytes, then [`Encoder::write`] into them. Fails as
    /// [`WeightsBlob::encode`] does.
    pub fn encoder(&self) -> Result<Encoder<'_>, TransportError> {
        check_layout(self.version, &self.layout, self.data.len())?;
        let layout = serde_json::to_vec(&self.layout)
            .map_err(|e| corrupt(self.version, format!("layout does not serialise: {e}")))?;
        let mut head = Vec::with_capacity(FIXED + layout.len());
        head.extend_from_slice(MAGIC);
        head.extend_from_slice(&FORMAT.to_le_bytes());
        head.extend_from_slice(&self.version.to_le_bytes());
        let layout_len = u32::try_from(layout.len()).map_err(|_| {
            corrupt(
                self.version,
                format!("layout of {} bytes is over 4 GiB", layout.len()),
            )
        })?;
        head.extend_from_slice(&layout_len.to_le_bytes());
        head.extend_from_slice(&layout);
        Ok(Encoder {
            head,
            data: &self.data,
        })
    }

    /// Reads an encoding back. A short, corrupt or inconsistent buffer is an error
    /// (never a panic) that says what is wrong; a layout that disagrees with the number
    /// of values names the entry where they part.
    pub fn decode(bytes: &[u8]) -> Result<Self, TransportError> {
        let head = |m: String| TransportError::Corrupt(format!("weights snapshot: {m}"));
        if bytes.len() < FIXED {
            return Err(head(format!(
                "{} bytes, shorter than the {FIXED}-byte header (truncated?)",
                bytes.len()
            )));
        }
        if &bytes[..4] != MAGIC {
            return Err(head(
                "does not start with the magic `IOBW` (not an iob weights snapshot)".into(),
            ));
        }
        let format = u32::from_le_bytes(le(&bytes[4..8]));
        if format != FORMAT {
            return Err(head(format!(
                "format {format}, this build reads format {FORMAT}: run the same iob version"
            )));
        }
        let version = u64::from_le_bytes(le(&bytes[8..16]));
        let layout_len = u32::from_le_bytes(le(&bytes[16..20])) as usize;
        let rest = &bytes[FIXED..];
        let Some(layout) = rest.get(..layout_len) else {
            return Err(corrupt(
                version,
                format!(
                    "truncated: its layout is {layout_len} bytes, only {} follow the header",
                    rest.len()
                ),
            ));
        };
        let layout: Vec<LayoutEntry> = serde_json::from_slice(layout)
            .map_err(|e| corrupt(version, format!("unreadable layout: {e}")))?;
        let values = &rest[layout_len..];
        if !values.len().is_multiple_of(4) {
            return Err(corrupt(
                version,
                format!(
                    "{} bytes of values, not a whole number of f32s (truncated?)",
                    values.len()
                ),
            ));
        }
        check_layout(version, &layout, values.len() / 4)?;
        let data = values
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        Ok(Self {
            version,
            layout,
            data,
        })
    }
}

/// A checked [`WeightsBlob`] with its header written, ready to fill a buffer.
pub struct Encoder<'a> {
    /// Magic, format, version, layout length and layout.
    head: Vec<u8>,
    data: &'a [f32],
}

impl Encoder<'_> {
    /// Bytes of the encoding.
    pub fn size(&self) -> usize {
        self.head.len() + 4 * self.data.len()
    }

    /// Writes the encoding into `out`, which must be [`Encoder::size`] bytes long.
    pub fn write(&self, out: &mut [u8]) {
        assert_eq!(out.len(), self.size(), "weights encoding buffer size");
        let (head, values) = out.split_at_mut(self.head.len());
        head.copy_from_slice(&self.head);
        for (dst, v) in values.chunks_exact_mut(4).zip(self.data) {
            dst.copy_from_slice(&v.to_le_bytes());
        }
    }
}

fn le<const N: usize>(bytes: &[u8]) -> [u8; N] {
    let mut out = [0; N];
    out.copy_from_slice(bytes);
    out
}

fn corrupt(version: u64, message: String) -> TransportError {
    TransportError::Corrupt(format!("weights version {version}: {message}"))
}

/// `Ok` when `layout` describes exactly `values` f32s; otherwise names the entry
/// where layout and values part.
fn check_layout(version: u64, layout: &[LayoutEntry], values: usize) -> Result<(), TransportError> {
    let mut end = 0usize;
    for e in layout {
        let numel = e
            .shape
            .iter()
            .try_fold(1usize, |n, &d| n.checked_mul(usize::try_from(d).ok()?))
            .ok_or_else(|| {
                corrupt(
                    version,
                    format!("entry `{}` has an impossible shape {:?}", e.name, e.shape),
                )
            })?;
        end = end
            .checked_add(numel)
            .filter(|&end| end <= values)
            .ok_or_else(|| {
                corrupt(
                    version,
                    format!(
                        "entry `{}` (shape {:?}) needs values {end}..{}, there are {values} (truncated, or layout and data disagree)",
                        e.name,
                        e.shape,
                        end.saturating_add(numel)
                    ),
                )
            })?;
    }
    if end != values {
        let after = layout.last().map_or("an empty layout".to_owned(), |e| {
            format!("the last entry `{}`", e.name)
        });
        return Err(corrupt(
            version,
            format!(
                "{} values beyond {after} (layout describes {end}, there are {values})",
                values - end
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(name: &str, shape: &[i64]) -> LayoutEntry {
        LayoutEntry {
            name: name.into(),
            shape: shape.to_vec(),
        }
    }

    fn sample() -> WeightsBlob {
        WeightsBlob {
            version: 7,
            layout: vec![entry("actor.w", &[2, 3]), entry("log_alpha", &[1])],
            data: vec![
                1.5,
                -0.0,
                f32::MIN_POSITIVE,
                1e30,
                -7.25,
                f32::INFINITY,
                0.125,
            ],
        }
    }

    fn bits(data: &[f32]) -> Vec<u32> {
        data.iter().map(|v| v.to_bits()).collect()
    }

    /// A small deterministic generator (xorshift), so the round trip covers many
    /// layouts and bit patterns without a property-testing dependency.
    struct Rng(u64);

    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            self.0
        }

        fn below(&mut self, n: u64) -> u64 {
            self.next() % n
        }
    }

    #[test]
    fn round_trip_is_bit_exact_for_many_layouts() {
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
        for case in 0..300 {
            let layout: Vec<LayoutEntry> = (0..rng.below(6))
                .map(|i| {
                    let shape: Vec<i64> = (0..rng.below(4)).map(|_| rng.below(7) as i64).collect();
                    entry(&format!("e{i}.\"q\"ü"), &shape)
                })
                .collect();
            let n: usize = layout
                .iter()
                .map(|e| e.shape.iter().product::<i64>() as usize)
                .sum();
            // Any bit pattern, NaNs with payloads and signed zeros included.
            let data: Vec<f32> = (0..n).map(|_| f32::from_bits(rng.next() as u32)).collect();
            let blob = WeightsBlob {
                version: rng.next(),
                layout,
                data,
            };
            let bytes = blob.encode().unwrap();
            let back = WeightsBlob::decode(&bytes).unwrap();
            assert_eq!(back.version, blob.version, "case {case}");
            assert_eq!(back.layout, blob.layout, "case {case}");
            assert_eq!(bits(&back.data), bits(&blob.data), "case {case}");
        }
    }

    #[test]
    fn encoding_is_the_documented_byte_layout() {
        let blob = sample();
        let bytes = blob.encode().unwrap();
        assert_eq!(&bytes[..4], b"IOBW");
        assert_eq!(bytes[4..8], FORMAT.to_le_bytes());
        assert_eq!(bytes[8..16], 7u64.to_le_bytes());
        let layout_len = u32::from_le_bytes(bytes[16..20].try_into().unwrap()) as usize;
        let layout: serde_json::Value =
            serde_json::from_slice(&bytes[20..20 + layout_len]).unwrap();
        assert_eq!(layout[1]["name"], "log_alpha");
        assert_eq!(bytes.len(), 20 + layout_len + 4 * 7);
        assert_eq!(bytes[bytes.len() - 4..], 0.125f32.to_le_bytes());
    }

    #[test]
    fn every_truncation_is_an_error_not_a_panic() {
        let bytes = sample().encode().unwrap();
        for len in 0..bytes.len() {
            let err = WeightsBlob::decode(&bytes[..len]).unwrap_err().to_string();
            assert!(err.starts_with("corrupt message: weights"), "{len}: {err}");
        }
        let err = WeightsBlob::decode(&bytes[..3]).unwrap_err().to_string();
        assert!(
            err.contains("3 bytes") && err.contains("truncated"),
            "{err}"
        );
        let err = WeightsBlob::decode(&bytes[..bytes.len() - 2])
            .unwrap_err()
            .to_string();
        assert!(err.contains("not a whole number of f32s"), "{err}");
    }

    #[test]
    fn corrupted_buffers_are_errors_that_say_why() {
        let bytes = sample().encode().unwrap();
        let mut bad = bytes.clone();
        bad[0] = b'X';
        let err = WeightsBlob::decode(&bad).unwrap_err().to_string();
        assert!(err.contains("not an iob weights snapshot"), "{err}");

        let mut bad = bytes.clone();
        bad[4..8].copy_from_slice(&1u32.to_le_bytes());
        let err = WeightsBlob::decode(&bad).unwrap_err().to_string();
        assert!(err.contains("format 1"), "{err}");

        let mut bad = bytes.clone();
        bad[16..20].copy_from_slice(&u32::MAX.to_le_bytes());
        let err = WeightsBlob::decode(&bad).unwrap_err().to_string();
        assert!(
            err.contains("weights version 7") && err.contains("truncated"),
            "{err}"
        );

        let mut bad = bytes.clone();
        bad[20] = b'#';
        let err = WeightsBlob::decode(&bad).unwrap_err().to_string();
        assert!(err.contains("unreadable layout"), "{err}");

        // Every single-byte corruption decodes or fails cleanly.
        for i in 0..bytes.len() {
            let mut bad = bytes.clone();
            bad[i] ^= 0xa5;
            let _ = WeightsBlob::decode(&bad);
        }
    }

    #[test]
    fn a_layout_that_disagrees_with_the_values_names_the_entry() {
        // One value short: the last entry runs past the end.
        let mut short = sample();
        short.data.pop();
        let err = short.encode().unwrap_err().to_string();
        assert!(
            err.contains("`log_alpha`") && err.contains("there are 6"),
            "{err}"
        );
        let bytes = sample().encode().unwrap();
        let err = WeightsBlob::decode(&bytes[..bytes.len() - 4])
            .unwrap_err()
            .to_string();
        assert!(err.contains("`log_alpha`"), "{err}");

        // Values left over after the layout.
        let mut long = sample();
        long.data.push(3.0);
        let err = long.encode().unwrap_err().to_string();
        assert!(
            err.contains("1 values beyond the last entry `log_alpha`"),
            "{err}"
        );
        let mut bytes = sample().encode().unwrap();
        bytes.extend_from_slice(&3.0f32.to_le_bytes());
        let err = WeightsBlob::decode(&bytes).unwrap_err().to_string();
        assert!(err.contains("`log_alpha`"), "{err}");

        // A bigger first entry than the data holds is caught at that entry.
        let mut wide = sample();
        wide.layout[0].shape = vec![2, 4];
        let err = wide.encode().unwrap_err().to_string();
        assert!(err.contains("`actor.w` (shape [2, 4])"), "{err}");

        let mut negative = sample();
        negative.layout[0].shape = vec![-2, -3];
        let err = negative.encode().unwrap_err().to_string();
        assert!(err.contains("`actor.w` has an impossible shape"), "{err}");
    }
}
