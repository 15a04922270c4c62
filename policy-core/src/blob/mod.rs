//! The firmware blob: its byte layout (`layout`), tensor identities (`tensor_id`), the tensor
//! list a config implies (`tensors`), the config record, the tensor table, the validated
//! views of the tensors, and (with `std`) the writer. The byte layout is specified in
//! `weights/README.md`. This file only names the parts; inside the crate, code imports the
//! part it needs, so that the facade's re-exports form no import circle.

pub(crate) mod layout;
pub(crate) mod record;
pub(crate) mod table;
pub(crate) mod tensor_id;
pub(crate) mod tensors;
pub(crate) mod views;
#[cfg(feature = "std")]
mod writer;

pub use layout::{
    align_up, entry_offset, field, header_size, BASE_VERSION, CHECKSUM_START, CONFIG_OFFSET,
    CONFIG_SIZE, ENTRY_SIZE, FORMAT_VERSION, MAGIC, MAX_TENSORS, OLDEST_READABLE_VERSION,
    TABLE_OFFSET, TENSOR_ALIGN,
};
pub use record::{decode_config, encode_config};
pub use tensor_id::TensorId;
pub use tensors::{
    blob_size, blob_size_of, expected_tensors, written_version, Dtype, TensorList, TensorSpec,
};
#[cfg(feature = "std")]
pub use writer::{write, TensorData};

#[cfg(test)]
mod tests {
    use super::field::{self, entry, record};
    use super::*;

    /// The named ranges tile their structure with no gap or overlap, as weights/README.md
    /// lays it out.
    #[test]
    fn field_ranges_tile_the_header_the_entry_and_the_record() {
        let header = [
            field::MAGIC,
            field::VERSION,
            field::HEADER_SIZE,
            field::TOTAL_SIZE,
            field::CHECKSUM,
            field::CONFIG,
            field::TENSOR_COUNT,
        ];
        let entry = [
            entry::ID,
            entry::DTYPE..entry::DTYPE + 1,
            entry::RESERVED..entry::RESERVED + 1,
            entry::ROWS,
            entry::COLS,
            entry::OFFSET,
            entry::LENGTH,
        ];
        let record = [
            record::PROJECTOR..record::PROJECTOR + 1,
            record::PROJECTOR_FLAGS..record::PROJECTOR_FLAGS + 1,
            record::ACTIVATION..record::ACTIVATION + 1,
            record::FLAGS..record::FLAGS + 1,
            record::TOKENS,
            record::EMBED_DIM,
            record::READOUTS,
            record::HEADS,
            record::QK_DIM,
            record::VISUAL_DIM,
            record::ODOM_DIM,
            record::NUM_ACTIONS,
            record::ACTION_EMBED_DIM,
            record::GOAL_DIM,
            record::HIDDEN_SIZE,
            record::NUM_LAYERS,
            record::RESET_RADIUS,
            record::RESERVED,
        ];
        for (ranges, end) in [
            (&header[..], field::TABLE),
            (&entry[..], ENTRY_SIZE),
            (&record[..], CONFIG_SIZE),
        ] {
            let mut at = 0;
            for r in ranges {
                assert_eq!(r.start, at, "{r:?}");
                at = r.end;
            }
            assert_eq!(at, end);
        }
        assert_eq!((CONFIG_OFFSET, CONFIG_SIZE, TABLE_OFFSET), (20, 64, 84));
        assert_eq!((CHECKSUM_START, ENTRY_SIZE, header_size(2)), (20, 20, 128));
    }
}
