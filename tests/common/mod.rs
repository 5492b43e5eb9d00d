//! Helpers shared by the end-to-end tests of the binary (each tests/*.rs file is its own crate and
//! includes this module with `mod common;`).
// Each test crate uses only some of these.
#![allow(dead_code)]

use std::process::{Command, Output};

/// The `softgrasp` binary cargo built for the tests, logging to the temp folder (never to the
/// terminal, never into the checkout).
pub fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_softgrasp"));
    c.env("SOFTGRASP_LOG_DIR", std::env::temp_dir());
    c
}

/// Exit status, stdout and stderr of a run, for assertion messages.
pub fn text(o: &Output) -> String {
    format!(
        "status {:?}\n--- stdout\n{}\n--- stderr\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

#[allow(unused_imports)] // each test crate uses some of them
pub use softgrasp_testkit::{copy_dir, fixture, free_port, python};
