//! Capture through OpenCV's videoio: a device (`/dev/videoN` or `N`), a video file, an image sequence
//! (printf pattern such as `frames/%04d.png`) or a stream URL, chosen by one SOURCE string. VideoCapture
//! runs on its own thread so that a camera that stops delivering is reported within a timeout instead of
//! blocking the engine's tick.

use crate::error::{CameraError, Result};
use opencv::core::Mat;
use opencv::prelude::*;
use opencv::videoio::{self, VideoCapture};
use softgrasp_engine::{Clock, DeviceError};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::Arc;
use std::time::Duration;

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Source {
    Device(i32),
    File(String),
    Sequence(String),
    Url(String),
}

impl Source {
    pub fn parse(s: &str) -> Result<Source> {
        let s = s.trim();
        if s.is_empty() {
            return Err(CameraError::Source {
                source_name: s.into(),
                reason: "empty source".into(),
            });
        }
        if let Some(n) = s.strip_prefix("/dev/video") {
            return n.parse().map(Source::Device).map_err(|_| CameraError::Source {
                source_name: s.into(),
                reason: "expected /dev/videoN".into(),
            });
        }
        if let Ok(n) = s.parse::<i32>() {
            return Ok(Source::Device(n));
        }
        if s.contains("://") {
            return Ok(Source::Url(s.into()));
        }
        if s.contains('%') {
            return Ok(Source::Sequence(s.into()));
        }
        if !std::path::Path::new(s).is_file() {
            return Err(CameraError::Source {
                source_name: s.into(),
                reason: "no such video file".into(),
            });
        }
        Ok(Source::File(s.into()))
    }

    pub fn describe(&self) -> String {
        match self {
            Source::Device(n) => format!("/dev/video{n}"),
            Source::File(p) | Source::Sequence(p) | Source::Url(p) => p.clone(),
        }
    }

    fn open(&self) -> opencv::Result<VideoCapture> {
        match self {
            Source::Device(n) => VideoCapture::new(*n, videoio::CAP_ANY),
            Source::Sequence(p) => VideoCapture::from_file(p, videoio::CAP_IMAGES),
            Source::File(p) | Source::Url(p) => VideoCapture::from_file(p, videoio::CAP_ANY),
        }
    }
}

type Reply = std::result::Result<(Mat, f64), String>;

/// A running capture: one frame per [`Capture::frame`] call, timestamped with the injected clock.
pub struct Capture {
    source: Source,
    requests: Sender<()>,
    replies: Receiver<Reply>,
    pending: bool,
    timeout: Duration,
    frames: u64,
}

impl Capture {
    /// Open `source`; fails if it does not open within `open_timeout`.
    pub fn open(
        source: Source,
        clock: Arc<dyn Clock>,
        timeout: Duration,
        open_timeout: Duration,
    ) -> Result<Capture> {
        let (req_tx, req_rx) = mpsc::channel::<()>();
        let (rep_tx, rep_rx) = mpsc::channel::<Reply>();
        let src = source.clone();
        std::thread::Builder::new()
            .name(format!("capture {}", source.describe()))
            .spawn(move || {
                let mut cap = match src.open() {
                    Ok(c) if c.is_opened().unwrap_or(false) => c,
                    Ok(_) => {
                        let _ = rep_tx.send(Err("OpenCV cannot open it".into()));
                        return;
                    }
                    Err(e) => {
                        let _ = rep_tx.send(Err(format!("OpenCV cannot open it: {}", e.message)));
                        return;
                    }
                };
                if matches!(src, Source::Device(_)) {
                    // Keep the driver's queue short so a frame is not seconds old.
                    let _ = cap.set(videoio::CAP_PROP_BUFFERSIZE, 1.0);
                }
                if rep_tx.send(Ok((Mat::default(), clock.now()))).is_err() {
                    return;
                }
                // One read per request; the thread ends when the Capture is dropped.
                while req_rx.recv().is_ok() {
                    let mut frame = Mat::default();
                    let reply = match cap.read(&mut frame) {
                        Ok(true) if !frame.empty() => Ok((frame, clock.now())),
                        Ok(_) => Err("stopped delivering frames (end of stream or device gone)".into()),
                        Err(e) => Err(format!("read failed: {}", e.message)),
                    };
                    if rep_tx.send(reply).is_err() {
                        return;
                    }
                }
            })
            .map_err(|e| CameraError::Source {
                source_name: source.describe(),
                reason: format!("no thread: {e}"),
            })?;
        match rep_rx.recv_timeout(open_timeout) {
            Ok(Ok(_)) => {}
            Ok(Err(reason)) => {
                return Err(CameraError::Source {
                    source_name: source.describe(),
                    reason,
                })
            }
            Err(_) => {
                return Err(CameraError::Source {
                    source_name: source.describe(),
                    reason: format!("did not open within {} ms", open_timeout.as_millis()),
                })
            }
        }
        Ok(Capture {
            source,
            requests: req_tx,
            replies: rep_rx,
            pending: false,
            timeout,
            frames: 0,
        })
    }

    pub fn describe(&self) -> String {
        self.source.describe()
    }

    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// The next frame (BGR) and the clock time it was read at.
    pub fn frame(&mut self) -> std::result::Result<(Mat, f64), DeviceError> {
        let device = format!("camera {}", self.describe());
        if !self.pending {
            if self.requests.send(()).is_err() {
                return Err(DeviceError::Disconnected {
                    device,
                    reason: "capture thread ended".into(),
                });
            }
            self.pending = true;
        }
        match self.replies.recv_timeout(self.timeout) {
            Ok(Ok(f)) => {
                self.pending = false;
                self.frames += 1;
                Ok(f)
            }
            Ok(Err(reason)) => {
                self.pending = false;
                Err(DeviceError::Disconnected {
                    device,
                    reason: format!("{reason} after {} frames", self.frames),
                })
            }
            // The read is still outstanding: the next call waits for it rather than asking again.
            Err(RecvTimeoutError::Timeout) => Err(DeviceError::Timeout {
                device,
                after_ms: self.timeout.as_millis() as u64,
            }),
            Err(RecvTimeoutError::Disconnected) => Err(DeviceError::Disconnected {
                device,
                reason: "capture thread ended".into(),
            }),
        }
    }
}
