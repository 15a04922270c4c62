//! The frame check: CRC-32 (IEEE 802.3, as zlib's `crc32`), appended little-endian. COBS finds
//! frame boundaries, not errors; this finds the errors. policy-core already carries a
//! slicing-by-8 implementation for its blob checksum, so the bridge reuses it instead of
//! adding a second table to flash.

/// Bytes the check adds to a packet.
pub const CRC_LEN: usize = 4;

pub fn crc32(data: &[u8]) -> u32 {
    policy_core::checksum::crc32(data)
}

/// Splits `packet` into body and trailing CRC and checks it. `None` when the packet is too short
/// or the check fails.
pub fn verify(packet: &[u8]) -> Option<&[u8]> {
    let split = packet.len().checked_sub(CRC_LEN)?;
    let (body, tail) = packet.split_at(split);
    let stored = u32::from_le_bytes(tail.try_into().ok()?);
    (crc32(body) == stored).then_some(body)
}
