//! What the learner holds of each actor, and the journal that makes it
//! durable between checkpoints.
//!
//! - [`Ledger`]: per publisher (an actor process), which sequence numbers
//!   the learner has taken in: everything below `next` except the holes a
//!   gap left. A number is taken once: a second delivery of it (an actor
//!   sending again what a restarted learner had not made durable) is a
//!   duplicate. The ledgers travel in the checkpoint.
//! - [`Journal`]: every transition taken in is appended (header fields,
//!   payload, CRC-32) and fsynced in batches of at most [`SYNC_EVERY`]
//!   records or [`SYNC_AFTER`]; a checkpoint holds everything before it, so
//!   the journal starts empty after each one. A learner killed at any point
//!   resumes from its checkpoint plus the journal's intact records; what
//!   was not yet fsynced the actors still hold and send again.
//!
//! Record: `u32` body length, `u32` CRC-32 of the body, then the body: the
//! publisher id (16 bytes), the header's fields in order (little endian),
//! the payload. A torn last record (a kill mid-write) is dropped.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use shm_schemas::{FrameLayout, TransitionFlags, TransitionHeader};

/// The journal's file in a run folder.
pub use runfiles::JOURNAL_FILE;

/// Records appended before the journal is fsynced.
pub const SYNC_EVERY: usize = 64;

/// The longest a record waits for its fsync.
pub const SYNC_AFTER: Duration = Duration::from_millis(50);

/// The widest gap whose numbers are kept as holes to be filled by a second
/// delivery; a wider one is counted lost at once.
pub const MAX_HOLE: u64 = 1 << 20;

/// What the learner has taken in of one publisher.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Ledger {
    /// The actor the publisher belongs to.
    pub actor_id: u32,
    /// One past the highest sequence number taken in.
    pub next: u64,
    /// Numbers below `next` not taken in, as `[start, end)` ranges.
    pub holes: Vec<(u64, u64)>,
    /// Numbers given up as lost (a gap wider than [`MAX_HOLE`]).
    pub lost: u64,
}

impl Ledger {
    /// Takes in `seq`: `true` when it is new, `false` for a second delivery.
    pub fn admit(&mut self, seq: u64) -> bool {
        if seq >= self.next {
            let gap = seq - self.next;
            if gap > MAX_HOLE {
                self.lost += gap;
            } else if gap > 0 {
                self.holes.push((self.next, seq));
            }
            self.next = seq + 1;
            return true;
        }
        let Some(k) = self.holes.iter().position(|&(a, b)| a <= seq && seq < b) else {
            return false;
        };
        let (a, b) = self.holes.remove(k);
        for part in [(a, seq), (seq + 1, b)] {
            if part.0 < part.1 {
                self.holes.push(part);
            }
        }
        self.holes.sort_unstable();
        true
    }

    /// Every number below this one is taken in.
    pub fn low_water(&self) -> u64 {
        self.holes.first().map_or(self.next, |&(a, _)| a)
    }

    /// Numbers not taken in (holes) plus those given up.
    pub fn missing(&self) -> u64 {
        self.lost + self.holes.iter().map(|(a, b)| b - a).sum::<u64>()
    }
}

/// The ledgers of every publisher, by publisher id.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Ledgers(pub BTreeMap<u128, Ledger>);

impl Ledgers {
    /// Takes in `seq` of publisher `origin` (actor `actor_id`).
    pub fn admit(&mut self, origin: u128, actor_id: u32, seq: u64) -> bool {
        let l = self.0.entry(origin).or_insert_with(|| Ledger {
            actor_id,
            ..Ledger::default()
        });
        l.admit(seq)
    }

    /// Missing numbers over every publisher.
    pub fn missing(&self) -> u64 {
        self.0.values().map(Ledger::missing).sum()
    }

    /// The checkpoint's form (publisher ids as strings: JSON has no u128).
    pub fn to_meta(&self) -> Vec<(String, Ledger)> {
        self.0
            .iter()
            .map(|(o, l)| (o.to_string(), l.clone()))
            .collect()
    }

    /// Back from [`Ledgers::to_meta`].
    pub fn from_meta(meta: &[(String, Ledger)]) -> Result<Self, String> {
        let mut out = BTreeMap::new();
        for (o, l) in meta {
            let origin: u128 = o
                .parse()
                .map_err(|_| format!("ledger of publisher {o:?}: not a publisher id"))?;
            out.insert(origin, l.clone());
        }
        Ok(Self(out))
    }
}

/// Why the journal could not be written or read.
#[derive(Debug, thiserror::Error)]
#[error("journal {path}: {source}")]
pub struct JournalError {
    /// The file.
    pub path: PathBuf,
    /// What the OS said.
    pub source: std::io::Error,
}

/// One journaled transition.
#[derive(Debug, Clone, PartialEq)]
pub struct Record {
    /// The publisher that sent it.
    pub origin: u128,
    /// Its header (the layout is the learner's own, not journaled).
    pub header: TransitionHeader,
    /// Its payload.
    pub payload: Vec<u8>,
}

/// The append side of the journal.
#[derive(Debug)]
pub struct Journal {
    path: PathBuf,
    file: std::fs::File,
    unsynced: usize,
    oldest_unsynced: Option<Instant>,
    buf: Vec<u8>,
}

impl Journal {
    /// Opens `path` for appending, cut back to its last intact record (a
    /// torn tail from a kill mid-write is dropped).
    pub fn open(path: &Path) -> Result<Self, JournalError> {
        let err = |source| JournalError {
            path: path.to_owned(),
            source,
        };
        let intact = match std::fs::read(path) {
            Ok(bytes) => scan(&bytes).1,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => 0,
            Err(e) => return Err(err(e)),
        };
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(err)?;
        file.set_len(intact as u64).map_err(err)?;
        file.sync_all().map_err(err)?;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::File::open(dir)
                .and_then(|d| d.sync_all())
                .map_err(err)?;
        }
        Ok(Self {
            path: path.to_owned(),
            file,
            unsynced: 0,
            oldest_unsynced: None,
            buf: Vec::new(),
        })
    }

    /// Appends one transition (not yet durable: see [`Journal::sync_if_due`]).
    pub fn append(
        &mut self,
        origin: u128,
        header: &TransitionHeader,
        payload: &[u8],
    ) -> Result<(), JournalError> {
        self.buf.clear();
        self.buf.extend_from_slice(&[0u8; 8]);
        self.buf.extend_from_slice(&origin.to_le_bytes());
        encode_header(header, &mut self.buf);
        self.buf.extend_from_slice(payload);
        let body_len = (self.buf.len() - 8) as u32;
        let crc = crc32fast::hash(&self.buf[8..]);
        self.buf[..4].copy_from_slice(&body_len.to_le_bytes());
        self.buf[4..8].copy_from_slice(&crc.to_le_bytes());
        self.file
            .write_all(&self.buf)
            .map_err(|source| JournalError {
                path: self.path.clone(),
                source,
            })?;
        self.unsynced += 1;
        self.oldest_unsynced.get_or_insert_with(Instant::now);
        Ok(())
    }

    /// Fsyncs when [`SYNC_EVERY`] records or [`SYNC_AFTER`] have gone by
    /// since the last fsync; `true` when it did (everything appended is
    /// durable now).
    pub fn sync_if_due(&mut self) -> Result<bool, JournalError> {
        let due = self.unsynced >= SYNC_EVERY
            || self
                .oldest_unsynced
                .is_some_and(|t| t.elapsed() >= SYNC_AFTER);
        if due {
            self.sync().map(|()| true)
        } else {
            Ok(false)
        }
    }

    /// Fsyncs what was appended.
    pub fn sync(&mut self) -> Result<(), JournalError> {
        if self.unsynced == 0 {
            return Ok(());
        }
        self.file.sync_data().map_err(|source| JournalError {
            path: self.path.clone(),
            source,
        })?;
        self.unsynced = 0;
        self.oldest_unsynced = None;
        Ok(())
    }

    /// Empties the journal: a checkpoint now holds everything in it.
    pub fn restart(&mut self) -> Result<(), JournalError> {
        let err = |source| JournalError {
            path: self.path.clone(),
            source,
        };
        self.file.set_len(0).map_err(err)?;
        self.file.sync_all().map_err(err)?;
        self.unsynced = 0;
        self.oldest_unsynced = None;
        Ok(())
    }
}

/// The intact records of the journal at `path` (none when it does not
/// exist), with `layout` as each header's layout.
pub fn read(path: &Path, layout: FrameLayout) -> Result<Vec<Record>, JournalError> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(source) => {
            return Err(JournalError {
                path: path.to_owned(),
                source,
            });
        }
    };
    let (records, _) = scan(&bytes);
    Ok(records
        .into_iter()
        .filter_map(|body| decode_record(body, layout))
        .collect())
}

/// The intact record bodies of `bytes`, and the length they cover.
fn scan(bytes: &[u8]) -> (Vec<&[u8]>, usize) {
    let mut out = Vec::new();
    let mut at = 0usize;
    while bytes.len() - at >= 8 {
        let word =
            |k: usize| u32::from_le_bytes([bytes[k], bytes[k + 1], bytes[k + 2], bytes[k + 3]]);
        let (len, crc) = (word(at) as usize, word(at + 4));
        let Some(body) = bytes.get(at + 8..at + 8 + len) else {
            break;
        };
        if crc32fast::hash(body) != crc {
            break;
        }
        out.push(body);
        at += 8 + len;
    }
    (out, at)
}

const HEADER_BYTES: usize = 4
    + 4
    + 8 * 4
    + 4
    + 1
    + 1
    + 1
    + 1
    + 4
    + 4 * (2 * shm_schemas::MAX_OBS_DIM + 2 * shm_schemas::MAX_ACTION_DIM);

fn encode_header(h: &TransitionHeader, out: &mut Vec<u8>) {
    out.extend_from_slice(&h.schema_version.to_le_bytes());
    out.extend_from_slice(&h.actor_id.to_le_bytes());
    for v in [h.publisher_seq, h.episode, h.policy_version, h.sent_ns] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&h.step.to_le_bytes());
    out.extend_from_slice(&[h.controller, h.flags.0, h.obs_dim, h.action_dim]);
    out.extend_from_slice(&h.reward.to_le_bytes());
    for a in [
        &h.obs[..],
        &h.next_obs[..],
        &h.action[..],
        &h.prior_action[..],
    ] {
        for v in a {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
}

fn decode_record(body: &[u8], layout: FrameLayout) -> Option<Record> {
    if body.len() < 16 + HEADER_BYTES {
        return None;
    }
    let origin = u128::from_le_bytes(body[..16].try_into().ok()?);
    let mut at = 16;
    let mut take = |n: usize| {
        let s = &body[at..at + n];
        at += n;
        s
    };
    let u32_of = |s: &[u8]| u32::from_le_bytes([s[0], s[1], s[2], s[3]]);
    let u64_of = |s: &[u8]| {
        let mut w = [0u8; 8];
        w.copy_from_slice(s);
        u64::from_le_bytes(w)
    };
    let mut h = TransitionHeader {
        schema_version: u32_of(take(4)),
        actor_id: u32_of(take(4)),
        publisher_seq: u64_of(take(8)),
        episode: u64_of(take(8)),
        policy_version: u64_of(take(8)),
        sent_ns: u64_of(take(8)),
        step: u32_of(take(4)),
        layout,
        ..TransitionHeader::default()
    };
    let small = take(4);
    h.controller = small[0];
    h.flags = TransitionFlags(small[1]);
    (h.obs_dim, h.action_dim) = (small[2], small[3]);
    h.reward = f32::from_le_bytes(take(4).try_into().ok()?);
    for a in [
        &mut h.obs[..],
        &mut h.next_obs[..],
        &mut h.action[..],
        &mut h.prior_action[..],
    ] {
        for v in a.iter_mut() {
            *v = f32::from_le_bytes(take(4).try_into().ok()?);
        }
    }
    Some(Record {
        origin,
        header: h,
        payload: body[at..].to_vec(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_number_is_taken_once_and_gaps_wait_for_a_second_delivery() {
        let mut l = Ledger::default();
        assert!(l.admit(0) && l.admit(1));
        assert!(!l.admit(1), "a second delivery");
        assert!(l.admit(5), "a gap: 2, 3, 4 are holes");
        assert_eq!((l.low_water(), l.missing()), (2, 3));
        assert!(l.admit(3) && !l.admit(3));
        assert_eq!(l.holes, vec![(2, 3), (4, 5)]);
        assert!(l.admit(2) && l.admit(4));
        assert_eq!((l.low_water(), l.missing()), (6, 0));
        assert!(l.admit(6 + MAX_HOLE + 1));
        assert_eq!(l.missing(), MAX_HOLE + 1, "a wide gap is lost at once");
    }

    fn header(seq: u64) -> TransitionHeader {
        let mut h = TransitionHeader {
            actor_id: 3,
            publisher_seq: seq,
            episode: 7,
            policy_version: 9,
            step: 2,
            reward: -0.5,
            flags: TransitionFlags::TRUNCATED,
            ..TransitionHeader::default()
        };
        h.set_vectors(
            &[0.1, 0.2],
            &[0.3, 0.4],
            &[1.0, -1.0, 0.5],
            &[0.0, 0.2, 0.0],
        )
        .expect("fits");
        h
    }

    #[test]
    fn the_journal_gives_back_its_intact_records_and_drops_a_torn_tail() {
        let dir = std::env::temp_dir().join(format!("journal-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join(JOURNAL_FILE);
        std::fs::remove_file(&path).ok();
        let mut j = Journal::open(&path).expect("open");
        let origin = u128::MAX - 5;
        for seq in 0..3 {
            j.append(origin, &header(seq), &[seq as u8; 10])
                .expect("append");
        }
        j.sync().expect("sync");
        let back = read(&path, FrameLayout::empty()).expect("read");
        assert_eq!(back.len(), 3);
        assert_eq!(back[1].origin, origin);
        assert_eq!(back[1].header, header(1));
        assert_eq!(back[2].payload, vec![2u8; 10]);
        // A kill mid-write: half a record at the end.
        let mut bytes = std::fs::read(&path).expect("bytes");
        let whole = bytes.len();
        bytes.extend_from_within(..20);
        std::fs::write(&path, &bytes).expect("write");
        assert_eq!(read(&path, FrameLayout::empty()).expect("read").len(), 3);
        // Reopening cuts it off, and appending goes on after the intact ones.
        let mut j = Journal::open(&path).expect("reopen");
        assert_eq!(std::fs::metadata(&path).expect("meta").len(), whole as u64);
        j.append(origin, &header(3), &[]).expect("append");
        j.sync().expect("sync");
        assert_eq!(read(&path, FrameLayout::empty()).expect("read").len(), 4);
        j.restart().expect("restart");
        assert!(read(&path, FrameLayout::empty()).expect("read").is_empty());
        std::fs::remove_dir_all(&dir).ok();
    }
}
