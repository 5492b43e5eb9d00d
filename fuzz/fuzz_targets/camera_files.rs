//! Camera files: cube description TOML (Rust, serde + our checks) and the OpenCV FileStorage
//! intrinsics file (YAML, XML or JSON by extension), which goes through OpenCV's C++ reader: libFuzzer
//! sees coverage of our Rust side only, not OpenCV's parser. The first byte picks the parser.
#![no_main]

use libfuzzer_sys::fuzz_target;
use softgrasp_camera::{CubeSet, Intrinsics};
use std::path::PathBuf;

fn path(ext: &str) -> PathBuf {
    let dir = if std::path::Path::new("/dev/shm").is_dir() {
        PathBuf::from("/dev/shm")
    } else {
        std::env::temp_dir()
    };
    dir.join(format!("softgrasp-fuzz-intrinsics-{}.{ext}", std::process::id()))
}

fuzz_target!(|data: &[u8]| {
    let Some((&which, rest)) = data.split_first() else {
        return;
    };
    match which % 4 {
        0 => {
            if let Ok(text) = std::str::from_utf8(rest) {
                if let Ok(set) = CubeSet::parse(text, "fuzz.toml") {
                    let _ = set.get(0);
                }
            }
        }
        n => {
            let ext = ["yml", "xml", "json"][n as usize - 1];
            let p = path(ext);
            std::fs::write(&p, rest).expect("write the fuzz input file");
            if let Ok(intr) = Intrinsics::load(&p) {
                let _ = intr.camera_mat();
                let _ = intr.distortion_mat();
                let _ = intr.project_pinhole([0.1, 0.2, 1.0]);
            }
        }
    }
});
