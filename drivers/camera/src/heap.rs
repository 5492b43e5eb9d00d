//! The process's C heap, set up for per-frame image work.
//!
//! OpenCV allocates its temporaries (thresholded images, contour buffers: several 300 KB blocks per
//! 640x480 frame) with malloc and frees them before `detectMarkers` returns. glibc's defaults hand such
//! blocks back to the kernel on free (blocks over the mmap threshold are unmapped, and a free top of the
//! heap over the trim threshold is trimmed), so every frame page-faults them in again: 0.3 ms of a 1.7 ms
//! detection on this project's 2-core VM. Raising both thresholds keeps the freed memory in the heap
//! for the next frame. It is the usual set-up of a real-time loop (no page faults in the period), at the
//! cost of not returning up to [`TRIM_THRESHOLD`] of freed memory to the system.

/// Blocks up to this size come from the heap instead of their own mapping: glibc's own upper bound for
/// its dynamic threshold on 64-bit (a larger value is refused).
pub const MMAP_THRESHOLD: usize = 32 << 20;
/// Free memory at the top of the heap kept for reuse.
pub const TRIM_THRESHOLD: usize = 64 << 20;

/// Set the C heap's thresholds for per-frame work (see the module doc). Process-wide; call once at
/// start, before threads allocate. Returns whether the allocator took them (always false where the C
/// library is not glibc, which has no such settings).
pub fn keep_freed_memory_for_reuse() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallopt only sets allocator parameters; it is safe to call at any time (glibc takes
        // its arena lock), with any value (an out-of-range one is refused with 0).
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD as libc::c_int) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD as libc::c_int) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn glibc_takes_the_thresholds() {
        assert!(super::keep_freed_memory_for_reuse());
    }
}
