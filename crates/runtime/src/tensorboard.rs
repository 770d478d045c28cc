//! TensorBoard event files: a run's metrics as scalars that `tensorboard --logdir` plots.
//!
//! A file is a sequence of TFRecords (u64 length, masked CRC32C of the length, the data,
//! masked CRC32C of the data), each holding one `tensorboard.Event` protobuf: first the
//! file version, then one event per metrics row. The few messages needed are declared
//! here with the field numbers of TensorBoard's `event.proto` and `summary.proto`.

use std::fs::{self, File, OpenOptions};
use std::io::{BufWriter, ErrorKind, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result};
use prost::Message;

/// `tensorboard.Event`.
#[derive(Clone, PartialEq, prost::Message)]
struct Event {
    #[prost(double, tag = "1")]
    wall_time: f64,
    #[prost(int64, tag = "2")]
    step: i64,
    #[prost(oneof = "What", tags = "3, 5, 7")]
    what: Option<What>,
}

/// `Event.what`.
#[derive(Clone, PartialEq, prost::Oneof)]
enum What {
    #[prost(string, tag = "3")]
    FileVersion(String),
    #[prost(message, tag = "5")]
    Summary(Summary),
    #[prost(message, tag = "7")]
    SessionLog(SessionLog),
}

/// `tensorboard.Summary`.
#[derive(Clone, PartialEq, prost::Message)]
struct Summary {
    #[prost(message, repeated, tag = "1")]
    value: Vec<SummaryValue>,
}

/// `tensorboard.Summary.Value`. `simple_value` is a oneof member there, so it must be
/// written even when it is 0 (a plain proto3 float would drop it, and the reader with it).
#[derive(Clone, PartialEq, prost::Message)]
struct SummaryValue {
    #[prost(string, tag = "1")]
    tag: String,
    #[prost(float, optional, tag = "2")]
    simple_value: Option<f32>,
}

/// `tensorboard.SessionLog`.
#[derive(Clone, PartialEq, prost::Message)]
struct SessionLog {
    #[prost(int32, tag = "1")]
    status: i32,
}

/// `SessionLog.SessionStatus.START`.
const SESSION_START: i32 = 1;

/// The version string TensorBoard expects in a file's first event.
const FILE_VERSION: &str = "brain.Event:2";

/// One process's event file in a run's `tensorboard/` folder.
#[derive(Debug)]
pub struct EventWriter {
    path: PathBuf,
    out: BufWriter<File>,
}

impl EventWriter {
    /// Creates `<dir>/events.out.tfevents.<unix secs>.<hostname>` (with `.<pid>` added if a
    /// process of the same second already took that name) for a process whose first metrics
    /// are at `session_start` or later: the file starts with its version and a session
    /// start there. TensorBoard's readers take a later file's session start as a restart
    /// and drop whatever earlier files logged at that step or later (orphaned by it).
    pub fn create(dir: &Path, hostname: &str, session_start: u64) -> Result<Self> {
        fs::create_dir_all(dir)
            .with_context(|| format!("cannot create the TensorBoard folder {}", dir.display()))?;
        let secs = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        let name = format!("events.out.tfevents.{secs}.{hostname}");
        let open = |path: &Path| OpenOptions::new().write(true).create_new(true).open(path);
        let mut path = dir.join(&name);
        let file = match open(&path) {
            Err(e) if e.kind() == ErrorKind::AlreadyExists => {
                path = dir.join(format!("{name}.{}", std::process::id()));
                open(&path)
            }
            other => other,
        }
        .with_context(|| format!("cannot create the event file {}", path.display()))?;
        let mut writer = Self {
            path,
            out: BufWriter::new(file),
        };
        writer.write_event(0, What::FileVersion(FILE_VERSION.to_owned()))?;
        let start = SessionLog {
            status: SESSION_START,
        };
        writer.write_event(session_start, What::SessionLog(start))?;
        Ok(writer)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes one event holding `scalars` (tag, value) at `step`, and flushes it.
    pub fn write_scalars(
        &mut self,
        step: u64,
        scalars: impl IntoIterator<Item = (String, f64)>,
    ) -> Result<()> {
        let value = scalars
            .into_iter()
            .map(|(tag, v)| SummaryValue {
                tag,
                simple_value: Some(v as f32),
            })
            .collect();
        self.write_event(step, What::Summary(Summary { value }))
    }

    fn write_event(&mut self, step: u64, what: What) -> Result<()> {
        let wall_time = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64());
        let event = Event {
            wall_time,
            step: i64::try_from(step).unwrap_or(i64::MAX),
            what: Some(what),
        };
        self.out
            .write_all(&record(&event.encode_to_vec()))
            .and_then(|()| self.out.flush())
            .with_context(|| format!("cannot write {}", self.path.display()))
    }
}

/// One TFRecord holding `data`.
fn record(data: &[u8]) -> Vec<u8> {
    let length = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&length);
    out.extend_from_slice(&masked_crc32c(&length).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc32c(data).to_le_bytes());
    out
}

/// TFRecord's CRC: CRC32C, rotated and offset so that a CRC over data holding CRCs is not
/// degenerate.
fn masked_crc32c(bytes: &[u8]) -> u32 {
    const CRC32C: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI);
    let crc = CRC32C.checksum(bytes);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_and_its_mask_match_known_values() {
        // The CRC-32C check value (RFC 3720 B.4: "123456789" -> 0xE3069283), masked by hand:
        // rotate right 15 = 0x2507C60D, + 0xA282EAD8 = 0xC78AB0E5.
        assert_eq!(
            crc::Crc::<u32>::new(&crc::CRC_32_ISCSI).checksum(b"123456789"),
            0xE306_9283
        );
        assert_eq!(masked_crc32c(b"123456789"), 0xC78A_B0E5);
    }

    #[test]
    fn a_record_frames_its_data_with_length_and_masked_crcs() {
        let framed = record(b"123456789");
        assert_eq!(framed.len(), 8 + 4 + 9 + 4);
        assert_eq!(&framed[..8], &9u64.to_le_bytes());
        // Masked CRC32C of the 8 length bytes 09 00 .. 00, computed bit by bit outside Rust.
        assert_eq!(&framed[8..12], &0x3971_F937u32.to_le_bytes());
        assert_eq!(&framed[12..21], b"123456789");
        assert_eq!(&framed[21..], &0xC78A_B0E5u32.to_le_bytes());
    }

    #[test]
    fn an_event_encodes_with_tensorboards_field_numbers() {
        let event = Event {
            wall_time: 0.0,
            step: 3,
            what: Some(What::Summary(Summary {
                value: vec![SummaryValue {
                    tag: "a".into(),
                    simple_value: Some(0.0),
                }],
            })),
        };
        // step: field 2 varint 3; summary: field 5, 10 bytes; value: field 1, 8 bytes;
        // tag: field 1 "a"; simple_value: field 2 fixed32 0.0 (kept although it is 0).
        assert_eq!(
            event.encode_to_vec(),
            [0x10, 3, 0x2a, 10, 0x0a, 8, 0x0a, 1, b'a', 0x15, 0, 0, 0, 0]
        );
    }
}
