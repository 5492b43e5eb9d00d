//! Config files on outside text: the shipped gripper layout (config/gripper_layout.toml) and a
//! simulator config with random line-level mutations (a value swapped for a hostile one, a line dropped
//! or doubled, a byte inserted). Never a panic; every refusal names the file; whatever loads holds
//! finite numbers.

use proptest::prelude::*;
use softgrasp_engine::tactile::{SensorLayout, TactileProcessor};
use softgrasp_sim::SimConfig;

const LAYOUT: &str = include_str!("../../config/gripper_layout.toml");

const SIM_CONFIG: &str = "\
[arm]
step = 0.001
control_period = 0.01
[camera]
torso_height = 0.33
position = [0.8, 0.0, 0.4]
look_at = [0.1, -0.1, 0.05]
width = 640
height = 480
horizontal_fov = 1.0472
min_distance = 0.1
";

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
    "\"x\"",
    "true",
    "[]",
    "[1, 2]",
    "[nan, 0, 0]",
    "[1e308, 1e308, 1e308]",
    "{}",
    "\"\u{e9}\u{1F600}\"",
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

#[test]
fn the_unmutated_files_load() {
    SensorLayout::parse(LAYOUT, "layout.toml").unwrap();
    SimConfig::parse(SIM_CONFIG, "sim.toml").unwrap();
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, .. ProptestConfig::default() })]

    #[test]
    fn mutated_layouts_load_finite_or_are_refused_by_name(ms in proptest::collection::vec(mutation(), 1..5)) {
        let text = mutate(LAYOUT, &ms);
        match SensorLayout::parse(&text, "mutated-layout.toml") {
            Ok(layout) => {
                let p = layout.processing;
                for v in [p.touch_threshold, p.release_threshold, p.full_scale, p.baseline_rate,
                          p.saturated_low, p.saturated_high] {
                    prop_assert!(v.is_finite(), "{p:?} from\n{text}");
                }
                for s in &layout.sensors {
                    prop_assert!(s.position.iter().all(|x| x.is_finite()), "{s:?}");
                }
                let _ = TactileProcessor::new(layout);
            }
            Err(e) => prop_assert!(e.to_string().contains("mutated-layout.toml"), "{e}"),
        }
    }

    #[test]
    fn mutated_sim_configs_validate_or_are_refused_by_name(ms in proptest::collection::vec(mutation(), 1..5)) {
        let text = mutate(SIM_CONFIG, &ms);
        match SimConfig::parse(&text, "mutated-sim.toml") {
            Ok(config) => {
                prop_assert!(config.validate("again").is_ok());
                let c = &config.camera;
                prop_assert!(c.position.iter().chain(c.look_at.iter()).all(|x| x.is_finite()), "{c:?}");
                prop_assert!(c.horizontal_fov.is_finite() && config.arm.step.is_finite());
                let _ = config.hand_mount();
            }
            Err(e) => prop_assert!(e.to_string().contains("mutated-sim.toml"), "{e}"),
        }
    }

    /// Arbitrary text, not just mutations of a valid file.
    #[test]
    fn random_text_never_panics(text in "[\\[\\]a-z_=.0-9\" \n#,{}-]{0,200}") {
        if let Err(e) = SensorLayout::parse(&text, "r.toml") {
            prop_assert!(e.to_string().contains("r.toml"), "{e}");
        }
        if let Err(e) = SimConfig::parse(&text, "r.toml") {
            prop_assert!(e.to_string().contains("r.toml"), "{e}");
        }
    }
}
