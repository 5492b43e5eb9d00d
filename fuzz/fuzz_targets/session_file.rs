//! Session files: the bytes are written to a file and opened with the session reader, which reads the
//! summary when the file is whole and otherwise scans it record by record (the recovery path for a
//! truncated or corrupt MCAP); then every chunk and message is read and decoded to JSON.
#![no_main]

use libfuzzer_sys::fuzz_target;
use softgrasp_engine::session::inspect::inspect;
use softgrasp_engine::session::reader::SessionReader;
use std::path::PathBuf;
use std::sync::OnceLock;

fn path() -> &'static PathBuf {
    static PATH: OnceLock<PathBuf> = OnceLock::new();
    PATH.get_or_init(|| {
        let dir = if std::path::Path::new("/dev/shm").is_dir() {
            PathBuf::from("/dev/shm")
        } else {
            std::env::temp_dir()
        };
        dir.join(format!("softgrasp-fuzz-session-{}.mcap", std::process::id()))
    })
}

fuzz_target!(|data: &[u8]| {
    let p = path();
    std::fs::write(p, data).expect("write the fuzz input file");
    // `sessions inspect`: the summary a user sees first.
    let _ = inspect(p);
    let Ok(reader) = SessionReader::open(p) else {
        return;
    };
    let _ = reader.warning();
    let _ = reader.time_range_ns();
    let _ = reader.metadata();
    for i in 0..reader.chunks().len() {
        if let Ok(messages) = reader.read_chunk(i) {
            for m in messages {
                let _ = m.json();
            }
        }
    }
    let _ = reader.for_each_message(|_, m| {
        let _ = m.json();
        Ok(())
    });
    if let Some((start, end)) = reader.time_range_ns() {
        let _ = reader.chunk_at(start);
        let _ = reader.chunk_at(end);
        for ch in reader.channels().keys() {
            let _ = reader.latest_at_or_before(*ch, end);
        }
    }
});
