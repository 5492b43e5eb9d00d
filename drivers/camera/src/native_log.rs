//! OpenCV's, FFmpeg's and GLib's messages through softgrasp's own logging (tracing, at warn level),
//! instead of raw on the terminal the TUI draws on or the progress bar runs on. OpenCV 4.6's logger
//! writes to `std::cerr` and has no callback, so a line buffer stands behind `std::cerr`; FFmpeg and
//! GLib take log callbacks (native/native_log.cpp). Rust's own stderr is untouched.

use std::sync::OnceLock;

/// Where a native message came from (its tracing target).
fn target(source: i32) -> &'static str {
    match source {
        0 => "opencv",
        1 => "ffmpeg",
        _ => "glib",
    }
}

/// Called from native/native_log.cpp with one line (no newline), for every message.
#[no_mangle]
extern "C" fn softgrasp_native_log_line(source: i32, level: i32, line: *const u8, len: usize) {
    if line.is_null() {
        return;
    }
    // SAFETY: the C++ side passes a pointer to `len` bytes it owns for the duration of the call.
    let bytes = unsafe { std::slice::from_raw_parts(line, len) };
    let text = String::from_utf8_lossy(bytes);
    let text = text.trim();
    if text.is_empty() {
        return;
    }
    // One tracing target per library, so `SOFTGRASP_LOG=ffmpeg=off` silences one of them.
    match target(source) {
        "opencv" => tracing::warn!(target: "opencv", native_level = level, "{text}"),
        "ffmpeg" => tracing::warn!(target: "ffmpeg", native_level = level, "{text}"),
        _ => tracing::warn!(target: "glib", native_level = level, "{text}"),
    }
}

extern "C" {
    fn softgrasp_route_native_logs() -> i32;
}

/// What [`route_native_logs`] took over.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Routed {
    pub opencv: bool,
    pub ffmpeg: bool,
    pub glib: bool,
}

/// Set once: the native libraries' log hooks are process-wide by their nature (std::cerr, FFmpeg's and
/// GLib's global callbacks), so routing them is a one-time step, not state anyone changes afterwards.
static ROUTED: OnceLock<Routed> = OnceLock::new();

/// Route the native libraries' messages into tracing, once per process (later calls return what the
/// first did). Called by the binary at start and by every camera open, so no message gets out first.
pub fn route_native_logs() -> Routed {
    *ROUTED.get_or_init(|| {
        // SAFETY: the C++ function only swaps std::cerr's buffer for one that lives as long as the
        // process and sets two log callbacks; it takes no arguments and keeps no Rust data.
        let bits = unsafe { softgrasp_route_native_logs() };
        Routed {
            opencv: bits & 1 != 0,
            ffmpeg: bits & 2 != 0,
            glib: bits & 4 != 0,
        }
    })
}
