//! Script lines and `:` command lines built from the grammar's own words (verbs, kinds, options,
//! numbers, hostile numbers, stray punctuation), so most lines get deep into the parser rather than
//! stopping at "unknown command". Never a panic; a refusal says something; a line that parses prints a
//! canonical line that parses back to the same command, and the same through JSON.

use proptest::prelude::*;
use softgrasp_engine::Command;

const WORDS: &[&str] = &[
    "estop",
    "reset",
    "stiffness",
    "move",
    "babble",
    "train",
    "reach",
    "select",
    "grasp",
    "place",
    "poke",
    "unpoke",
    "fault",
    "record",
    "wait",
    "expect",
    "quit",
    "pause",
    "resume",
    "cancel",
    "abort",
    "rest",
    "load",
    "save",
    "remove",
    "release",
    "stop",
    "run",
    "step",
    "modulation",
    "ik",
    "camera",
    "arm",
    "freeze",
    "thaw",
    "lose",
    "restore",
    "task.phase",
    "==",
    "<",
    ">=",
    "!=",
    "holding",
    "samples=",
    "epochs=",
    "seed=",
    "speed=",
    "target=",
    "pose=",
    "refine=",
    "rotvec=",
    "position=",
    "true",
    "off",
    "0",
    "1",
    "-1",
    "0.5",
    "1e308",
    "-0",
    "nan",
    "inf",
    "18446744073709551616",
    "0,0.1,0,0.5,0",
    "0.1,0.05,0.6,0,0,0.5",
    "1,2",
    "0,0.2,0",
    ",",
    "=",
    "\"",
    "..",
    "../etc",
    "demo-1",
    "\u{e9}",
    "\t",
];

fn line() -> impl Strategy<Value = String> {
    proptest::collection::vec((0..WORDS.len(), any::<bool>()), 1..6).prop_map(|parts| {
        let mut s = String::new();
        for (i, glue) in parts {
            // `glue` joins a word to the previous one, so `samples=` meets its number.
            if !s.is_empty() && !glue {
                s.push(' ');
            }
            s.push_str(WORDS[i]);
        }
        s
    })
}

fn check(line: &str) -> Result<(), TestCaseError> {
    match line.parse::<Command>() {
        Ok(cmd) => {
            let canonical = cmd.to_string();
            let again: Command = canonical
                .parse()
                .map_err(|e| TestCaseError::fail(format!("{line:?} -> {canonical:?}: {e}")))?;
            prop_assert_eq!(again.to_string(), canonical.clone(), "from {:?}", line);
            let json = serde_json::to_string(&cmd).map_err(|e| TestCaseError::fail(e.to_string()))?;
            let back: Command =
                serde_json::from_str(&json).map_err(|e| TestCaseError::fail(format!("{json}: {e}")))?;
            prop_assert_eq!(back.to_string(), canonical, "json {}", json);
        }
        Err(e) => prop_assert!(!e.to_string().trim().is_empty(), "{line:?}"),
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, .. ProptestConfig::default() })]

    #[test]
    fn grammar_built_lines_parse_and_round_trip_or_are_refused(l in line()) {
        check(&l)?;
    }

    #[test]
    fn arbitrary_unicode_lines_never_panic(l in "\\PC{0,60}") {
        check(&l)?;
    }
}
