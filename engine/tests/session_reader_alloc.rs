//! The session reader's allocations stay bounded on hostile length fields (issue #10 point 5,
//! docs/FUZZING.md finding 1). This test binary counts the largest single allocation request through a
//! global allocator wrapper, so the bound is measured, not assumed: before session::bounded, opening
//! the fuzzer's 70-byte file asked for 4 GiB, and a chunk claiming 1.5 GiB uncompressed asked for that.

use softgrasp_engine::session::reader::SessionReader;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

struct Largest;

static LARGEST: AtomicUsize = AtomicUsize::new(0);

// SAFETY: every call is forwarded unchanged to the system allocator; only a counter is updated.
unsafe impl GlobalAlloc for Largest {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LARGEST.fetch_max(new_size, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Largest = Largest;

/// One measurement at a time: the counter is global to the process.
static SERIAL: Mutex<()> = Mutex::new(());

/// Open `bytes` as a file, read every chunk, and return the reader's loss reason and the largest
/// single allocation made meanwhile.
fn open_measured(name: &str, bytes: &[u8]) -> (String, usize) {
    let _one = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join(name);
    std::fs::write(&p, bytes).unwrap();
    LARGEST.store(0, Ordering::Relaxed);
    let r = SessionReader::open(&p).unwrap();
    for i in 0..r.chunks().len() {
        let _ = r.read_chunk(i);
    }
    let largest = LARGEST.load(Ordering::Relaxed);
    (r.warning().unwrap_or_default(), largest)
}

const MIB: usize = 1 << 20;

#[test]
fn a_4_gib_string_length_allocates_nothing_large() {
    let bytes = include_bytes!("../../fuzz/regressions/session_file-oom-mcap-string-length");
    let (warning, largest) = open_measured("oom.mcap", bytes);
    assert!(
        warning.contains("oom.mcap") && warning.contains("`library`"),
        "{warning}"
    );
    assert!(
        largest < MIB,
        "largest allocation {largest} bytes for a 70-byte file"
    );
}

fn record(opcode: u8, body: &[u8]) -> Vec<u8> {
    let mut v = vec![opcode];
    v.extend((body.len() as u64).to_le_bytes());
    v.extend_from_slice(body);
    v
}

fn string(s: &str) -> Vec<u8> {
    let mut v = (s.len() as u32).to_le_bytes().to_vec();
    v.extend_from_slice(s.as_bytes());
    v
}

/// A chunk whose 16 bytes of "zstd" data claim 1.5 GiB uncompressed. mcap's chunk reader reserves and
/// zero-fills the claimed size before decompressing (with the CRC check the reader asks for); refused by
/// the expansion limit instead, naming the chunk's offset.
#[test]
fn a_chunk_claiming_1_5_gib_uncompressed_allocates_nothing_large() {
    let mut file = b"\x89MCAP0\r\n".to_vec();
    let mut header = string("");
    header.extend(string("test"));
    file.extend(record(0x01, &header));
    let chunk_at = file.len();
    let mut chunk = Vec::new();
    chunk.extend(0u64.to_le_bytes()); // message_start_time
    chunk.extend(1u64.to_le_bytes()); // message_end_time
    chunk.extend((3u64 << 29).to_le_bytes()); // uncompressed_size: 1.5 GiB
    chunk.extend(0xdead_beefu32.to_le_bytes()); // uncompressed_crc (non-zero: validated)
    chunk.extend(string("zstd"));
    chunk.extend(16u64.to_le_bytes());
    chunk.extend([0x28, 0xb5, 0x2f, 0xfd, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]);
    file.extend(record(0x06, &chunk));
    let (warning, largest) = open_measured("big-chunk.mcap", &file);
    assert!(
        warning.contains(&format!("chunk at byte {chunk_at} is damaged"))
            && warning.contains("claim 1610612736 uncompressed bytes"),
        "{warning}"
    );
    assert!(
        largest < 16 * MIB,
        "largest allocation {largest} bytes for a {}-byte file",
        file.len()
    );
}

/// What the bound prevents, measured on mcap 0.26 itself (no session::bounded in front): its record
/// parser reserves a string's claimed length, and its chunk reader the claimed uncompressed size. If a
/// newer mcap stops doing so, this test fails and the checks in session::bounded can be revisited.
#[test]
fn mcap_itself_allocates_what_the_length_fields_claim() {
    let _one = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let mut header = string("");
    header.extend(0xff00_0013u32.to_le_bytes());
    header.extend(b"abc");
    LARGEST.store(0, Ordering::Relaxed);
    assert!(mcap::read::parse_record(0x01, &header).is_err());
    let largest = LARGEST.load(Ordering::Relaxed);
    assert!(largest >= 0xff00_0013, "mcap asked for {largest} bytes");

    // A chunk claiming 64 MiB uncompressed from 16 bytes, read the way the session reader reads chunks.
    let mut chunk = Vec::new();
    chunk.extend(0u64.to_le_bytes());
    chunk.extend(1u64.to_le_bytes());
    chunk.extend((64u64 << 20).to_le_bytes());
    chunk.extend(0xdead_beefu32.to_le_bytes());
    chunk.extend(string("zstd"));
    chunk.extend(16u64.to_le_bytes());
    chunk.extend([0x28, 0xb5, 0x2f, 0xfd, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]);
    let data = record(0x06, &chunk);
    let mut lr = mcap::sans_io::LinearReader::new_with_options(
        mcap::sans_io::LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(1 << 31),
    );
    LARGEST.store(0, Ordering::Relaxed);
    let mut input: &[u8] = &data;
    while let Some(ev) = lr.next_event() {
        match ev {
            Ok(mcap::sans_io::LinearReadEvent::ReadRequest(need)) => {
                let n = need.min(input.len());
                if n == 0 {
                    break;
                }
                lr.insert(n).copy_from_slice(&input[..n]);
                lr.notify_read(n);
                input = &input[n..];
            }
            Ok(mcap::sans_io::LinearReadEvent::Record { .. }) => {}
            Err(_) => break,
        }
    }
    let largest = LARGEST.load(Ordering::Relaxed);
    assert!(
        largest >= 64 << 20,
        "mcap's chunk reader asked for {largest} bytes"
    );
}
