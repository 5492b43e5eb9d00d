//! Cube description files on outside text (issue #10 point 5): the shipped cubes/hand.toml and
//! cubes/target.toml, written to disk with random line-level mutations (a value swapped for a hostile
//! one, a line dropped or doubled, a character inserted) and loaded together the way `--cubes` loads them.
//! Never a panic; a refusal names the file it came from; whatever loads is a usable set: distinct cube
//! ids, marker ids distinct per dictionary and inside it, finite positive geometry on the cube.

use proptest::prelude::*;
use softgrasp_camera::cube::{CubeSet, HAND_TOML, TARGET_TOML};

const HOSTILE: &[&str] = &[
    "-1",
    "0",
    "-0.0",
    "1e308",
    "-1e308",
    "nan",
    "inf",
    "-inf",
    "18446744073709551616",
    "4294967296",
    "4294967295",
    "99",
    "100",
    "\"x\"",
    "\"DICT_4X4_50\"",
    "\"APRILTAG_36h11\"",
    "\"+q\"",
    "\"\u{e9}\u{1F600}\"",
    "true",
    "[]",
    "[0, 0, 1, 2]",
    "[99, 100, 101, 102]",
    "[1e308]",
    "[-1, 2, 3, 4]",
    "[0, 1, 2, 3, 4, 5, 6, 7, 8]",
    "{}",
    "",
];

#[derive(Debug, Clone)]
enum Mutation {
    Value(prop::sample::Index, usize),
    Drop(prop::sample::Index),
    Double(prop::sample::Index),
    Insert(prop::sample::Index, char),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        4 => (any::<prop::sample::Index>(), 0..HOSTILE.len()).prop_map(|(i, v)| Mutation::Value(i, v)),
        1 => any::<prop::sample::Index>().prop_map(Mutation::Drop),
        1 => any::<prop::sample::Index>().prop_map(Mutation::Double),
        1 => (any::<prop::sample::Index>(), any::<char>()).prop_map(|(i, c)| Mutation::Insert(i, c)),
    ]
}

fn mutate(text: &str, mutations: &[Mutation]) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    for m in mutations {
        if lines.is_empty() {
            break;
        }
        match m {
            Mutation::Value(i, v) => {
                let settings: Vec<usize> = (0..lines.len()).filter(|&k| lines[k].contains(" = ")).collect();
                if let Some(&k) = settings.get(i.index(settings.len().max(1))) {
                    let key = lines[k].split(" = ").next().unwrap_or("").to_string();
                    lines[k] = format!("{key} = {}", HOSTILE[*v]);
                }
            }
            Mutation::Drop(i) => {
                lines.remove(i.index(lines.len()));
            }
            Mutation::Double(i) => {
                let k = i.index(lines.len());
                lines.insert(k, lines[k].clone());
            }
            Mutation::Insert(i, c) => {
                let k = i.index(lines.len());
                let at = lines[k].chars().count();
                let pos = lines[k]
                    .char_indices()
                    .nth(i.index(at + 1))
                    .map_or(lines[k].len(), |(b, _)| b);
                lines[k].insert(pos, *c);
            }
        }
    }
    lines.join("\n")
}

fn check_usable(set: &CubeSet, texts: &str) -> Result<(), TestCaseError> {
    let mut cube_ids = Vec::new();
    let mut markers = Vec::new();
    for c in &set.cubes {
        prop_assert!(!cube_ids.contains(&c.id), "cube id {} twice in\n{texts}", c.id);
        cube_ids.push(c.id);
        prop_assert!(c.edge.is_finite() && c.edge > 0.0, "edge {} in\n{texts}", c.edge);
        prop_assert!(!c.faces.is_empty());
        for f in &c.faces {
            for m in &f.markers {
                prop_assert!(
                    m.id < c.dictionary.size,
                    "marker {} outside {}",
                    m.id,
                    c.dictionary.name
                );
                prop_assert!(
                    m.size.is_finite() && m.size > 0.0 && m.size <= c.edge + 2e-4,
                    "{m:?}"
                );
                prop_assert!(m.center.iter().all(|x| x.is_finite()), "{m:?}");
                let key = (c.dictionary.name, m.id);
                prop_assert!(!markers.contains(&key), "marker {key:?} twice in\n{texts}");
                markers.push(key);
            }
        }
    }
    Ok(())
}

#[test]
fn the_unmutated_files_load_as_a_set() {
    let dir = tempfile::tempdir().unwrap();
    let hand = dir.path().join("hand.toml");
    let target = dir.path().join("target.toml");
    std::fs::write(&hand, HAND_TOML).unwrap();
    std::fs::write(&target, TARGET_TOML).unwrap();
    let set = CubeSet::load_all(&[&hand, &target]).unwrap();
    assert_eq!(set.cubes.len(), CubeSet::builtin().cubes.len());
    check_usable(&set, "").unwrap();
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, .. ProptestConfig::default() })]

    #[test]
    fn mutated_cube_files_load_a_usable_set_or_are_refused_by_name(
        hand_ms in proptest::collection::vec(mutation(), 0..4),
        target_ms in proptest::collection::vec(mutation(), 0..4),
    ) {
        prop_assume!(!hand_ms.is_empty() || !target_ms.is_empty());
        let dir = tempfile::tempdir().unwrap();
        let hand = dir.path().join("mut-hand.toml");
        let target = dir.path().join("mut-target.toml");
        let (hand_text, target_text) = (mutate(HAND_TOML, &hand_ms), mutate(TARGET_TOML, &target_ms));
        std::fs::write(&hand, &hand_text).unwrap();
        std::fs::write(&target, &target_text).unwrap();
        let texts = format!("--- hand\n{hand_text}\n--- target\n{target_text}");
        match CubeSet::load_all(&[&hand, &target]) {
            Ok(set) => check_usable(&set, &texts)?,
            Err(e) => {
                let msg = e.to_string();
                prop_assert!(
                    msg.contains("mut-hand.toml") || msg.contains("mut-target.toml"),
                    "the error names neither file: {msg}\n{texts}"
                );
            }
        }
    }

    /// Arbitrary text in the grammar's alphabet, not just mutations of a valid file.
    #[test]
    fn random_text_is_parsed_or_refused_by_name(text in "[\\[\\]a-z_=.0-9\" \n#,{}+-]{0,300}") {
        match CubeSet::parse(&text, "r.toml") {
            Ok(set) => check_usable(&set, &text)?,
            Err(e) => prop_assert!(e.to_string().contains("r.toml"), "{e}"),
        }
    }
}
