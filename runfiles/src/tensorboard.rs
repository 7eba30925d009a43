//! TensorBoard event files: the learner's scalars in the run folder
//! (`RUN/events.out.tfevents.<time>.autopractice`), for `tensorboard
//! --logdir runs/` or `wandb sync`.
//!
//! The format is TensorFlow's TFRecord framing around protobuf `Event`
//! messages: per record, the payload's length (u64, little-endian), the
//! masked CRC-32C of those 8 bytes, the payload, and the payload's masked
//! CRC-32C. The first event names the file version (`brain.Event:2`);
//! each later one holds one summary of scalar values (`simple_value`) at
//! one step. The messages below carry only the fields written here, with
//! TensorFlow's field numbers (`event.proto`, `summary.proto`).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use prost::Message;

/// How an event file's name starts (TensorBoard looks for `tfevents`).
pub const EVENTS_PREFIX: &str = "events.out.tfevents.";

/// The file version the first event names.
const FILE_VERSION: &str = "brain.Event:2";

/// `tensorflow.Event`, the fields written here.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Event {
    /// Seconds since the Unix epoch.
    #[prost(double, tag = "1")]
    pub wall_time: f64,
    /// The step (here: transitions taken in).
    #[prost(int64, tag = "2")]
    pub step: i64,
    /// The first event's file version (one of `Event`'s `what`).
    #[prost(string, optional, tag = "3")]
    pub file_version: Option<String>,
    /// The scalars (another of `what`).
    #[prost(message, optional, tag = "5")]
    pub summary: Option<Summary>,
}

/// `tensorflow.Summary`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Summary {
    /// One value per tag.
    #[prost(message, repeated, tag = "1")]
    pub value: Vec<SummaryValue>,
}

/// `tensorflow.Summary.Value`, scalar only.
#[derive(Clone, PartialEq, prost::Message)]
pub struct SummaryValue {
    /// The scalar's name (`metrics/critic_loss`).
    #[prost(string, tag = "1")]
    pub tag: String,
    /// The value (one of `Value`'s `value`).
    #[prost(float, optional, tag = "2")]
    pub simple_value: Option<f32>,
}

/// Why an event file could not be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot write the TensorBoard event file {path}: {source}")]
pub struct EventsError {
    /// The file.
    pub path: PathBuf,
    /// What the OS said.
    pub source: std::io::Error,
}

/// An event file being written; each [`EventWriter::scalars`] call is
/// flushed, so a crash loses nothing written before it.
#[derive(Debug)]
pub struct EventWriter {
    out: BufWriter<File>,
    path: PathBuf,
}

impl EventWriter {
    /// Creates a new event file in `dir` (a restarted learner writes a
    /// file of its own; TensorBoard reads them all).
    pub fn create(dir: &Path) -> Result<Self, EventsError> {
        let now = wall_time();
        let mut name = format!("{EVENTS_PREFIX}{}.autopractice", now as u64);
        let mut path = dir.join(&name);
        let mut n = 1;
        while path.exists() {
            n += 1;
            name = format!("{EVENTS_PREFIX}{}.autopractice.{n}", now as u64);
            path = dir.join(&name);
        }
        let file = File::create(&path).map_err(|source| EventsError {
            path: path.clone(),
            source,
        })?;
        let mut w = Self {
            out: BufWriter::new(file),
            path,
        };
        w.write(&Event {
            wall_time: now,
            step: 0,
            file_version: Some(FILE_VERSION.to_owned()),
            summary: None,
        })?;
        Ok(w)
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// One event at `step` holding `values` as scalars named
    /// `prefix/name`; non-finite values are left out (TensorBoard draws
    /// them as gaps either way).
    pub fn scalars<'a>(
        &mut self,
        prefix: &str,
        step: u64,
        values: impl IntoIterator<Item = (&'a str, f64)>,
    ) -> Result<(), EventsError> {
        let value = values
            .into_iter()
            .filter(|(_, v)| v.is_finite())
            .map(|(name, v)| SummaryValue {
                tag: format!("{prefix}/{name}"),
                simple_value: Some(v as f32),
            })
            .collect();
        self.write(&Event {
            wall_time: wall_time(),
            step: i64::try_from(step).unwrap_or(i64::MAX),
            file_version: None,
            summary: Some(Summary { value }),
        })
    }

    fn write(&mut self, event: &Event) -> Result<(), EventsError> {
        let record = frame(&event.encode_to_vec());
        self.out
            .write_all(&record)
            .and_then(|()| self.out.flush())
            .map_err(|source| EventsError {
                path: self.path.clone(),
                source,
            })
    }
}

/// One TFRecord: length, its masked CRC, the payload, its masked CRC.
pub fn frame(payload: &[u8]) -> Vec<u8> {
    let len = (payload.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(payload.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc(&len).to_le_bytes());
    out.extend_from_slice(payload);
    out.extend_from_slice(&masked_crc(payload).to_le_bytes());
    out
}

/// TFRecord's masked CRC-32C.
fn masked_crc(data: &[u8]) -> u32 {
    let crc = crc32c(data);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// CRC-32C (Castagnoli, reflected polynomial 0x82F63B78), bit by bit
/// through a table built once.
pub fn crc32c(data: &[u8]) -> u32 {
    static TABLE: std::sync::OnceLock<[u32; 256]> = std::sync::OnceLock::new();
    let table = TABLE.get_or_init(|| {
        let mut t = [0u32; 256];
        for (i, entry) in t.iter_mut().enumerate() {
            let mut c = i as u32;
            for _ in 0..8 {
                c = if c & 1 == 1 {
                    (c >> 1) ^ 0x82f6_3b78
                } else {
                    c >> 1
                };
            }
            *entry = c;
        }
        t
    });
    !data.iter().fold(!0u32, |c, &b| {
        table[((c ^ u32::from(b)) & 0xff) as usize] ^ (c >> 8)
    })
}

fn wall_time() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// The numeric fields of a CSV line under its header, by name (`true`
/// and `false` as 1 and 0; any other field that is not a number is left
/// out): how the learner's rows, written for `metrics.csv`, become
/// scalars without a second list of their columns.
pub fn csv_fields<'a>(header: &'a str, line: &'a str) -> Vec<(&'a str, f64)> {
    header
        .split(',')
        .zip(line.split(','))
        .filter_map(|(name, v)| {
            let v = match v.trim() {
                "true" => 1.0,
                "false" => 0.0,
                v => v.parse::<f64>().ok()?,
            };
            Some((name, v))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_matches_the_standard_check_value() {
        assert_eq!(crc32c(b"123456789"), 0xe306_9283);
        assert_eq!(crc32c(b""), 0);
    }

    #[test]
    fn a_record_frames_its_payload_with_two_checksums() {
        let r = frame(b"abc");
        assert_eq!(r.len(), 8 + 4 + 3 + 4);
        assert_eq!(&r[..8], &3u64.to_le_bytes());
        assert_eq!(&r[12..15], b"abc");
        assert_eq!(
            u32::from_le_bytes(r[15..19].try_into().expect("4 bytes")),
            masked_crc(b"abc")
        );
    }

    #[test]
    fn events_read_back_in_order() {
        let dir = std::env::temp_dir().join(format!("tb-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let mut w = EventWriter::create(&dir).expect("create");
        w.scalars("metrics", 40, [("critic_loss", 0.5), ("bad", f64::NAN)])
            .expect("write");
        let bytes = std::fs::read(w.path()).expect("read");
        let mut events = Vec::new();
        let mut at = 0;
        while at < bytes.len() {
            let len = u64::from_le_bytes(bytes[at..at + 8].try_into().expect("8")) as usize;
            events.push(Event::decode(&bytes[at + 12..at + 12 + len]).expect("event"));
            at += 16 + len;
        }
        assert_eq!(events.len(), 2);
        assert_eq!(events[0].file_version.as_deref(), Some(FILE_VERSION));
        let s = events[1].summary.as_ref().expect("summary");
        assert_eq!(events[1].step, 40);
        assert_eq!(s.value.len(), 1);
        assert_eq!(s.value[0].tag, "metrics/critic_loss");
        assert_eq!(s.value[0].simple_value, Some(0.5));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn csv_lines_become_named_numbers() {
        assert_eq!(
            csv_fields("a,b,c,d", "1,x,2.5,true"),
            vec![("a", 1.0), ("c", 2.5), ("d", 1.0)]
        );
    }
}
