//! Checkpoint files: one file holding metadata, every tensor of the agent
//! and both replay buffers, with a CRC-32 over everything, written
//! atomically (temporary file, fsync, rename, fsync of the folder).
//!
//! Layout: magic `APCKPT02`, then three length-prefixed blocks (metadata
//! JSON, tensors as safetensors, replay bytes), then the CRC-32 of all the
//! bytes before it.

use std::path::{Path, PathBuf};

const MAGIC: &[u8; 8] = b"APCKPT02";

/// Why a checkpoint could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// The file system failed.
    #[error("checkpoint {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The file is not a checkpoint, is truncated or was corrupted.
    #[error("checkpoint {path} is corrupt or truncated: {why}; refusing to resume from it")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
    /// The contents do not fit this learner's configuration.
    #[error("checkpoint {path} does not fit this configuration: {why}")]
    Mismatch {
        /// The file.
        path: PathBuf,
        /// What differs.
        why: String,
    },
}

/// The three blocks of a checkpoint.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Blocks {
    /// Metadata (JSON).
    pub meta: Vec<u8>,
    /// Tensors (safetensors).
    pub tensors: Vec<u8>,
    /// Replay buffers.
    pub replay: Vec<u8>,
}

/// Writes `blocks` to `path` atomically: a crash leaves the previous
/// checkpoint or the new one, never a torn file.
pub fn write(path: &Path, blocks: &Blocks) -> Result<(), CheckpointError> {
    let io = |source| CheckpointError::Io {
        path: path.to_owned(),
        source,
    };
    let mut bytes = Vec::with_capacity(
        MAGIC.len() + 24 + blocks.meta.len() + blocks.tensors.len() + blocks.replay.len() + 4,
    );
    bytes.extend_from_slice(MAGIC);
    for block in [&blocks.meta, &blocks.tensors, &blocks.replay] {
        bytes.extend_from_slice(&(block.len() as u64).to_le_bytes());
        bytes.extend_from_slice(block);
    }
    let crc = crc32fast::hash(&bytes);
    bytes.extend_from_slice(&crc.to_le_bytes());

    crate::atomic::write(path, &bytes).map_err(io)
}

/// Reads and verifies a checkpoint.
pub fn read(path: &Path) -> Result<Blocks, CheckpointError> {
    let bytes = std::fs::read(path).map_err(|source| CheckpointError::Io {
        path: path.to_owned(),
        source,
    })?;
    let corrupt = |why: String| CheckpointError::Corrupt {
        path: path.to_owned(),
        why,
    };
    if bytes.len() < MAGIC.len() + 4 || &bytes[..MAGIC.len()] != MAGIC {
        return Err(corrupt(
            "not an autopractice checkpoint (bad magic)".to_owned(),
        ));
    }
    let (body, tail) = bytes.split_at(bytes.len() - 4);
    let stored = u32::from_le_bytes([tail[0], tail[1], tail[2], tail[3]]);
    let actual = crc32fast::hash(body);
    if stored != actual {
        return Err(corrupt(format!(
            "checksum {actual:#010x} does not match the stored {stored:#010x}"
        )));
    }
    let mut rest = &body[MAGIC.len()..];
    let mut take = || -> Result<Vec<u8>, CheckpointError> {
        if rest.len() < 8 {
            return Err(corrupt("block header cut short".to_owned()));
        }
        let mut len = [0u8; 8];
        len.copy_from_slice(&rest[..8]);
        let len = u64::from_le_bytes(len) as usize;
        if rest.len() - 8 < len {
            return Err(corrupt("block cut short".to_owned()));
        }
        let block = rest[8..8 + len].to_vec();
        rest = &rest[8 + len..];
        Ok(block)
    };
    let meta = take()?;
    let tensors = take()?;
    let replay = take()?;
    Ok(Blocks {
        meta,
        tensors,
        replay,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blocks() -> Blocks {
        Blocks {
            meta: b"{\"a\":1}".to_vec(),
            tensors: vec![1, 2, 3, 4, 5],
            replay: (0..1000u32).map(|i| i as u8).collect(),
        }
    }

    #[test]
    fn round_trip_and_every_kind_of_damage_is_refused() {
        let dir = std::env::temp_dir().join(format!("ckpt-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join(runfiles::CHECKPOINT_FILE);
        write(&path, &blocks()).expect("write");
        assert_eq!(read(&path).expect("read"), blocks());
        assert!(
            !crate::atomic::temp_path(&path).exists(),
            "temporary file renamed away"
        );

        let good = std::fs::read(&path).expect("bytes");
        let mut flipped = good.clone();
        flipped[20] ^= 1;
        std::fs::write(&path, &flipped).expect("write");
        let msg = read(&path).expect_err("flipped bit").to_string();
        assert!(
            msg.contains("checksum") && msg.contains("checkpoint.bin"),
            "{msg}"
        );

        std::fs::write(&path, &good[..good.len() / 2]).expect("write");
        let msg = read(&path).expect_err("truncated").to_string();
        assert!(msg.contains("corrupt or truncated"), "{msg}");

        std::fs::write(&path, b"hello").expect("write");
        assert!(matches!(read(&path), Err(CheckpointError::Corrupt { .. })));
        std::fs::remove_dir_all(&dir).ok();
    }
}
