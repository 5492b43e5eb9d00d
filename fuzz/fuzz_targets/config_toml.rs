//! Config files: the gripper's sensor layout (config/gripper_layout.toml), the simulator config
//! (`--sim-config`) and joint lists (`--joints`). The first byte picks the parser.
#![no_main]

use libfuzzer_sys::fuzz_target;
use softgrasp_engine::sim::SimConfig;
use softgrasp_engine::tactile::SensorLayout;
use softgrasp_engine::JointAngles;

fuzz_target!(|data: &[u8]| {
    let Some((&which, rest)) = data.split_first() else {
        return;
    };
    let Ok(text) = std::str::from_utf8(rest) else {
        return;
    };
    match which % 3 {
        0 => {
            if let Ok(layout) = SensorLayout::parse(text, "fuzz.toml") {
                // A layout that loads can build a processor without panicking.
                let _ = softgrasp_engine::tactile::TactileProcessor::new(layout);
            }
        }
        1 => {
            if let Ok(config) = SimConfig::parse(text, "fuzz.toml") {
                let _ = config.hand_mount();
                let _ = config.camera.torso_from_camera();
            }
        }
        _ => {
            let _ = JointAngles::parse_list(text);
        }
    }
});
