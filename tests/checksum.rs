//! policy-core's slicing-by-8 CRC-32 (the blob checksum, and firmware-bridge's frame CRC)
//! against the `crc` crate's CRC-32/ISO-HDLC, zlib's `crc32`.

use crc::{Crc, CRC_32_ISO_HDLC};
use policy_core::checksum::crc32;
use proptest::prelude::*;

const REFERENCE: Crc<u32> = Crc::<u32>::new(&CRC_32_ISO_HDLC);

#[test]
fn check_value() {
    assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    assert_eq!(crc32(b""), 0);
}

proptest! {
    #[test]
    fn matches_the_crc_crate(data in prop::collection::vec(any::<u8>(), 0..300)) {
        prop_assert_eq!(crc32(&data), REFERENCE.checksum(&data));
    }
}
