//! The weights message: the actor network's safetensors bytes as a `[u8]`
//! payload behind a header that carries its version and checksum.

use iceoryx2::prelude::ZeroCopySend;

use crate::SCHEMA_VERSION;

/// The user header of every weights sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("autopractice::WeightsHeader")]
#[repr(C)]
pub struct WeightsHeader {
    /// Must equal [`SCHEMA_VERSION`].
    pub schema_version: u32,
    /// CRC-32 of the payload, see [`weights_checksum`].
    pub checksum: u32,
    /// Policy version: the learner's update count when these weights were taken.
    pub version: u64,
    /// Payload length in bytes.
    pub byte_len: u64,
    /// Host monotonic time at publish.
    pub published_ns: u64,
}

impl Default for WeightsHeader {
    fn default() -> Self {
        Self::for_payload(0, &[], 0)
    }
}

impl WeightsHeader {
    /// A header for `bytes` at `version`.
    pub fn for_payload(version: u64, bytes: &[u8], published_ns: u64) -> Self {
        Self {
            schema_version: SCHEMA_VERSION,
            checksum: weights_checksum(bytes),
            version,
            byte_len: bytes.len() as u64,
            published_ns,
        }
    }
}

/// The checksum carried in [`WeightsHeader::checksum`] (CRC-32, IEEE).
pub fn weights_checksum(bytes: &[u8]) -> u32 {
    crc32fast::hash(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_layout_is_stable() {
        assert_eq!(size_of::<WeightsHeader>(), 32);
        assert_eq!(align_of::<WeightsHeader>(), 8);
    }

    #[test]
    fn checksum_changes_with_one_flipped_bit() {
        let bytes = vec![7u8; 4096];
        let mut flipped = bytes.clone();
        flipped[1234] ^= 0x10;
        assert_ne!(weights_checksum(&bytes), weights_checksum(&flipped));
        let h = WeightsHeader::for_payload(42, &bytes, 5);
        assert_eq!(h.byte_len, 4096);
        assert_eq!(h.version, 42);
        assert_eq!(h.checksum, weights_checksum(&bytes));
    }
}
