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
