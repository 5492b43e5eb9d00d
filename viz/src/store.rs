//! Sessions with Foxglove's well-known schemas: the engine's own [`McapRecorder`] (one file, its 1 s
//! zstd chunks and crash-safety), with a [`Converter`] deriving the Foxglove channels from every
//! message it records.

use crate::convert::{Converter, VizConfig};
use softgrasp_engine::session::record::McapRecorder;
use softgrasp_engine::session::{Recorder, SessionError, SessionSettings, SessionStore};
use std::path::Path;

/// The session store of the `softgrasp` binary: [`softgrasp_engine::session::McapStore`]'s files, plus
/// the Foxglove channels.
#[derive(Debug, Clone, Default)]
pub struct FoxgloveStore {
    pub config: VizConfig,
}

impl SessionStore for FoxgloveStore {
    fn create(
        &self,
        dir: &Path,
        settings: &SessionSettings,
        devices: &[(String, String)],
        clock: &str,
    ) -> Result<Box<dyn Recorder>, SessionError> {
        let rec = McapRecorder::create(dir, settings, devices, clock)?;
        Ok(Box::new(
            rec.with_deriver(Box::new(Converter::new(self.config.clone()))),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use softgrasp_engine::session::reader::SessionReader;

    #[test]
    fn the_foxglove_channels_go_into_the_same_file_beside_the_streams() {
        let dir = tempfile::tempdir().unwrap();
        let store = FoxgloveStore::default();
        let mut rec = store
            .create(
                &dir.path().join("s"),
                &SessionSettings::default(),
                &[],
                "simulated",
            )
            .unwrap();
        for k in 0..300 {
            let t = k as f64 * 0.01;
            let q = [0.3 * t, -0.2, 0.5, 0.8, 0.0];
            rec.record(
                "joint_readings",
                t,
                &serde_json::json!({"time": t, "reading": {"time": t, "measured": q, "commanded": q, "stiffness": 1.0}}),
            );
        }
        rec.finish().unwrap();
        let r = SessionReader::open(&dir.path().join("s/session.mcap")).unwrap();
        let tf = r.channel_id("/tf").expect("a /tf channel");
        let ch = &r.channels()[&tf];
        assert_eq!(
            (ch.schema_name.as_str(), ch.schema_encoding.as_str()),
            ("foxglove.FrameTransforms", "protobuf")
        );
        assert_eq!(ch.message_encoding, "protobuf");
        assert_eq!(r.counts()[&tf], 15, "5 Hz over 3 s of a moving arm");
        let readings = r.channel_id("joint_readings").unwrap();
        assert_eq!(r.counts()[&readings], 300);
        // Three 1 s chunks: the derived messages did not change the chunking.
        assert_eq!(r.chunks().len(), 3);
    }
}
