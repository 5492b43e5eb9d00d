//! Capture through OpenCV's videoio: a device (`/dev/videoN` or `N`), a video file, an image sequence
//! (printf pattern such as `frames/%04d.png`) or a stream URL, chosen by one SOURCE string.
//!
//! A live source (a device or a stream) keeps producing frames whether or not anybody reads them, and
//! everything between it and the reader queues them: the socket, FFmpeg, the V4L2 driver's buffers.
//! Read one frame per observation and the frame is the *oldest* queued one, seconds or minutes old after
//! an idle gap (OpenCV 4.6 on a 20 fps MJPEG stream: 9, 21, 40 and 81 frames behind after 0.5, 1, 2 and
//! 4 s idle). So a live source is grabbed continuously on its own thread, which keeps only the newest
//! frame, stamped with when it was captured; a consumer asks for "a frame captured after T" (T = when
//! the arm settled) and gets it or "not yet". A lost source is opened again with backoff.
//!
//! Files and image sequences have no wall time: one frame is read per request, stamped when read.

use crate::arrival::ArrivalTiming;
use crate::error::{CameraError, Result};
use opencv::core::Mat;
use opencv::prelude::*;
use opencv::videoio::{self, VideoCapture};
use softgrasp_hal::devices::{CameraStatus, LinkState};
use softgrasp_hal::{Clock, DeviceError};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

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

    /// A device or a stream: it produces frames in wall time whether or not anybody reads them.
    pub fn is_live(&self) -> bool {
        matches!(self, Source::Device(_) | Source::Url(_))
    }

    fn open(&self, config: &CaptureConfig) -> std::result::Result<VideoCapture, String> {
        // What OpenCV and FFmpeg say about a source that does not open goes to the log, not the terminal.
        crate::native_log::route_native_logs();
        let ms = |d: Duration| i32::try_from(d.as_millis()).unwrap_or(i32::MAX);
        let timeouts = opencv::core::Vector::from_slice(&[
            videoio::CAP_PROP_OPEN_TIMEOUT_MSEC,
            ms(config.open_timeout),
            videoio::CAP_PROP_READ_TIMEOUT_MSEC,
            ms(config.read_timeout),
        ]);
        let cap = match self {
            Source::Device(n) => VideoCapture::new(*n, videoio::CAP_ANY),
            Source::Sequence(p) => VideoCapture::from_file(p, videoio::CAP_IMAGES),
            Source::File(p) => VideoCapture::from_file(p, videoio::CAP_ANY),
            // FFmpeg takes the timeouts, so a stream that stalls fails a grab instead of hanging it.
            Source::Url(p) => VideoCapture::from_file_with_params(p, videoio::CAP_FFMPEG, &timeouts),
        };
        let mut cap = cap.map_err(|e| format!("OpenCV cannot open it: {}", e.message))?;
        if !cap.is_opened().unwrap_or(false) {
            return Err("OpenCV cannot open it".into());
        }
        if matches!(self, Source::Device(_)) {
            // Fewer queued driver buffers: less for the grab thread to drain after a stall.
            let _ = cap.set(videoio::CAP_PROP_BUFFERSIZE, 1.0);
        }
        Ok(cap)
    }
}

/// How a capture opens, times out, stamps and reconnects.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CaptureConfig {
    /// How long opening may take (a network stream negotiates first).
    pub open_timeout: Duration,
    /// A live source silent this long counts as lost (and is opened again); a file's read may take
    /// this long.
    pub read_timeout: Duration,
    /// How long a frame may take from its capture to its arrival here (exposure, encoding, transport),
    /// which the stamps allow for when the source gives no capture time of its own. None: one measured
    /// frame period.
    pub latency: Option<Duration>,
    /// The first wait before opening a lost source again; it doubles up to `max_backoff`.
    pub backoff: Duration,
    pub max_backoff: Duration,
}

impl Default for CaptureConfig {
    fn default() -> CaptureConfig {
        CaptureConfig {
            open_timeout: Duration::from_secs(10),
            read_timeout: Duration::from_secs(2),
            latency: None,
            backoff: Duration::from_millis(250),
            max_backoff: Duration::from_secs(4),
        }
    }
}

/// One frame: the BGR image, when it was captured (clock seconds, never later than the truth: a frame
/// stamped at or after T was captured at or after T, so far as the latency allowance holds), when it
/// arrived here, and its number since the capture opened.
#[derive(Debug, Clone)]
pub struct Captured {
    pub image: Arc<Mat>,
    pub time: f64,
    pub arrived: f64,
    pub seq: u64,
}

/// What the grab thread shares with the consumers.
struct Shared {
    state: Mutex<State>,
    changed: Condvar,
    stop: AtomicBool,
}

struct State {
    newest: Option<Captured>,
    link: LinkState,
    error: Option<String>,
    /// The thread has ended (stopped, or the first open failed): nothing more will come.
    ended: bool,
    frames: u64,
    dropped: u64,
    reconnects: u64,
    fps: Option<f64>,
    last_arrival: Option<f64>,
    age_in_use: Option<f64>,
    /// On-demand sources: frames asked for and frames read.
    asked: u64,
    read: u64,
}

fn lock(shared: &Shared) -> MutexGuard<'_, State> {
    // A panic while holding the lock leaves plain counters and a frame: still usable.
    shared.state.lock().unwrap_or_else(|p| p.into_inner())
}

/// Wait up to `d` for a change (a frame, a link state, a stop), the lock given back.
fn wait<'a>(shared: &'a Shared, s: MutexGuard<'a, State>, d: Duration) -> MutexGuard<'a, State> {
    shared
        .changed
        .wait_timeout(s, d)
        .unwrap_or_else(|p| p.into_inner())
        .0
}

/// A running capture (see the module's documentation). Dropping it stops the thread.
pub struct Capture {
    source: Source,
    config: CaptureConfig,
    clock: Arc<dyn Clock>,
    shared: Arc<Shared>,
}

impl Capture {
    /// Open `source`; fails if it does not open, or gives no frame, within `config.open_timeout`.
    pub fn open(source: Source, clock: Arc<dyn Clock>, config: CaptureConfig) -> Result<Capture> {
        let shared = Arc::new(Shared {
            state: Mutex::new(State {
                newest: None,
                link: LinkState::Connecting,
                error: None,
                ended: false,
                frames: 0,
                dropped: 0,
                reconnects: 0,
                fps: None,
                last_arrival: None,
                age_in_use: None,
                asked: 0,
                read: 0,
            }),
            changed: Condvar::new(),
            stop: AtomicBool::new(false),
        });
        let live = source.is_live();
        let thread = {
            let (source, shared, clock) = (source.clone(), shared.clone(), clock.clone());
            std::thread::Builder::new()
                .name(format!("capture {}", source.describe()))
                .spawn(move || {
                    if live {
                        grab_live(&source, &config, &*clock, &shared)
                    } else {
                        read_on_demand(&source, &config, &*clock, &shared)
                    }
                    lock(&shared).ended = true;
                    shared.changed.notify_all();
                })
        };
        if let Err(e) = thread {
            return Err(CameraError::Source {
                source_name: source.describe(),
                reason: format!("no thread: {e}"),
            });
        }
        let capture = Capture {
            source,
            config,
            clock,
            shared,
        };
        capture.wait_open()?;
        Ok(capture)
    }

    /// Until the source opened (a live one: gave its first stamped frame) or failed.
    fn wait_open(&self) -> Result<()> {
        let start = Instant::now();
        let deadline = start + self.config.open_timeout;
        let mut s = lock(&self.shared);
        loop {
            let opened = if self.source.is_live() {
                s.newest.is_some()
            } else {
                s.link == LinkState::Connected
            };
            if opened {
                return Ok(());
            }
            if s.ended {
                let mut reason = s
                    .error
                    .clone()
                    .unwrap_or_else(|| "the capture thread ended".into());
                // FFmpeg gave up at its open timeout (a server that accepts and never answers).
                if start.elapsed() >= self.config.open_timeout.mul_f64(0.9) {
                    reason = format!(
                        "did not open within {} ms: {reason}",
                        self.config.open_timeout.as_millis()
                    );
                }
                return Err(CameraError::Source {
                    source_name: self.source.describe(),
                    reason,
                });
            }
            let now = Instant::now();
            if now >= deadline {
                drop(s);
                self.shared.stop.store(true, Ordering::SeqCst);
                let why = match lock(&self.shared).error.clone() {
                    Some(e) => format!(": {e}"),
                    None => String::new(),
                };
                return Err(CameraError::Source {
                    source_name: self.source.describe(),
                    reason: format!(
                        "did not open within {} ms (no frame came){why}",
                        self.config.open_timeout.as_millis()
                    ),
                });
            }
            s = wait(&self.shared, s, deadline - now);
        }
    }

    pub fn describe(&self) -> String {
        self.source.describe()
    }

    pub fn is_live(&self) -> bool {
        self.source.is_live()
    }

    fn device(&self) -> String {
        format!("camera {}", self.describe())
    }

    /// Frames grabbed (live) or read (on demand) so far.
    pub fn frames(&self) -> u64 {
        lock(&self.shared).frames
    }

    /// The newest frame if it was captured at or after `not_before` (clock seconds). A live source
    /// answers at once: None while its newest frame is older. A file or sequence reads its next frame
    /// (stamped when read). A lost live source is an error (a link loss) while it reconnects.
    pub fn frame_since(&self, not_before: f64) -> std::result::Result<Option<Captured>, DeviceError> {
        if !self.is_live() {
            return self.read_next().map(Some);
        }
        let s = lock(&self.shared);
        self.check_live(&s)?;
        Ok(s.newest.clone().filter(|f| f.time >= not_before))
    }

    /// [`Capture::frame_since`], waiting up to `timeout` for such a frame.
    pub fn wait_frame_since(
        &self,
        not_before: f64,
        timeout: Duration,
    ) -> std::result::Result<Captured, DeviceError> {
        if !self.is_live() {
            return self.read_next();
        }
        let deadline = Instant::now() + timeout;
        let mut s = lock(&self.shared);
        loop {
            self.check_live(&s)?;
            if let Some(f) = s.newest.as_ref().filter(|f| f.time >= not_before) {
                return Ok(f.clone());
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(DeviceError::Timeout {
                    device: self.device(),
                    after_ms: timeout.as_millis() as u64,
                });
            }
            s = wait(&self.shared, s, deadline - now);
        }
    }

    /// The next frame: for a live source the first captured from now on, for a file the next one read.
    pub fn next_frame(&self) -> std::result::Result<Captured, DeviceError> {
        self.wait_frame_since(self.clock.now(), self.config.read_timeout)
    }

    /// The newest frame, whatever its age (for display); a file reads its next one.
    pub fn newest(&self) -> std::result::Result<Captured, DeviceError> {
        if !self.is_live() {
            return self.read_next();
        }
        let s = lock(&self.shared);
        self.check_live(&s)?;
        s.newest.clone().ok_or_else(|| DeviceError::Timeout {
            device: self.device(),
            after_ms: self.config.read_timeout.as_millis() as u64,
        })
    }

    /// A consumer used a frame captured at `captured` (clock seconds): its age then goes in the status.
    pub fn note_use(&self, captured: f64) {
        let age = self.clock.now() - captured;
        lock(&self.shared).age_in_use = Some(age);
    }

    /// Link, frame rate, dropped frames and the age of the frame last used.
    pub fn status(&self) -> CameraStatus {
        let s = lock(&self.shared);
        let mut link = s.link;
        let mut error = s.error.clone();
        // A grab stuck on a source that went quiet: say so before FFmpeg's timeout ends it.
        let silence = self.config.read_timeout.as_secs_f64() * self.clock.wall_rate().unwrap_or(1.0);
        if let (true, LinkState::Connected, Some(t)) = (self.is_live(), link, s.last_arrival) {
            let quiet = self.clock.now() - t;
            if quiet > silence {
                link = LinkState::Lost;
                error = Some(format!("no frame for {quiet:.1} s"));
            }
        }
        CameraStatus {
            link,
            live: self.is_live(),
            fps: s.fps,
            frames: s.frames,
            dropped: s.dropped,
            reconnects: s.reconnects,
            age_in_use: s.age_in_use,
            error,
        }
    }

    /// A live source's link as a consumer must see it: up, or a link-loss error naming why.
    fn check_live(&self, s: &State) -> std::result::Result<(), DeviceError> {
        if s.ended {
            return Err(DeviceError::Disconnected {
                device: self.device(),
                reason: s.error.clone().unwrap_or_else(|| "capture thread ended".into()),
            });
        }
        match s.link {
            LinkState::Connected => Ok(()),
            LinkState::Connecting | LinkState::Lost | LinkState::Reconnecting => {
                Err(DeviceError::Disconnected {
                    device: self.device(),
                    reason: format!(
                        "{}; reconnecting (reconnects so far: {})",
                        s.error.clone().unwrap_or_else(|| "link lost".into()),
                        s.reconnects
                    ),
                })
            }
        }
    }

    /// On-demand sources: ask the thread for one frame and wait for it.
    fn read_next(&self) -> std::result::Result<Captured, DeviceError> {
        let deadline = Instant::now() + self.config.read_timeout;
        let mut s = lock(&self.shared);
        s.asked += 1;
        let want = s.asked;
        self.shared.changed.notify_all();
        loop {
            if s.read >= want {
                if let Some(e) = s.error.clone() {
                    return Err(DeviceError::Disconnected {
                        device: self.device(),
                        reason: format!("{e} after {} frames", s.frames),
                    });
                }
                if let Some(f) = s.newest.clone() {
                    return Ok(f);
                }
            }
            if s.ended {
                return Err(DeviceError::Disconnected {
                    device: self.device(),
                    reason: s.error.clone().unwrap_or_else(|| "capture thread ended".into()),
                });
            }
            let now = Instant::now();
            if now >= deadline {
                // The read is still outstanding: the next call waits for a newer one.
                return Err(DeviceError::Timeout {
                    device: self.device(),
                    after_ms: self.config.read_timeout.as_millis() as u64,
                });
            }
            s = wait(&self.shared, s, deadline - now);
        }
    }
}

impl Drop for Capture {
    fn drop(&mut self) {
        // The thread sees this between grabs (within a frame period, or FFmpeg's read timeout).
        self.shared.stop.store(true, Ordering::SeqCst);
        self.shared.changed.notify_all();
    }
}

/// Sleep `d` unless the capture is stopped first; false when stopped.
fn sleep_unless_stopped(shared: &Shared, d: Duration) -> bool {
    let deadline = Instant::now() + d;
    let mut s = lock(shared);
    while !shared.stop.load(Ordering::SeqCst) {
        let now = Instant::now();
        if now >= deadline {
            return true;
        }
        s = wait(shared, s, deadline - now);
    }
    false
}

/// The live grab loop: open, grab every frame, keep the newest; on loss, open again with backoff.
fn grab_live(source: &Source, config: &CaptureConfig, clock: &dyn Clock, shared: &Shared) {
    let mut opened_once = false;
    let mut backoff = config.backoff;
    while !shared.stop.load(Ordering::SeqCst) {
        let cap = source.open(config);
        let mut cap = match cap {
            Ok(cap) => cap,
            Err(reason) => {
                let mut s = lock(shared);
                s.error = Some(reason);
                if !opened_once {
                    // The first open failing is the caller's error (a wrong URL, a missing device).
                    return;
                }
                s.link = LinkState::Reconnecting;
                drop(s);
                shared.changed.notify_all();
                if !sleep_unless_stopped(shared, backoff) {
                    return;
                }
                backoff = (backoff * 2).min(config.max_backoff);
                continue;
            }
        };
        if opened_once {
            lock(shared).reconnects += 1;
        }
        opened_once = true;
        let reason = grab_frames(&mut cap, source, config, clock, shared, &mut backoff);
        let Some(reason) = reason else { return };
        let mut s = lock(shared);
        tracing::warn!(source = %source.describe(), %reason, "camera link lost; reconnecting");
        s.link = LinkState::Lost;
        s.error = Some(reason);
        drop(s);
        shared.changed.notify_all();
        if !sleep_unless_stopped(shared, backoff) {
            return;
        }
        backoff = (backoff * 2).min(config.max_backoff);
    }
}

/// Grab frames from an open live source until it fails (returns why) or the capture stops (None).
fn grab_frames(
    cap: &mut VideoCapture,
    source: &Source,
    config: &CaptureConfig,
    clock: &dyn Clock,
    shared: &Shared,
    backoff: &mut Duration,
) -> Option<String> {
    let rate = clock.wall_rate().unwrap_or(1.0);
    let latency = config.latency.map(|d| d.as_secs_f64() * rate);
    let mut timing = ArrivalTiming::new(rate, latency);
    let mut seq = 0u64;
    loop {
        if shared.stop.load(Ordering::SeqCst) {
            return None;
        }
        match cap.grab() {
            Ok(true) => {}
            Ok(false) => return Some("stopped delivering frames (end of stream or device gone)".into()),
            Err(e) => return Some(format!("grab failed: {}", e.message)),
        }
        let mut image = Mat::default();
        match cap.retrieve(&mut image, 0) {
            Ok(true) if !image.empty() => {}
            Ok(_) => return Some("delivered an empty frame".into()),
            Err(e) => return Some(format!("decoding a frame failed: {}", e.message)),
        }
        let arrived = clock.now();
        let kernel = matches!(source, Source::Device(_))
            .then(|| device_capture_time(cap, clock, rate))
            .flatten();
        let stamp = timing.frame(arrived, kernel);
        seq += 1;
        let mut s = lock(shared);
        s.frames += 1;
        s.last_arrival = Some(arrived);
        s.dropped += stamp.dropped;
        s.fps = timing.fps();
        if let Some(time) = stamp.time {
            s.newest = Some(Captured {
                image: Arc::new(image),
                time,
                arrived,
                seq,
            });
            if s.link != LinkState::Connected {
                s.link = LinkState::Connected;
                s.error = None;
                *backoff = config.backoff;
            }
        }
        drop(s);
        shared.changed.notify_all();
    }
}

/// A V4L2 frame's capture time from the driver's buffer timestamp (CLOCK_MONOTONIC, milliseconds, as
/// OpenCV's CAP_PROP_POS_MSEC gives it for V4L2), on the engine's clock; None when the backend gives
/// something else (0 before the first frame, or another clock), so the arrival stamps are used.
fn device_capture_time(cap: &VideoCapture, clock: &dyn Clock, rate: f64) -> Option<f64> {
    let ms = cap.get(videoio::CAP_PROP_POS_MSEC).ok()?;
    let now_ms = monotonic_ms()?;
    let behind = (now_ms - ms) / 1e3;
    (ms > 0.0 && (0.0..1.0).contains(&behind)).then(|| clock.now() - behind * rate)
}

fn monotonic_ms() -> Option<f64> {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec into the valid, exclusively borrowed `ts`.
    let r = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    (r == 0).then(|| ts.tv_sec as f64 * 1e3 + ts.tv_nsec as f64 / 1e6)
}

/// The on-demand read loop of a file or image sequence: one frame per request, stamped when read.
fn read_on_demand(source: &Source, config: &CaptureConfig, clock: &dyn Clock, shared: &Shared) {
    let mut cap = match source.open(config) {
        Ok(cap) => cap,
        Err(reason) => {
            lock(shared).error = Some(reason);
            return;
        }
    };
    {
        let mut s = lock(shared);
        s.link = LinkState::Connected;
    }
    shared.changed.notify_all();
    let mut seq = 0u64;
    loop {
        let mut s = lock(shared);
        while s.read >= s.asked && !shared.stop.load(Ordering::SeqCst) {
            s = shared.changed.wait(s).unwrap_or_else(|p| p.into_inner());
        }
        if shared.stop.load(Ordering::SeqCst) {
            return;
        }
        drop(s);
        let mut image = Mat::default();
        let result = match cap.read(&mut image) {
            Ok(true) if !image.empty() => Ok(image),
            Ok(_) => Err("stopped delivering frames (end of stream or device gone)".to_string()),
            Err(e) => Err(format!("read failed: {}", e.message)),
        };
        let time = clock.now();
        let mut s = lock(shared);
        s.read = s.asked;
        match result {
            Ok(image) => {
                seq += 1;
                s.frames += 1;
                s.last_arrival = Some(time);
                s.newest = Some(Captured {
                    image: Arc::new(image),
                    time,
                    arrived: time,
                    seq,
                });
            }
            Err(reason) => {
                s.link = LinkState::Lost;
                s.error = Some(reason);
                drop(s);
                shared.changed.notify_all();
                return;
            }
        }
        drop(s);
        shared.changed.notify_all();
    }
}
