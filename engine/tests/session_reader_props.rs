//! The session reader on outside bytes: random files, truncated and bit-flipped copies of a real
//! recording (sessions/grasp/session.mcap). It never panics, a truncated recording still opens through
//! the recovery scan with the loss reported, and whatever opens reads and decodes.

use proptest::prelude::*;
use softgrasp_engine::session::reader::SessionReader;
use softgrasp_engine::session::SessionError;
use std::path::Path;
use std::sync::OnceLock;

const MAGIC: &[u8] = b"\x89MCAP0\r\n";

fn recording() -> &'static [u8] {
    static BYTES: OnceLock<Vec<u8>> = OnceLock::new();
    BYTES.get_or_init(|| {
        let p = concat!(env!("CARGO_MANIFEST_DIR"), "/../sessions/grasp/session.mcap");
        std::fs::read(p).expect("the example recording sessions/grasp/session.mcap")
    })
}

/// Open `bytes` as a file and read everything the reader offers; returns the reader's result.
fn open_and_read_all(dir: &Path, bytes: &[u8]) -> Result<(bool, u64, u64), SessionError> {
    let p = dir.join("case.mcap");
    std::fs::write(&p, bytes).expect("write the case file");
    let r = SessionReader::open(&p)?;
    let _ = r.warning();
    let _ = r.time_range_ns();
    let mut decoded = 0u64;
    let walked = r.for_each_message(|_, m| {
        let _ = m.json();
        decoded += 1;
        Ok(())
    });
    for i in 0..r.chunks().len() {
        let _ = r.read_chunk(i);
    }
    let counted: u64 = r.counts().values().sum();
    walked.map(|()| (r.finished(), decoded, counted))
}

#[test]
fn the_example_recording_opens_whole() {
    let dir = tempfile::tempdir().unwrap();
    let (finished, decoded, counted) = open_and_read_all(dir.path(), recording()).unwrap();
    assert!(finished);
    assert!(decoded > 0);
    assert_eq!(decoded, counted);
}

/// Found by the `session_file` fuzz target: a 70-byte file whose Header record gives its library string
/// a length of 0xff000013. mcap 0.26 reserved that many bytes before reading (4 GiB; libFuzzer's 2 GiB
/// malloc limit reported it as out-of-memory). Fixed by session::bounded, which checks every length
/// field against the record before mcap parses it: the recovery scan stops at that record and says
/// which field of which record at which byte (the allocation bound is checked in session_reader_alloc.rs).
#[test]
fn a_header_with_a_4_gib_string_length_is_refused_by_its_length_field() {
    let bytes = include_bytes!("../../fuzz/regressions/session_file-oom-mcap-string-length");
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("oom.mcap");
    std::fs::write(&p, bytes).unwrap();
    let r = SessionReader::open(&p).unwrap();
    assert!(!r.finished());
    let loss = r.loss().expect("the damaged record is reported as a loss");
    assert_eq!((loss.offset, loss.bytes), (8, bytes.len() as u64 - 8));
    assert!(
        loss.reason.contains(
            "record at byte 8 is damaged: Header record: the length of `library` at byte 4 of the record \
             claims 4278190099 bytes, but only 19 are left in it"
        ),
        "{}",
        loss.reason
    );
    let warning = r.warning().unwrap();
    assert!(warning.contains("oom.mcap"), "{warning}");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, .. ProptestConfig::default() })]

    /// Any bytes, with or without the MCAP magic in front: an error or a reader, never a panic.
    #[test]
    fn random_bytes_never_panic(magic in any::<bool>(), body in proptest::collection::vec(any::<u8>(), 0..2048)) {
        let dir = tempfile::tempdir().unwrap();
        let mut bytes = if magic { MAGIC.to_vec() } else { Vec::new() };
        bytes.extend_from_slice(&body);
        match open_and_read_all(dir.path(), &bytes) {
            Ok(_) => {}
            Err(e) => prop_assert!(!e.to_string().is_empty()),
        }
    }

    /// A recording cut anywhere after its magic (a crash mid-write) opens through the recovery scan,
    /// reports the lost bytes, and every message it counts decodes.
    #[test]
    fn truncated_recordings_open_with_the_loss_reported(frac in 0.0f64..1.0) {
        let full = recording();
        let cut = MAGIC.len() + ((full.len() - 1 - MAGIC.len()) as f64 * frac) as usize;
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("cut.mcap");
        std::fs::write(&p, &full[..cut]).unwrap();
        let r = SessionReader::open(&p).map_err(|e| TestCaseError::fail(format!("cut at {cut}: {e}")))?;
        prop_assert!(!r.finished());
        let loss = r.loss().expect("a truncated file reports its loss");
        prop_assert_eq!(loss.offset + loss.bytes, cut as u64);
        let mut decoded = 0u64;
        r.for_each_message(|_, _| { decoded += 1; Ok(()) })
            .map_err(|e| TestCaseError::fail(format!("cut at {cut}: {e}")))?;
        prop_assert_eq!(decoded, r.counts().values().sum::<u64>());
    }

    /// Bit flips and overwritten runs anywhere in a real recording, then maybe a cut: never a panic.
    #[test]
    fn damaged_recordings_never_panic(
        flips in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..6),
        cut in proptest::option::of(any::<prop::sample::Index>()),
    ) {
        let mut bytes = recording().to_vec();
        for (i, x) in flips {
            let i = i.index(bytes.len());
            bytes[i] ^= x | 1;
        }
        if let Some(c) = cut {
            bytes.truncate(c.index(bytes.len()));
        }
        let dir = tempfile::tempdir().unwrap();
        let _ = open_and_read_all(dir.path(), &bytes);
    }
}
