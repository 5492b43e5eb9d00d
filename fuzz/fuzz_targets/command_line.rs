//! Script files and the TUI's `:` command line: every line (comment stripped the way the headless
//! runner strips it) goes through the Command parser. A line that parses prints, through Display, a
//! canonical line that parses to a command printing the same again.
#![no_main]

use libfuzzer_sys::fuzz_target;
use softgrasp_engine::command::check_session_name;
use softgrasp_engine::Command;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    for raw in text.lines() {
        for line in [raw, raw.split('#').next().unwrap_or("").trim()] {
            let _ = check_session_name(line);
            if let Ok(cmd) = line.parse::<Command>() {
                let canonical = cmd.to_string();
                let again: Command = canonical
                    .parse()
                    .unwrap_or_else(|e| panic!("{line:?} parsed, its Display {canonical:?} did not: {e}"));
                assert_eq!(again.to_string(), canonical, "line {line:?}");
            }
        }
    }
});
