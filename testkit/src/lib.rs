//! What the tests of every crate share: where the workspace and its venv are, the fixture scripts of
//! tests/fixtures (real peers the tests start as child processes), and small folder and port helpers.
//! A dev-dependency only.

use std::path::{Path, PathBuf};

/// The workspace root (this crate sits one folder below it).
pub fn workspace_root() -> PathBuf {
    let here = Path::new(env!("CARGO_MANIFEST_DIR"));
    here.parent().unwrap_or(here).to_path_buf()
}

/// The workspace venv's python, with the real peers the tests talk to (libqi's `qi`, OpenCV's pip
/// wheel, the `mcap` reader): SOFTGRASP_PYTHON, or `.venv/bin/python` at the workspace root.
pub fn python() -> PathBuf {
    let p = match std::env::var_os("SOFTGRASP_PYTHON") {
        Some(p) => PathBuf::from(p),
        None => workspace_root().join(".venv/bin/python"),
    };
    assert!(
        p.exists(),
        "python not found at {}: run scripts/install-deps.sh at the workspace root (it makes .venv with \
         the test peers), or set SOFTGRASP_PYTHON",
        p.display()
    );
    p
}

/// A script of tests/fixtures.
pub fn fixture(name: &str) -> PathBuf {
    let p = workspace_root().join("tests/fixtures").join(name);
    assert!(p.exists(), "no fixture {}", p.display());
    p
}

/// Copy the folder `from` to `to`, recursively.
pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap_or_else(|e| panic!("mkdir {}: {e}", to.display()));
    let entries = std::fs::read_dir(from).unwrap_or_else(|e| panic!("read {}: {e}", from.display()));
    for e in entries {
        let e = e.unwrap_or_else(|e| panic!("read {}: {e}", from.display()));
        let dst = to.join(e.file_name());
        if e.path().is_dir() {
            copy_dir(&e.path(), &dst);
        } else {
            std::fs::copy(e.path(), &dst).unwrap_or_else(|err| panic!("copy {}: {err}", e.path().display()));
        }
    }
}

/// A free loopback port: bound, then let go (the child that is given it binds it a moment later).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or_else(|e| panic!("no free loopback port: {e}"))
}
