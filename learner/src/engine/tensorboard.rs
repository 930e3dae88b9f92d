//! TensorBoard event files: the run's scalars in `tb/`, so that
//! `tensorboard --logdir runs/` shows every run's curves, live.
//!
//! An event file is a TFRecord file of `Event` protobuf messages: a first
//! event with `file_version = "brain.Event:2"`, then one event per row, its
//! `Summary` holding one `simple_value` per scalar. The two messages are
//! declared here with prost's derive (the fields TensorBoard reads, with their
//! numbers from tensorflow's `event.proto` and `summary.proto`); the TFRecord
//! framing (length, masked CRC-32C of the length, data, masked CRC-32C of the
//! data) is a dozen lines over the `crc32c` crate. The crates that write
//! event files are not used: `tensorboard-rs` pulls protobuf 2 and `image`
//! 0.23, `tboard` needs `protoc` at build time and writes a scalar's name as
//! `node_name`, not `tag`; prost and crc32c are the well-kept parts they
//! would bring anyway.

use prost::Message;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The run directory's folder of event files.
pub const TB_DIR: &str = "tb";

/// tensorflow's `Event` (event.proto): only the fields written here.
#[derive(Clone, PartialEq, prost::Message)]
struct Event {
    #[prost(double, tag = "1")]
    wall_time: f64,
    #[prost(int64, tag = "2")]
    step: i64,
    #[prost(oneof = "What", tags = "3, 5")]
    what: Option<What>,
}

#[derive(Clone, PartialEq, prost::Oneof)]
enum What {
    #[prost(string, tag = "3")]
    FileVersion(String),
    #[prost(message, tag = "5")]
    Summary(Summary),
}

/// tensorflow's `Summary` (summary.proto).
#[derive(Clone, PartialEq, prost::Message)]
struct Summary {
    #[prost(message, repeated, tag = "1")]
    value: Vec<Value>,
}

/// `Summary.Value`: `simple_value` is a member of a oneof there, so it is
/// written even when it is 0 (hence `optional`).
#[derive(Clone, PartialEq, prost::Message)]
struct Value {
    #[prost(string, tag = "1")]
    tag: String,
    #[prost(float, optional, tag = "2")]
    simple_value: Option<f32>,
}

/// TFRecord's masked CRC-32C.
fn masked_crc(bytes: &[u8]) -> u32 {
    let crc = crc32c::crc32c(bytes);
    (crc.rotate_right(15)).wrapping_add(0xa282_ead8)
}

/// One TFRecord: `u64` LE length, its masked CRC, the data, the data's masked CRC.
fn record(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc(data).to_le_bytes());
    out
}

fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// The host's name (`gethostname(2)`), as TensorBoard's writers put it in file names.
fn hostname() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: the buffer is valid for its length; gethostname writes at most that.
    let rc = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    let name = String::from_utf8_lossy(&buf[..end]).replace('/', "_");
    if rc != 0 || name.is_empty() {
        "localhost".into()
    } else {
        name
    }
}

/// Appends events to one new event file in a folder.
pub struct EventWriter {
    file: File,
    path: PathBuf,
}

impl EventWriter {
    /// Creates `dir` if needed and in it `events.out.tfevents.<unix secs>.<hostname>`
    /// (with `.1`, `.2`, ... after it if that name is taken: an earlier attempt's
    /// file is never overwritten), and writes the file-version event.
    pub fn create(dir: &Path) -> std::io::Result<EventWriter> {
        std::fs::create_dir_all(dir)?;
        let now = unix_now();
        let base = format!("events.out.tfevents.{}.{}", now as u64, hostname());
        let mut n = 0;
        let (file, path) = loop {
            let name = if n == 0 {
                base.clone()
            } else {
                format!("{base}.{n}")
            };
            let path = dir.join(name);
            match OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(file) => break (file, path),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => n += 1,
                Err(e) => return Err(e),
            }
        };
        let mut w = EventWriter { file, path };
        w.write_event(Event {
            wall_time: now,
            step: 0,
            what: Some(What::FileVersion("brain.Event:2".into())),
        })?;
        Ok(w)
    }

    /// The event file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// One event at `step` with a scalar per `(tag, value)` (as f32, TensorBoard's
    /// `simple_value`); non-finite values are left out, as metrics.csv leaves
    /// them empty. The record is written with one `write` and flushed, so a
    /// live TensorBoard sees it at once.
    pub fn scalars<'a>(
        &mut self,
        step: i64,
        values: impl IntoIterator<Item = (&'a str, f64)>,
    ) -> std::io::Result<()> {
        let value: Vec<Value> = values
            .into_iter()
            .filter(|(_, v)| v.is_finite())
            .map(|(tag, v)| Value {
                tag: tag.to_string(),
                simple_value: Some(v as f32),
            })
            .collect();
        if value.is_empty() {
            return Ok(());
        }
        self.write_event(Event {
            wall_time: unix_now(),
            step,
            what: Some(What::Summary(Summary { value })),
        })
    }

    fn write_event(&mut self, event: Event) -> std::io::Result<()> {
        self.file.write_all(&record(&event.encode_to_vec()))?;
        self.file.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_and_its_mask_match_tfrecord() {
        // CRC-32C's check value (RFC 3720's polynomial).
        assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283);
        // tensorboard's masked_crc32c(b"123456789") (its python stub, 2.21.0).
        assert_eq!(masked_crc(b"123456789"), 0xc78a_b0e5);
        let r = record(b"abc");
        assert_eq!(r.len(), 8 + 4 + 3 + 4);
        assert_eq!(&r[..8], &3u64.to_le_bytes());
        assert_eq!(&r[12..15], b"abc");
    }

    #[test]
    fn events_encode_as_tensorflow_does() {
        // tensorboard's event_pb2 (2.21.0) serialises Event(wall_time=1.5, step=7,
        // summary=Summary(value=[Value(tag="a", simple_value=0.0)])) as
        // 09000000000000f83f10072a0a0a080a01611500000000: a zero simple_value
        // is still written (field 2, fixed32).
        let e = Event {
            wall_time: 1.5,
            step: 7,
            what: Some(What::Summary(Summary {
                value: vec![Value {
                    tag: "a".into(),
                    simple_value: Some(0.0),
                }],
            })),
        };
        let want: Vec<u8> = [
            &[0x09][..],
            &1.5f64.to_le_bytes(),
            &[0x10, 0x07, 0x2a, 0x0a, 0x0a, 0x08, 0x0a, 0x01, b'a', 0x15],
            &0.0f32.to_le_bytes(),
        ]
        .concat();
        assert_eq!(e.encode_to_vec(), want);
    }

    #[test]
    fn file_name_and_no_overwrite() {
        let dir = tempfile::tempdir().unwrap();
        let a = EventWriter::create(dir.path()).unwrap();
        let b = EventWriter::create(dir.path()).unwrap();
        assert_ne!(a.path(), b.path());
        let name = a.path().file_name().unwrap().to_str().unwrap();
        assert!(name.starts_with("events.out.tfevents."), "{name}");
        let secs: u64 = name.split('.').nth(3).unwrap().parse().unwrap();
        assert!(secs > 1_700_000_000, "{name}");
    }
}
