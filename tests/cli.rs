//! End-to-end tests of the `softgrasp` binary.
