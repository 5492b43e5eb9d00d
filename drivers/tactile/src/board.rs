//! The host side of the tactile board: one background thread owns the serial port, decodes frames, keeps
//! the link alive (heartbeats, silence detection, reconnect with backoff) and puts the pump into its safe
//! state when the link is lost. [`SerialTactile`] and [`SerialGripper`] are two views of that one link.

use crate::protocol::{
    self, kind, Ack, AckStatus, BoardStatus, DecodeError, Decoder, DecoderStats, ErrorReport, Frame, Message,
    PumpAction, PumpCommand, PumpStatus, TactileData, Version, CHANNELS, PROTOCOL_VERSION,
};
use serialport::TTYPort;
use softgrasp_hal::clock::Clock;
use softgrasp_hal::devices::{
    DeviceError, Gripper, GripperCommand, GripperState, LinkState, Tactile, TactileFrame,
};
use std::collections::VecDeque;
use std::io::{self, Read, Write};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// What the pump is told to do when the link is lost (and again when it comes back).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkLossAction {
    /// Open the gripper: drops whatever it holds, but it cannot squeeze anything while nobody watches.
    Deflate,
    /// Keep the grasp: the object stays held, the pump stays off.
    Hold,
}

impl LinkLossAction {
    fn command(self) -> PumpCommand {
        PumpCommand {
            action: match self {
                LinkLossAction::Deflate => PumpAction::Deflate,
                LinkLossAction::Hold => PumpAction::Hold,
            },
            duration_ms: 0,
            pressure_pa: 0,
        }
    }
}

/// Link settings. The timeouts are physical (a serial line at wall time), so they run on `Instant`, not on
/// the injected clock, which only stamps frames.
#[derive(Debug, Clone)]
pub struct BoardConfig {
    pub baud: u32,
    /// Tactile data rate asked of the board, 1..=100 Hz.
    pub rate_hz: u8,
    /// No valid frame for this long and the link is lost. The board sends a heartbeat every 50 ms.
    pub link_timeout: Duration,
    /// Period of the host heartbeat.
    pub heartbeat_period: Duration,
    /// Watchdog the board is asked to enforce: no host frame for this long and it deflates on its own.
    pub board_watchdog_ms: u16,
    /// How long `open` waits for the version handshake (an Arduino Uno resets when the port opens and
    /// its bootloader takes up to ~2 s).
    pub handshake_timeout: Duration,
    /// Hello is repeated at this period until the board answers.
    pub hello_period: Duration,
    /// After this many unanswered Hellos the port is closed and opened again.
    pub hellos_before_reopen: u32,
    /// A pump command not acknowledged within this is reported as a timeout.
    pub ack_timeout: Duration,
    pub on_link_loss: LinkLossAction,
    /// Reopen attempts start at the first and double up to the second.
    pub reconnect_backoff: (Duration, Duration),
    /// Read timeout of one poll of the port: the worker's reaction time.
    pub poll_interval: Duration,
    /// `Gripper::command(Inflate)` parameters (0 = until the next command / no pressure target).
    pub inflate_ms: u16,
    pub inflate_pressure_pa: u16,
    /// `Gripper::command(Deflate)` duration (0 = until the next command).
    pub deflate_ms: u16,
}

impl Default for BoardConfig {
    fn default() -> Self {
        BoardConfig {
            baud: 115_200,
            rate_hz: 100,
            link_timeout: Duration::from_millis(150),
            heartbeat_period: Duration::from_millis(50),
            board_watchdog_ms: 500,
            handshake_timeout: Duration::from_secs(3),
            hello_period: Duration::from_millis(200),
            hellos_before_reopen: 5,
            ack_timeout: Duration::from_millis(250),
            on_link_loss: LinkLossAction::Deflate,
            reconnect_backoff: (Duration::from_millis(20), Duration::from_secs(1)),
            poll_interval: Duration::from_millis(5),
            inflate_ms: 0,
            inflate_pressure_pa: 0,
            deflate_ms: 0,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum TactileError {
    #[error("tactile board {path}: cannot open the serial port: {source}")]
    Open {
        path: String,
        #[source]
        source: serialport::Error,
    },
    #[error("tactile board {path}: no version handshake within {waited_ms} ms ({detail})")]
    Handshake {
        path: String,
        waited_ms: u64,
        detail: String,
    },
    #[error("tactile board {path}: board speaks protocol {board}, this host speaks {host}")]
    VersionMismatch { path: String, board: u8, host: u8 },
    #[error("tactile board: bad configuration: {0}")]
    Config(String),
}

/// Counters over the life of the link (all reconnects included).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// Decoder counters: frames, dropped (sequence gaps), corrupt (CRC/length), malformed, garbage bytes.
    pub decoder: DecoderStats,
    pub tactile_frames: u64,
    pub board_errors: u64,
    /// Times the link was lost (silence or port error) after being up.
    pub link_losses: u64,
    /// Handshakes after the first.
    pub reconnects: u64,
    /// Link-loss pump commands written (on loss, best effort, and after each handshake).
    pub safe_commands_sent: u64,
    /// Frames dropped from the `next_frame` queue because nobody read them.
    pub queue_overflow: u64,
    pub write_timeouts: u64,
}

/// A consistent picture of the link, for the monitor and the TUI.
#[derive(Debug, Clone)]
pub struct LinkSnapshot {
    pub link: LinkState,
    /// Why the link is not up, when it is not.
    pub reason: Option<String>,
    pub version: Option<Version>,
    pub status: Option<BoardStatus>,
    pub last_board_error: Option<ErrorReport>,
    pub stats: LinkStats,
}

#[derive(Debug, Clone, PartialEq)]
enum Down {
    /// Port cannot be opened or failed; the worker is reopening it.
    Port(String),
    /// Port open, board silent.
    Silent,
    /// Board answered with another protocol version.
    Incompatible(u8),
    /// The board ended the session itself (its host watchdog expired): it still heartbeats but no longer
    /// streams, so the host must handshake again.
    SessionEnded(String),
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum CommandOutcome {
    Acked(AckStatus),
    NotSent,
}

const QUEUE_CAP: usize = 1024;
const OUTCOMES_CAP: usize = 64;

struct Inner {
    link: LinkState,
    down: Option<Down>,
    version: Option<Version>,
    /// Incremented at each handshake; frames carry the session they arrived in.
    session: u64,
    latest: Option<(u64, TactileFrame)>,
    queue: VecDeque<TactileFrame>,
    status: Option<(u64, f64, BoardStatus)>,
    /// True from a pump command's acknowledgement until the next heartbeat: the status held then is from
    /// before the board obeyed, and reading it would report e.g. `idle` just after a `release` was acked.
    status_predates_pump_ack: bool,
    last_board_error: Option<ErrorReport>,
    outbox: VecDeque<(u16, Message)>,
    outcomes: VecDeque<((u8, u16), CommandOutcome)>,
    /// Per-frame-type sequence counters of host frames (the protocol numbers each type on its own).
    host_seq: [u16; 256],
    stats: LinkStats,
    stop: bool,
}

impl Inner {
    fn next_seq(&mut self, kind_code: u8) -> u16 {
        let s = &mut self.host_seq[kind_code as usize];
        let seq = *s;
        *s = s.wrapping_add(1);
        seq
    }

    fn record_outcome(&mut self, key: (u8, u16), outcome: CommandOutcome) {
        if self.outcomes.len() >= OUTCOMES_CAP {
            self.outcomes.pop_front();
        }
        self.outcomes.push_back((key, outcome));
    }

    fn reason(&self, link_timeout: Duration) -> Option<String> {
        self.down.as_ref().map(|d| match d {
            Down::Port(r) => r.clone(),
            Down::Silent => format!("board silent for more than {} ms", link_timeout.as_millis()),
            Down::SessionEnded(r) => format!("board ended the session: {r}"),
            Down::Incompatible(v) => {
                format!("board speaks protocol {v}, this host speaks {PROTOCOL_VERSION}")
            }
        })
    }
}

struct Shared {
    inner: Mutex<Inner>,
    changed: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Inner> {
        // A panic while holding the lock cannot leave Inner half-updated in a way that matters more than
        // losing the link, so a poisoned lock is used as it is.
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn wait_until<'a>(&self, mut guard: MutexGuard<'a, Inner>, deadline: Instant) -> MutexGuard<'a, Inner> {
        let now = Instant::now();
        if now >= deadline {
            return guard;
        }
        guard = match self.changed.wait_timeout(guard, deadline - now) {
            Ok((g, _)) => g,
            Err(e) => e.into_inner().0,
        };
        guard
    }
}

/// Stops the worker when the last device handle goes.
struct LinkGuard {
    shared: Arc<Shared>,
    path: String,
    config: BoardConfig,
    worker: Option<JoinHandle<()>>,
}

impl Drop for LinkGuard {
    fn drop(&mut self) {
        self.shared.lock().stop = true;
        self.shared.changed.notify_all();
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
    }
}

/// Opens the board and hands out its two device views.
pub struct TactileBoard;

impl TactileBoard {
    /// Open `path`, do the version handshake and start streaming at `config.rate_hz`.
    pub fn open(
        path: &str,
        config: BoardConfig,
        clock: Arc<dyn Clock>,
    ) -> Result<(SerialTactile, SerialGripper), TactileError> {
        if config.rate_hz == 0 || config.rate_hz > protocol::MAX_RATE_HZ {
            return Err(TactileError::Config(format!(
                "rate {} Hz is outside 1..={}",
                config.rate_hz,
                protocol::MAX_RATE_HZ
            )));
        }
        let port = open_port(path, &config).map_err(|source| TactileError::Open {
            path: path.to_string(),
            source,
        })?;
        let shared = Arc::new(Shared {
            inner: Mutex::new(Inner {
                link: LinkState::Connecting,
                down: Some(Down::Silent),
                version: None,
                session: 0,
                latest: None,
                queue: VecDeque::new(),
                status: None,
                status_predates_pump_ack: false,
                last_board_error: None,
                outbox: VecDeque::new(),
                outcomes: VecDeque::new(),
                host_seq: [0; 256],
                stats: LinkStats::default(),
                stop: false,
            }),
            changed: Condvar::new(),
        });
        let worker = Worker::new(path.to_string(), config.clone(), shared.clone(), clock, port);
        let handle = std::thread::Builder::new()
            .name("tactile-link".into())
            .spawn(move || worker.run())
            .map_err(|e| TactileError::Config(format!("cannot start the link thread: {e}")))?;
        let guard = Arc::new(LinkGuard {
            shared: shared.clone(),
            path: path.to_string(),
            config: config.clone(),
            worker: Some(handle),
        });
        let deadline = Instant::now() + config.handshake_timeout;
        let mut inner = shared.lock();
        loop {
            if inner.link == LinkState::Connected {
                break;
            }
            if let Some(Down::Incompatible(board)) = inner.down {
                return Err(TactileError::VersionMismatch {
                    path: path.to_string(),
                    board,
                    host: PROTOCOL_VERSION,
                });
            }
            if Instant::now() >= deadline {
                let detail = inner.reason(config.link_timeout).unwrap_or_default();
                return Err(TactileError::Handshake {
                    path: path.to_string(),
                    waited_ms: config.handshake_timeout.as_millis() as u64,
                    detail,
                });
            }
            inner = shared.wait_until(inner, deadline);
        }
        drop(inner);
        Ok((SerialTactile { guard: guard.clone() }, SerialGripper { guard }))
    }
}

fn open_port(path: &str, config: &BoardConfig) -> Result<TTYPort, serialport::Error> {
    serialport::new(path, config.baud)
        .timeout(config.poll_interval)
        .open_native()
}

fn not_connected(device: String, inner: &Inner, config: &BoardConfig) -> DeviceError {
    let reason = inner
        .reason(config.link_timeout)
        .unwrap_or_else(|| "connecting".to_string());
    match inner.down {
        Some(Down::Silent) if inner.link == LinkState::Lost => DeviceError::Timeout {
            device,
            after_ms: config.link_timeout.as_millis() as u64,
        },
        _ => DeviceError::Disconnected { device, reason },
    }
}

fn snapshot_of(guard: &LinkGuard) -> LinkSnapshot {
    let inner = guard.shared.lock();
    LinkSnapshot {
        link: inner.link,
        reason: inner.reason(guard.config.link_timeout),
        version: inner.version,
        status: inner.status.map(|(_, _, s)| s),
        last_board_error: inner.last_board_error.clone(),
        stats: inner.stats,
    }
}

/// `what on PATH (firmware x.y.z, protocol p, r Hz)`, or the link state when it is not up; with
/// `counters`, the dropped and corrupt frame counts too, so wherever the device is named (the TUI header)
/// the operator sees them.
fn describe_of(guard: &LinkGuard, what: &str, counters: bool) -> String {
    let inner = guard.shared.lock();
    let link = match (&inner.version, inner.link) {
        (Some(v), LinkState::Connected) => format!(
            "firmware {}.{}.{}, protocol {}, {} Hz",
            v.firmware.0, v.firmware.1, v.firmware.2, v.protocol, guard.config.rate_hz
        ),
        (_, LinkState::Connected) => "connected".to_string(),
        (_, LinkState::Connecting) => "connecting".to_string(),
        (_, LinkState::Lost) => "link lost".to_string(),
        (_, LinkState::Reconnecting) => "reconnecting".to_string(),
    };
    if counters {
        let d = inner.stats.decoder;
        format!(
            "{what} on {} ({link}; {} dropped, {} corrupt)",
            guard.path, d.dropped, d.corrupt
        )
    } else {
        format!("{what} on {} ({link})", guard.path)
    }
}

/// The MPR121's 12 channels as a [`Tactile`].
pub struct SerialTactile {
    guard: Arc<LinkGuard>,
}

impl SerialTactile {
    fn device(&self) -> String {
        format!("tactile board {}", self.guard.path)
    }

    pub fn snapshot(&self) -> LinkSnapshot {
        snapshot_of(&self.guard)
    }

    /// The next frame in arrival order (every frame, unlike `read`, which gives the newest), waiting up to
    /// `timeout`. Frames that arrived before a link loss are still handed out; after them the loss is.
    pub fn next_frame(&mut self, timeout: Duration) -> Result<TactileFrame, DeviceError> {
        let deadline = Instant::now() + timeout;
        let shared = self.guard.shared.clone();
        let mut inner = shared.lock();
        loop {
            if let Some(f) = inner.queue.pop_front() {
                return Ok(f);
            }
            if inner.link != LinkState::Connected {
                return Err(not_connected(self.device(), &inner, &self.guard.config));
            }
            if Instant::now() >= deadline {
                return Err(DeviceError::Timeout {
                    device: self.device(),
                    after_ms: timeout.as_millis() as u64,
                });
            }
            inner = shared.wait_until(inner, deadline);
        }
    }
}

impl Tactile for SerialTactile {
    /// The newest frame of the current session. Waits up to the link timeout for the first one after a
    /// (re)connect; a silent board gives `Timeout`, a missing port `Disconnected`.
    fn read(&mut self) -> Result<TactileFrame, DeviceError> {
        let deadline = Instant::now() + self.guard.config.link_timeout;
        let shared = self.guard.shared.clone();
        let mut inner = shared.lock();
        loop {
            if inner.link != LinkState::Connected {
                return Err(not_connected(self.device(), &inner, &self.guard.config));
            }
            if let Some((session, frame)) = &inner.latest {
                if *session == inner.session {
                    return Ok(frame.clone());
                }
            }
            if Instant::now() >= deadline {
                return Err(DeviceError::Timeout {
                    device: self.device(),
                    after_ms: self.guard.config.link_timeout.as_millis() as u64,
                });
            }
            inner = shared.wait_until(inner, deadline);
        }
    }

    fn describe(&self) -> String {
        describe_of(&self.guard, "tactile board", true)
    }
}

/// The pump as a [`Gripper`].
pub struct SerialGripper {
    guard: Arc<LinkGuard>,
}

impl SerialGripper {
    fn device(&self) -> String {
        format!("pump {}", self.guard.path)
    }

    pub fn snapshot(&self) -> LinkSnapshot {
        snapshot_of(&self.guard)
    }

    /// Send one pump command and wait for its acknowledgement.
    pub fn send(&mut self, command: PumpCommand) -> Result<(), DeviceError> {
        let shared = self.guard.shared.clone();
        let config = &self.guard.config;
        let mut inner = shared.lock();
        if inner.link != LinkState::Connected {
            return Err(not_connected(self.device(), &inner, config));
        }
        let seq = inner.next_seq(kind::PUMP);
        inner.outbox.push_back((seq, Message::Pump(command)));
        shared.changed.notify_all();
        let deadline = Instant::now() + config.ack_timeout;
        loop {
            let found = inner
                .outcomes
                .iter()
                .find(|(key, _)| *key == (kind::PUMP, seq))
                .map(|(_, o)| *o);
            match found {
                Some(CommandOutcome::Acked(AckStatus::Ok)) => return Ok(()),
                Some(CommandOutcome::Acked(status)) => {
                    return Err(DeviceError::Refused {
                        device: self.device(),
                        reason: format!("board answered {status:?} to {command:?}"),
                    })
                }
                Some(CommandOutcome::NotSent) => return Err(not_connected(self.device(), &inner, config)),
                None => {}
            }
            if Instant::now() >= deadline {
                return Err(DeviceError::Timeout {
                    device: self.device(),
                    after_ms: config.ack_timeout.as_millis() as u64,
                });
            }
            inner = shared.wait_until(inner, deadline);
        }
    }
}

impl Gripper for SerialGripper {
    fn command(&mut self, cmd: GripperCommand) -> Result<(), DeviceError> {
        let c = &self.guard.config;
        let command = match cmd {
            GripperCommand::Inflate => PumpCommand {
                action: PumpAction::Inflate,
                duration_ms: c.inflate_ms,
                pressure_pa: c.inflate_pressure_pa,
            },
            GripperCommand::Deflate => PumpCommand {
                action: PumpAction::Deflate,
                duration_ms: c.deflate_ms,
                pressure_pa: 0,
            },
            GripperCommand::Hold => PumpCommand {
                action: PumpAction::Hold,
                duration_ms: 0,
                pressure_pa: 0,
            },
        };
        self.send(command)
    }

    /// The pump state of the board's latest heartbeat in this session (20 Hz), waiting for the first
    /// heartbeat after an acknowledged pump command so that a state read after a command shows it.
    fn state(&mut self) -> Result<GripperState, DeviceError> {
        let shared = self.guard.shared.clone();
        let config = &self.guard.config;
        let deadline = Instant::now() + config.link_timeout;
        let mut inner = shared.lock();
        loop {
            if inner.link != LinkState::Connected {
                return Err(not_connected(self.device(), &inner, config));
            }
            if let Some((session, time, s)) = inner.status {
                if session == inner.session && !inner.status_predates_pump_ack {
                    return Ok(GripperState {
                        time,
                        pump: match s.pump {
                            PumpStatus::Idle => softgrasp_hal::devices::PumpState::Idle,
                            PumpStatus::Inflating => softgrasp_hal::devices::PumpState::Inflating,
                            PumpStatus::Deflating => softgrasp_hal::devices::PumpState::Deflating,
                            PumpStatus::Holding => softgrasp_hal::devices::PumpState::Holding,
                        },
                        inflation: s.inflation as f64 / 255.0,
                    });
                }
            }
            if Instant::now() >= deadline {
                return Err(DeviceError::Timeout {
                    device: self.device(),
                    after_ms: config.link_timeout.as_millis() as u64,
                });
            }
            inner = shared.wait_until(inner, deadline);
        }
    }

    fn describe(&self) -> String {
        describe_of(&self.guard, "pump", false)
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// Port open, Hello sent, waiting for Version.
    Handshaking,
    Connected,
}

/// The link thread's own state (everything not shared with the device handles).
struct Worker {
    path: String,
    config: BoardConfig,
    shared: Arc<Shared>,
    clock: Arc<dyn Clock>,
    port: Option<TTYPort>,
    decoder: Decoder,
    phase: Phase,
    last_rx: Instant,
    next_heartbeat: Instant,
    next_hello: Instant,
    hellos_unanswered: u32,
    next_open: Instant,
    backoff: Duration,
    ever_connected: bool,
    /// Unwrapped tactile sequence: (last raw u16, extended u64).
    tactile_seq: Option<(u16, u64)>,
    zero_reads: u32,
}

impl Worker {
    fn new(
        path: String,
        config: BoardConfig,
        shared: Arc<Shared>,
        clock: Arc<dyn Clock>,
        port: TTYPort,
    ) -> Self {
        let now = Instant::now();
        let backoff = config.reconnect_backoff.0;
        Worker {
            path,
            config,
            shared,
            clock,
            port: Some(port),
            decoder: Decoder::new(),
            phase: Phase::Handshaking,
            last_rx: now,
            next_heartbeat: now,
            next_hello: now,
            hellos_unanswered: 0,
            next_open: now,
            backoff,
            ever_connected: false,
            tactile_seq: None,
            zero_reads: 0,
        }
    }

    fn run(mut self) {
        let mut buf = [0u8; 512];
        loop {
            if self.shared.lock().stop {
                // Leave the pump in its safe state: the board would also get there on its own watchdog.
                if self.phase == Phase::Connected {
                    self.send_safe_command();
                }
                return;
            }
            let Some(port) = self.port.as_mut() else {
                let now = Instant::now();
                if now >= self.next_open {
                    self.try_open();
                } else {
                    std::thread::sleep((self.next_open - now).min(self.config.poll_interval));
                }
                continue;
            };
            match port.read(&mut buf) {
                Ok(0) => {
                    // A tty that polls readable but reads nothing, again and again, has hung up.
                    self.zero_reads += 1;
                    if self.zero_reads > 100 {
                        self.lose_port("port reads end-of-file".into());
                        continue;
                    }
                }
                Ok(n) => {
                    self.zero_reads = 0;
                    self.decoder.push(&buf[..n]);
                    self.drain_frames();
                }
                Err(e) if is_quiet(&e) => {}
                Err(e) => {
                    self.lose_port(format!("port error: {e}"));
                    continue;
                }
            }
            self.timers();
            self.flush_outbox();
        }
    }

    fn try_open(&mut self) {
        match open_port(&self.path, &self.config) {
            Ok(port) => {
                tracing::info!(path = %self.path, "tactile board port reopened");
                self.port = Some(port);
                self.decoder.reset();
                self.phase = Phase::Handshaking;
                self.next_hello = Instant::now();
                self.hellos_unanswered = 0;
            }
            Err(e) => {
                let mut inner = self.shared.lock();
                inner.down = Some(Down::Port(format!("cannot open {}: {e}", self.path)));
                drop(inner);
                self.next_open = Instant::now() + self.backoff;
                self.backoff = (self.backoff * 2).min(self.config.reconnect_backoff.1);
            }
        }
    }

    fn lose_port(&mut self, reason: String) {
        tracing::warn!(path = %self.path, %reason, "tactile board port lost");
        self.port = None;
        self.decoder.reset();
        let was_connected = self.phase == Phase::Connected;
        self.phase = Phase::Handshaking;
        self.next_open = Instant::now() + self.backoff;
        let mut inner = self.shared.lock();
        if was_connected {
            inner.stats.link_losses += 1;
        }
        inner.link = if self.ever_connected {
            LinkState::Reconnecting
        } else {
            LinkState::Connecting
        };
        inner.down = Some(Down::Port(reason));
        self.update_stats(&mut inner);
        drop(inner);
        self.shared.changed.notify_all();
    }

    fn update_stats(&self, inner: &mut Inner) {
        inner.stats.decoder = self.decoder.stats();
    }

    fn drain_frames(&mut self) {
        let mut frames = Vec::new();
        while let Some(r) = self.decoder.next_frame() {
            match r {
                Ok(f) => frames.push(f),
                Err(e) => log_decode_error(&self.path, &e),
            }
        }
        let now_wall = Instant::now();
        let t = self.clock.now();
        let mut replies: Vec<Message> = Vec::new();
        let shared = self.shared.clone();
        let mut inner = shared.lock();
        for Frame { seq, message } in frames {
            self.last_rx = now_wall;
            match message {
                Message::Version(v) => {
                    if v.protocol != PROTOCOL_VERSION {
                        inner.down = Some(Down::Incompatible(v.protocol));
                        continue;
                    }
                    if v.channels as usize != CHANNELS {
                        tracing::warn!(channels = v.channels, "board reports an unexpected channel count");
                    }
                    if self.phase != Phase::Connected {
                        self.phase = Phase::Connected;
                        if self.ever_connected {
                            inner.stats.reconnects += 1;
                        }
                        self.ever_connected = true;
                        inner.session += 1;
                        inner.link = LinkState::Connected;
                        inner.down = None;
                        self.hellos_unanswered = 0;
                        self.backoff = self.config.reconnect_backoff.0;
                        self.tactile_seq = None;
                        self.next_heartbeat = now_wall;
                        tracing::info!(path = %self.path, ?v, "tactile board connected");
                        // A known pump state first (the board may have rebooted mid-grasp), then data.
                        replies.push(Message::Pump(self.config.on_link_loss.command()));
                        replies.push(Message::SetRate {
                            hz: self.config.rate_hz,
                        });
                    }
                    inner.version = Some(v);
                }
                // Data before the handshake is complete (a board that was silent and resumes, or one
                // that ended the session) is not handed out: its link is not up.
                Message::Tactile(_) if self.phase != Phase::Connected => {
                    tracing::debug!(seq, "tactile data outside a session ignored");
                }
                Message::Tactile(d) => {
                    let ext = self.extend_seq(seq);
                    let frame = tactile_frame(t, ext, &d);
                    inner.stats.tactile_frames += 1;
                    if inner.queue.len() >= QUEUE_CAP {
                        inner.queue.pop_front();
                        inner.stats.queue_overflow += 1;
                    }
                    inner.queue.push_back(frame.clone());
                    inner.latest = Some((inner.session, frame));
                }
                Message::BoardHeartbeat(s) => {
                    inner.status = Some((inner.session, t, s));
                    inner.status_predates_pump_ack = false;
                }
                Message::Ack(Ack {
                    acked_seq,
                    acked_kind,
                    status,
                }) => {
                    if status != AckStatus::Ok {
                        tracing::warn!(acked_kind, acked_seq, ?status, "board refused a command");
                    }
                    if acked_kind == kind::PUMP {
                        inner.status_predates_pump_ack = true;
                    }
                    inner.record_outcome((acked_kind, acked_seq), CommandOutcome::Acked(status));
                }
                Message::Error(e) => {
                    tracing::warn!(path = %self.path, code = e.code, detail = e.detail, text = %e.text,
                        "tactile board reports an error");
                    inner.stats.board_errors += 1;
                    if e.code == protocol::error_code::WATCHDOG && self.phase == Phase::Connected {
                        // The board heartbeats on but streams nothing until a new Hello: a link in all
                        // but name, so it is reported as lost and the handshake starts again at once.
                        let reason = format!(
                            "no host frame reached it for {} ms, so it deflated and stopped streaming",
                            e.detail
                        );
                        tracing::warn!(path = %self.path, %reason, "tactile board ended the session");
                        self.phase = Phase::Handshaking;
                        self.next_hello = now_wall;
                        self.hellos_unanswered = 0;
                        inner.link = LinkState::Lost;
                        inner.down = Some(Down::SessionEnded(reason));
                        inner.stats.link_losses += 1;
                    }
                    inner.last_board_error = Some(e);
                }
                other => {
                    tracing::debug!(?other, "host-direction frame from the board ignored");
                }
            }
        }
        self.update_stats(&mut inner);
        drop(inner);
        self.shared.changed.notify_all();
        for m in replies {
            let is_safe = matches!(m, Message::Pump(_));
            self.send(m);
            if is_safe {
                self.shared.lock().stats.safe_commands_sent += 1;
            }
        }
    }

    fn extend_seq(&mut self, raw: u16) -> u64 {
        let ext = match self.tactile_seq {
            None => raw as u64,
            Some((last_raw, last_ext)) => {
                let delta = raw.wrapping_sub(last_raw);
                // Backwards (a repeat) keeps the count monotonic rather than jumping by ~65000.
                if delta < 0x8000 {
                    last_ext + delta as u64
                } else {
                    last_ext + 1
                }
            }
        };
        self.tactile_seq = Some((raw, ext));
        ext
    }

    fn timers(&mut self) {
        let now = Instant::now();
        match self.phase {
            Phase::Connected => {
                if now.duration_since(self.last_rx) > self.config.link_timeout {
                    tracing::warn!(path = %self.path, "tactile board silent: link lost");
                    self.phase = Phase::Handshaking;
                    self.next_hello = now + self.config.hello_period;
                    self.hellos_unanswered = 0;
                    {
                        let mut inner = self.shared.lock();
                        inner.link = LinkState::Lost;
                        inner.down = Some(Down::Silent);
                        inner.stats.link_losses += 1;
                    }
                    self.shared.changed.notify_all();
                    // Best effort: a board that has stopped talking may still be listening.
                    self.send_safe_command();
                    return;
                }
                if now >= self.next_heartbeat {
                    self.send(Message::HostHeartbeat);
                    self.next_heartbeat = now + self.config.heartbeat_period;
                }
            }
            Phase::Handshaking => {
                if now >= self.next_hello {
                    if self.hellos_unanswered >= self.config.hellos_before_reopen {
                        // The device node may have been replaced under us (unplug, replug): reopen it.
                        self.lose_port(format!("{} Hellos unanswered", self.hellos_unanswered));
                        return;
                    }
                    self.send(Message::Hello {
                        protocol: PROTOCOL_VERSION,
                        watchdog_ms: self.config.board_watchdog_ms,
                    });
                    self.hellos_unanswered += 1;
                    self.next_hello = now + self.config.hello_period;
                }
            }
        }
    }

    fn send_safe_command(&mut self) {
        self.send(Message::Pump(self.config.on_link_loss.command()));
        self.shared.lock().stats.safe_commands_sent += 1;
    }

    fn flush_outbox(&mut self) {
        let pending: Vec<(u16, Message)> = {
            let mut inner = self.shared.lock();
            if inner.outbox.is_empty() {
                return;
            }
            inner.outbox.drain(..).collect()
        };
        for (seq, m) in pending {
            let key = (m.kind(), seq);
            let sent = self.phase == Phase::Connected && self.write_frame(seq, &m);
            if !sent {
                self.shared.lock().record_outcome(key, CommandOutcome::NotSent);
                self.shared.changed.notify_all();
            }
        }
    }

    /// Send a worker-originated message with the next sequence number of its type.
    fn send(&mut self, m: Message) {
        let seq = self.shared.lock().next_seq(m.kind());
        self.write_frame(seq, &m);
    }

    fn write_frame(&mut self, seq: u16, m: &Message) -> bool {
        let Some(port) = self.port.as_mut() else {
            return false;
        };
        let bytes = protocol::encode(seq, m);
        match port.write_all(&bytes) {
            Ok(()) => true,
            Err(e) if is_quiet(&e) => {
                // Nobody is draining the line (a stalled board): the frame is lost, the link timers decide.
                self.shared.lock().stats.write_timeouts += 1;
                false
            }
            Err(e) => {
                self.lose_port(format!("write failed: {e}"));
                false
            }
        }
    }
}

fn is_quiet(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted
    )
}

fn log_decode_error(path: &str, e: &DecodeError) {
    tracing::debug!(path, error = %e, "tactile stream error (skipped)");
}

fn tactile_frame(time: f64, seq: u64, d: &TactileData) -> TactileFrame {
    TactileFrame {
        time,
        seq,
        filtered: d.filtered.iter().map(|&v| v as f64).collect(),
        baseline: Some(d.baseline.iter().map(|&v| v as f64).collect()),
    }
}
