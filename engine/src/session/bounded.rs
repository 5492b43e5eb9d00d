//! A bounded front door to `mcap::read::parse_record`. mcap 0.26 trusts the length prefix of every
//! string it reads: it reserves the claimed length (up to 4 GiB from a u32) before it finds the record too
//! short, so a 74-byte file made the reader ask for 4 GiB (found by the `session_file` fuzz target,
//! docs/FUZZING.md). Its Attachment parser also slices `body[..len - 4]` without checking that the CRC
//! fits, which panics on a record cut inside it. Every length-prefixed field of the record kinds MCAP
//! defines is walked here first, in the crate's own field order, and a length longer than what is left
//! of the record is refused with the record, the field and its byte offset, before mcap sees it.

use mcap::records::{op, Record};

/// Why a record was refused before parsing: a length field claims more bytes than the record holds.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "{record} record: the length of `{field}` at byte {at} of the record claims {claimed} bytes, \
     but only {available} are left in it"
)]
pub struct FieldLengthError {
    pub record: &'static str,
    pub field: &'static str,
    /// Offset of the length field in the record body (after the opcode and record length).
    pub at: usize,
    pub claimed: u64,
    pub available: u64,
}

/// A refused length or mcap's own parse error.
#[derive(Debug, thiserror::Error)]
pub enum BoundedParseError {
    #[error(transparent)]
    Length(#[from] FieldLengthError),
    /// mcap's chunk reader reserves (and zero-fills) the claimed uncompressed size before it
    /// decompresses a byte: a 100-byte chunk claiming 2 GiB would take 2 GiB of memory.
    #[error(
        "Chunk record: {compressed} bytes of {compression:?} data claim {uncompressed} uncompressed bytes, \
         more than that compression can expand to ({limit})"
    )]
    ChunkSize {
        compression: String,
        compressed: u64,
        uncompressed: u64,
        limit: u64,
    },
    #[error(transparent)]
    Mcap(#[from] mcap::McapError),
}

/// `mcap::read::parse_record` after [`check_lengths`].
pub fn parse_record(opcode: u8, body: &[u8]) -> Result<Record<'_>, BoundedParseError> {
    check_lengths(opcode, body)?;
    Ok(mcap::read::parse_record(opcode, body)?)
}

/// The most a chunk's records can expand to from `compressed` bytes, by format: stored data does not
/// expand; LZ4 encodes at most about 255 bytes per input byte; zstd's densest form is an RLE block, 4 bytes
/// for up to 128 KiB (32768:1), so 65536:1 leaves room. Capped at `record_limit`.
pub fn chunk_expansion_limit(compression: &str, compressed: u64, record_limit: u64) -> u64 {
    let factor: u64 = match compression {
        "" => 1,
        "lz4" => 1 << 10,
        _ => 1 << 16,
    };
    compressed
        .saturating_mul(factor)
        .saturating_add(4096)
        .min(record_limit)
}

/// Refuse a chunk whose claimed uncompressed size its compressed size cannot produce, before mcap's
/// chunk reader reserves it.
pub fn check_chunk_sizes(body: &[u8], record_limit: u64) -> Result<(), BoundedParseError> {
    if let Record::Chunk { header, .. } = parse_record(op::CHUNK, body)? {
        let limit = chunk_expansion_limit(&header.compression, header.compressed_size, record_limit);
        if header.uncompressed_size > limit {
            return Err(BoundedParseError::ChunkSize {
                compression: header.compression,
                compressed: header.compressed_size,
                uncompressed: header.uncompressed_size,
                limit,
            });
        }
    }
    Ok(())
}

/// Walks a record body's fields without allocating. A body too short for a fixed-size field ends the
/// walk with Ok: mcap's own reader then fails on it with an end-of-data error, allocating nothing.
struct Fields<'a> {
    record: &'static str,
    body: &'a [u8],
    pos: usize,
}

/// The body ended inside a fixed-size field: nothing more to check.
struct Short;

impl Fields<'_> {
    fn left(&self) -> usize {
        self.body.len() - self.pos
    }

    fn skip(&mut self, n: usize) -> Result<(), Short> {
        if self.left() < n {
            return Err(Short);
        }
        self.pos += n;
        Ok(())
    }

    fn u32(&mut self) -> Result<(usize, u64), Short> {
        let at = self.pos;
        let b = self.body.get(at..at + 4).ok_or(Short)?;
        self.pos += 4;
        Ok((at, u64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))))
    }

    fn u64(&mut self) -> Result<(usize, u64), Short> {
        let at = self.pos;
        let b = self.body.get(at..at + 8).ok_or(Short)?;
        self.pos += 8;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok((at, u64::from_le_bytes(a)))
    }

    /// A length (read at `at`) must fit in what is left, plus `after` bytes that must follow it.
    fn fits(
        &self,
        field: &'static str,
        at: usize,
        claimed: u64,
        after: usize,
    ) -> Result<(), FieldLengthError> {
        let available = self.left().saturating_sub(after) as u64;
        if claimed > available {
            return Err(FieldLengthError {
                record: self.record,
                field,
                at,
                claimed,
                available,
            });
        }
        Ok(())
    }

    /// A u32 length then that many bytes (MCAP strings and Schema data).
    fn prefixed(&mut self, field: &'static str) -> Step {
        let Ok((at, len)) = self.u32() else {
            return Ok(Err(Short));
        };
        self.fits(field, at, len, 0)?;
        // `fits` bounded len by what is left, so it is a usize and the skip succeeds.
        Ok(self.skip(len as usize))
    }

    /// A u32 byte length then entries of key and value strings, read the way mcap reads them: entries
    /// until the bytes consumed reach the length (an entry may run past it; each string is still checked
    /// against the record).
    fn string_map(&mut self, field: &'static str) -> Step {
        let Ok((at, byte_len)) = self.u32() else {
            return Ok(Err(Short));
        };
        self.fits(field, at, byte_len, 0)?;
        let start = self.pos;
        while ((self.pos - start) as u64) < byte_len {
            if self.prefixed(field)?.is_err() || self.prefixed(field)?.is_err() {
                return Ok(Err(Short));
            }
        }
        Ok(Ok(()))
    }

    /// A u32 byte length then fixed-size entries (integer maps, message index entries): no allocation
    /// follows the length, but a length past the record is still damage worth naming.
    fn fixed_entries(&mut self, field: &'static str) -> Step {
        let Ok((at, byte_len)) = self.u32() else {
            return Ok(Err(Short));
        };
        self.fits(field, at, byte_len, 0)?;
        Ok(self.skip(byte_len as usize))
    }
}

/// Ok(Err(Short)): the body ended inside a fixed-size field; Err: a length field claims too much.
type Step = Result<Result<(), Short>, FieldLengthError>;

fn walk(
    record: &'static str,
    body: &[u8],
    steps: impl FnOnce(&mut Fields) -> Step,
) -> Result<(), FieldLengthError> {
    let mut f = Fields { record, body, pos: 0 };
    steps(&mut f).map(|_| ())
}

/// Check every length field of an MCAP record body against the bytes the body holds.
pub fn check_lengths(opcode: u8, body: &[u8]) -> Result<(), FieldLengthError> {
    // Each arm walks the fields in the order mcap 0.26's records.rs declares them; `?` on a Step
    // refuses a bad length, and a Short ends the walk (Ok).
    macro_rules! fixed {
        ($e:expr) => {
            if let Err(Short) = $e {
                return Ok(Err(Short));
            }
        };
    }
    macro_rules! field {
        ($e:expr) => {
            if let Err(Short) = $e? {
                return Ok(Err(Short));
            }
        };
    }
    match opcode {
        op::HEADER => walk("Header", body, |f| {
            field!(f.prefixed("profile"));
            field!(f.prefixed("library"));
            Ok(Ok(()))
        }),
        op::SCHEMA => walk("Schema", body, |f| {
            fixed!(f.skip(2));
            field!(f.prefixed("name"));
            field!(f.prefixed("encoding"));
            field!(f.prefixed("data"));
            Ok(Ok(()))
        }),
        op::CHANNEL => walk("Channel", body, |f| {
            fixed!(f.skip(4));
            field!(f.prefixed("topic"));
            field!(f.prefixed("message_encoding"));
            field!(f.string_map("metadata"));
            Ok(Ok(()))
        }),
        op::CHUNK => walk("Chunk", body, |f| {
            fixed!(f.skip(8 + 8 + 8 + 4));
            field!(f.prefixed("compression"));
            let Ok((at, len)) = f.u64() else {
                return Ok(Err(Short));
            };
            f.fits("records", at, len, 0)?;
            Ok(Ok(()))
        }),
        op::MESSAGE_INDEX => walk("MessageIndex", body, |f| {
            fixed!(f.skip(2));
            field!(f.fixed_entries("records"));
            Ok(Ok(()))
        }),
        op::CHUNK_INDEX => walk("ChunkIndex", body, |f| {
            fixed!(f.skip(8 * 4));
            field!(f.fixed_entries("message_index_offsets"));
            fixed!(f.skip(8));
            field!(f.prefixed("compression"));
            Ok(Ok(()))
        }),
        op::ATTACHMENT => walk("Attachment", body, |f| {
            fixed!(f.skip(8 + 8));
            field!(f.prefixed("name"));
            field!(f.prefixed("media_type"));
            let Ok((at, len)) = f.u64() else {
                return Ok(Err(Short));
            };
            // The data and then its 4-byte CRC must fit: mcap slices `body[..body.len() - 4]` unchecked.
            f.fits("data", at, len, 4)?;
            if f.left() < 4 {
                return Err(FieldLengthError {
                    record: "Attachment",
                    field: "crc",
                    at: f.pos,
                    claimed: 4,
                    available: f.left() as u64,
                });
            }
            Ok(Ok(()))
        }),
        op::ATTACHMENT_INDEX => walk("AttachmentIndex", body, |f| {
            fixed!(f.skip(8 * 5));
            field!(f.prefixed("name"));
            field!(f.prefixed("media_type"));
            Ok(Ok(()))
        }),
        op::STATISTICS => walk("Statistics", body, |f| {
            fixed!(f.skip(8 + 2 + 4 * 4 + 8 + 8));
            field!(f.fixed_entries("channel_message_counts"));
            Ok(Ok(()))
        }),
        op::METADATA => walk("Metadata", body, |f| {
            field!(f.prefixed("name"));
            field!(f.string_map("metadata"));
            Ok(Ok(()))
        }),
        op::METADATA_INDEX => walk("MetadataIndex", body, |f| {
            fixed!(f.skip(8 + 8));
            field!(f.prefixed("name"));
            Ok(Ok(()))
        }),
        // Footer, Message, Summary Offset, Data End and unknown opcodes have no length-prefixed field
        // that mcap allocates from (a Message's data is the rest of the body).
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn string(s: &[u8]) -> Vec<u8> {
        let mut v = (s.len() as u32).to_le_bytes().to_vec();
        v.extend_from_slice(s);
        v
    }

    #[test]
    fn a_header_string_longer_than_the_record_is_named() {
        let mut body = string(b"softgrasp");
        body.extend_from_slice(&0xff00_0013u32.to_le_bytes());
        body.extend_from_slice(b"abc");
        let e = check_lengths(op::HEADER, &body).unwrap_err();
        assert_eq!(
            e,
            FieldLengthError {
                record: "Header",
                field: "library",
                at: 13,
                claimed: 0xff00_0013,
                available: 3
            }
        );
        assert!(e.to_string().contains("`library` at byte 13"), "{e}");
        assert!(matches!(
            parse_record(op::HEADER, &body),
            Err(BoundedParseError::Length(_))
        ));
    }

    #[test]
    fn valid_records_written_by_mcap_pass() {
        let mut body = string(b"profile");
        body.extend(string(b"lib"));
        assert!(matches!(parse_record(op::HEADER, &body), Ok(Record::Header(_))));
        // Channel with a two-entry metadata map.
        let mut map = Vec::new();
        for s in [&b"k1"[..], b"v1", b"k2", b"v2"] {
            map.extend(string(s));
        }
        let mut ch = vec![1, 0, 2, 0];
        ch.extend(string(b"/topic"));
        ch.extend(string(b"json"));
        ch.extend((map.len() as u32).to_le_bytes());
        ch.extend(map);
        match parse_record(op::CHANNEL, &ch) {
            Ok(Record::Channel(c)) => assert_eq!(c.metadata.len(), 2),
            other => panic!("{other:?}"),
        }
        // A short body is left to mcap, which fails without allocating.
        assert!(matches!(
            parse_record(op::CHANNEL, &ch[..3]),
            Err(BoundedParseError::Mcap(_))
        ));
    }

    #[test]
    fn a_map_string_past_the_record_is_refused() {
        let mut ch = vec![1, 0, 2, 0];
        ch.extend(string(b"/t"));
        ch.extend(string(b"json"));
        ch.extend(8u32.to_le_bytes());
        ch.extend(string(b"k"));
        ch.extend(0x7fff_ffffu32.to_le_bytes());
        let e = check_lengths(op::CHANNEL, &ch).unwrap_err();
        assert_eq!(
            (e.record, e.field, e.claimed),
            ("Channel", "metadata", 0x7fff_ffff)
        );
    }

    /// mcap 0.26 panics (slice index) on an Attachment whose body ends inside the CRC; refused here.
    #[test]
    fn an_attachment_cut_inside_its_crc_is_refused_not_a_panic() {
        let mut body = vec![0u8; 16];
        body.extend(string(b"a.bin"));
        body.extend(string(b"application/octet-stream"));
        body.extend(0u64.to_le_bytes());
        body.extend([0u8; 2]);
        let e = check_lengths(op::ATTACHMENT, &body).unwrap_err();
        assert_eq!((e.field, e.available), ("crc", 2));
        // What the check prevents: mcap 0.26 itself panics on this body. When a newer mcap stops
        // panicking this assertion fails, and the Attachment check here can be revisited.
        let upstream = std::panic::catch_unwind(|| mcap::read::parse_record(op::ATTACHMENT, &body).is_ok());
        assert!(
            upstream.is_err(),
            "mcap no longer panics on an Attachment cut inside its CRC"
        );
        body.extend([0u8; 2]);
        assert!(matches!(
            parse_record(op::ATTACHMENT, &body),
            Ok(Record::Attachment { .. })
        ));
    }
}
