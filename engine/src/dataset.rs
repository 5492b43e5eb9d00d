//! Babbling data on disk: one JSON object a line, appended and flushed as each sample is taken, so a
//! crash (of the program or of the robot link) loses no sample already reported.
//!
//! Folder layout of a session's learning data (see also [`crate::learned`] for the models):
//!
//! ```text
//! DIR/data/modulation.jsonl   one ModulationSample a line  {"joint":"RShoulderPitch","alpha":..,"delta":..,"theta_init":..}
//! DIR/data/ik.jsonl           one IkSample a line          {"pose":{"position":[..],"rotvec":[..]},"joints":[..4]}
//! ```
//!
//! A later session that loads the folder appends to the same files. A torn last line (the program died in
//! the middle of a write) is skipped with a warning when loading and cut off before appending; a bad line
//! anywhere else is an error naming the file and the line.

use crate::joints::Joint;
use crate::pose::Pose;
use serde::{de::DeserializeOwned, Deserialize, Serialize};
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// One modulation-babbling sample: the CPG ran with `alpha` from `theta_init` and the joint moved by
/// `delta` (measured by the encoders after the plateau settled), radians.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ModulationSample {
    pub joint: Joint,
    pub alpha: f64,
    pub delta: f64,
    pub theta_init: f64,
}

/// One inverse-model sample: the hand cube's pose seen by the camera and the measured angles of the
/// four learned joints (chain order) at that moment.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct IkSample {
    pub pose: Pose,
    pub joints: [f64; 4],
}

/// File names inside `DIR/data/`.
pub const MODULATION_FILE: &str = "modulation.jsonl";
pub const IK_FILE: &str = "ik.jsonl";

#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("data file {path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("data file {path}:{line}: not a valid sample: {reason}")]
    BadLine {
        path: String,
        line: usize,
        reason: String,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> DataError + '_ {
    move |source| DataError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// What loading a data file found.
#[derive(Debug, Clone)]
pub struct Loaded<T> {
    pub samples: Vec<T>,
    /// Set when the last line was torn (no newline and not parseable): it was skipped.
    pub torn_tail: Option<String>,
}

/// Read every sample of a JSON-lines file. A missing file is an empty data set.
pub fn load<T: DeserializeOwned>(path: &Path) -> Result<Loaded<T>, DataError> {
    let mut text = String::new();
    match File::open(path) {
        Ok(mut f) => {
            f.read_to_string(&mut text).map_err(io(path))?;
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Ok(Loaded {
                samples: Vec::new(),
                torn_tail: None,
            })
        }
        Err(e) => return Err(io(path)(e)),
    }
    let ends_whole = text.is_empty() || text.ends_with('\n');
    let lines: Vec<&str> = text.split_terminator('\n').collect();
    let mut samples = Vec::with_capacity(lines.len());
    let mut torn_tail = None;
    for (i, raw) in lines.iter().enumerate() {
        let line = raw.trim();
        if line.is_empty() {
            continue;
        }
        match serde_json::from_str::<T>(line) {
            Ok(s) => samples.push(s),
            Err(e) if i + 1 == lines.len() && !ends_whole => {
                torn_tail = Some(format!(
                    "data file {}:{}: last line is incomplete ({e}); skipped it",
                    path.display(),
                    i + 1
                ));
            }
            Err(e) => {
                return Err(DataError::BadLine {
                    path: path.display().to_string(),
                    line: i + 1,
                    reason: e.to_string(),
                })
            }
        }
    }
    Ok(Loaded { samples, torn_tail })
}

/// Appends samples to a JSON-lines file, one write and flush per sample.
pub struct Appender {
    path: PathBuf,
    file: File,
}

impl Appender {
    /// Open (creating folders and file as needed) for appending. A torn last line is cut off first, so
    /// the next sample starts on a line of its own; the returned warning says so.
    pub fn open(path: &Path) -> Result<(Appender, Option<String>), DataError> {
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(io(path))?;
        }
        let mut file = OpenOptions::new()
            .read(true)
            .append(true)
            .create(true)
            .open(path)
            .map_err(io(path))?;
        let len = file.metadata().map_err(io(path))?.len();
        let mut warning = None;
        if len > 0 {
            // Find the last newline by reading the tail; samples are short, 64 KiB is plenty.
            let tail_len = len.min(65536);
            file.seek(SeekFrom::Start(len - tail_len)).map_err(io(path))?;
            let mut tail = Vec::with_capacity(tail_len as usize);
            file.read_to_end(&mut tail).map_err(io(path))?;
            if tail.last() != Some(&b'\n') {
                let keep = match tail.iter().rposition(|&b| b == b'\n') {
                    Some(p) => len - tail_len + p as u64 + 1,
                    None if tail_len == len => 0,
                    // A single line longer than 64 KiB is not one of our samples.
                    None => {
                        return Err(DataError::BadLine {
                            path: path.display().to_string(),
                            line: 0,
                            reason: "last line is longer than 64 KiB".into(),
                        })
                    }
                };
                file.set_len(keep).map_err(io(path))?;
                warning = Some(format!(
                    "data file {}: cut off an incomplete last line ({} bytes) before appending",
                    path.display(),
                    len - keep
                ));
            }
        }
        Ok((
            Appender {
                path: path.to_path_buf(),
                file,
            },
            warning,
        ))
    }

    pub fn append<T: Serialize>(&mut self, sample: &T) -> Result<(), DataError> {
        let mut line = serde_json::to_vec(sample).map_err(|e| DataError::BadLine {
            path: self.path.display().to_string(),
            line: 0,
            reason: e.to_string(),
        })?;
        line.push(b'\n');
        // One write call per line: with O_APPEND the line lands whole or (on a crash mid-call) torn at the
        // end, which the loader tolerates.
        self.file.write_all(&line).map_err(io(&self.path))?;
        self.file.flush().map_err(io(&self.path))
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// Write a whole data set to `path` atomically (temp file + rename), replacing what was there.
pub fn write_all<T: Serialize>(path: &Path, samples: &[T]) -> Result<(), DataError> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(io(path))?;
    }
    let tmp = path.with_extension("jsonl.tmp");
    let mut out = Vec::with_capacity(samples.len() * 120);
    for s in samples {
        serde_json::to_writer(&mut out, s).map_err(|e| DataError::BadLine {
            path: path.display().to_string(),
            line: 0,
            reason: e.to_string(),
        })?;
        out.push(b'\n');
    }
    std::fs::write(&tmp, &out).map_err(io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(i: usize) -> IkSample {
        IkSample {
            pose: Pose::new([0.1 * i as f64, 0.0, 0.7], [0.0, 0.1, 0.0]),
            joints: [0.1, -0.2, 0.3, i as f64],
        }
    }

    #[test]
    fn append_then_load_round_trips_and_survives_a_torn_tail() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("data").join(IK_FILE);
        {
            let (mut a, w) = Appender::open(&path).unwrap();
            assert!(w.is_none());
            for i in 0..3 {
                a.append(&sample(i)).unwrap();
            }
        }
        // A crash in the middle of a write leaves half a line.
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(br#"{"pose":{"position":[0.1,"#).unwrap();
        drop(f);
        let l: Loaded<IkSample> = load(&path).unwrap();
        assert_eq!(l.samples, (0..3).map(sample).collect::<Vec<_>>());
        assert!(l.torn_tail.unwrap().contains(":4:"));
        // Appending again cuts the torn line and keeps going.
        let (mut a, w) = Appender::open(&path).unwrap();
        assert!(w.unwrap().contains("incomplete"));
        a.append(&sample(3)).unwrap();
        let l: Loaded<IkSample> = load(&path).unwrap();
        assert_eq!(l.samples, (0..4).map(sample).collect::<Vec<_>>());
        assert!(l.torn_tail.is_none());
    }

    #[test]
    fn a_bad_line_in_the_middle_names_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(IK_FILE);
        let good = serde_json::to_string(&sample(0)).unwrap();
        std::fs::write(&path, format!("{good}\nnot json\n{good}\n")).unwrap();
        let e = load::<IkSample>(&path).unwrap_err().to_string();
        assert!(e.contains("ik.jsonl:2"), "{e}");
        assert!(load::<IkSample>(&dir.path().join("missing.jsonl"))
            .unwrap()
            .samples
            .is_empty());
    }
}
