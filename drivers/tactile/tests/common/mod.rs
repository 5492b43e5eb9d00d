//! A board emulator for the tests: speaks the protocol with the crate's own encoder on the far end of a
//! real pseudo-terminal, and can misbehave on demand (garbage, split frames, bad CRCs, silence, refusals).
#![allow(dead_code)]

use serialport::{SerialPort, TTYPort};
use softgrasp_tactile::protocol::{
    encode, error_code, Ack, AckStatus, BoardStatus, Decoder, ErrorReport, Message, PumpAction, PumpCommand,
    PumpStatus, TactileData, Version, CHANNELS, NO_PRESSURE,
};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The synthetic reading the emulator sends in tactile frame `n`: a known function of n, so the host's
/// values can be checked exactly.
pub fn reading(n: u64) -> TactileData {
    let mut filtered = [0u16; CHANNELS];
    let mut baseline = [0u16; CHANNELS];
    for i in 0..CHANNELS {
        baseline[i] = 700 + 4 * i as u16;
        filtered[i] = baseline[i] - ((n as u16).wrapping_add(i as u16) % 50);
    }
    TactileData {
        board_ms: (n * 10) as u32,
        touched: (n % 4096) as u16,
        filtered,
        baseline,
    }
}

#[derive(Debug, Clone)]
pub struct Behaviour {
    /// Answer nothing and send nothing (but keep reading, like a hung firmware whose UART still drains).
    pub silent: bool,
    /// Random-ish garbage bytes written before every Nth frame.
    pub garbage_every: Option<u64>,
    /// Write every frame in pieces with short pauses between them.
    pub split_frames: bool,
    /// Flip a CRC bit of every Nth tactile frame.
    pub corrupt_every: Option<u64>,
    /// Ack pump commands with this status.
    pub pump_ack: AckStatus,
    /// Do not ack pump commands at all.
    pub ignore_pump: bool,
    /// Protocol version reported in Version.
    pub protocol: u8,
    /// Once: end the session as the firmware does when its host watchdog expires (error report 3, stop
    /// streaming, keep heartbeating) until the next Hello. Cleared when done.
    pub end_session: bool,
    /// Pause this long between a pump command's ack and the heartbeat with the new state (a host read
    /// or a busy UART can separate them); zero by default.
    pub status_lag: Duration,
}

impl Default for Behaviour {
    fn default() -> Self {
        Behaviour {
            silent: false,
            garbage_every: None,
            split_frames: false,
            corrupt_every: None,
            pump_ack: AckStatus::Ok,
            ignore_pump: false,
            protocol: 1,
            end_session: false,
            status_lag: Duration::ZERO,
        }
    }
}

#[derive(Debug, Default)]
pub struct Record {
    /// Host frames received, in order, with their arrival time.
    pub received: Vec<(Instant, Message)>,
    /// Tactile frames written (including ones corrupted on purpose).
    pub tactile_sent: u64,
    pub tactile_corrupted: u64,
    pub hellos: u64,
    pub rate_hz: u8,
    pub pump: Option<PumpStatus>,
    pub sessions_ended: u64,
}

impl Record {
    /// Pump commands received after the `n`-th Hello (1-based).
    pub fn pumps_after_hello(&self, n: usize) -> Vec<PumpCommand> {
        let mut hellos = 0;
        let mut out = Vec::new();
        for (_, m) in &self.received {
            match m {
                Message::Hello { .. } => hellos += 1,
                Message::Pump(c) if hellos >= n => out.push(*c),
                _ => {}
            }
        }
        out
    }
}

struct Control {
    behaviour: Behaviour,
    record: Record,
    stop: bool,
}

/// Where the emulator's end of the line comes from.
enum Line {
    /// A pty pair made by the emulator; the host opens the slave path.
    Pair { master: TTYPort, _slave: TTYPort },
    /// A path (socat's other end), reopened whenever it fails.
    Path(PathBuf),
}

pub struct Emulator {
    control: Arc<Mutex<Control>>,
    thread: Option<JoinHandle<()>>,
    pub host_path: String,
}

impl Emulator {
    /// A new pty pair; the host side is `host_path`.
    pub fn pair(behaviour: Behaviour) -> Emulator {
        let (master, slave) = TTYPort::pair().expect("pty pair");
        let host_path = slave.name().expect("slave name");
        Self::start(
            Line::Pair {
                master,
                _slave: slave,
            },
            host_path,
            behaviour,
        )
    }

    /// The emulator on `board_path` (reopened when it goes and comes back); the host opens `host_path`.
    pub fn on_path(board_path: &Path, host_path: &Path, behaviour: Behaviour) -> Emulator {
        Self::start(
            Line::Path(board_path.to_path_buf()),
            host_path.to_string_lossy().into_owned(),
            behaviour,
        )
    }

    fn start(line: Line, host_path: String, behaviour: Behaviour) -> Emulator {
        let control = Arc::new(Mutex::new(Control {
            behaviour,
            record: Record::default(),
            stop: false,
        }));
        let c = control.clone();
        let thread = std::thread::spawn(move || run(line, c));
        Emulator {
            control,
            thread: Some(thread),
            host_path,
        }
    }

    pub fn set(&self, f: impl FnOnce(&mut Behaviour)) {
        f(&mut self.control.lock().unwrap().behaviour);
    }

    pub fn record<T>(&self, f: impl FnOnce(&Record) -> T) -> T {
        f(&self.control.lock().unwrap().record)
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        self.control.lock().unwrap().stop = true;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

struct Board {
    decoder: Decoder,
    session: bool,
    rate_hz: u8,
    next_sample: Instant,
    next_heartbeat: Instant,
    started: Instant,
    seq: [u16; 256],
    tactile_n: u64,
    frames_written: u64,
    pump: PumpStatus,
    inflation: u8,
}

impl Board {
    fn new() -> Board {
        let now = Instant::now();
        Board {
            decoder: Decoder::new(),
            session: false,
            rate_hz: 0,
            next_sample: now,
            next_heartbeat: now,
            started: now,
            seq: [0; 256],
            tactile_n: 0,
            frames_written: 0,
            pump: PumpStatus::Idle,
            inflation: 0,
        }
    }

    fn frame(&mut self, m: &Message) -> Vec<u8> {
        let k = m.kind() as usize;
        let seq = self.seq[k];
        self.seq[k] = seq.wrapping_add(1);
        encode(seq, m)
    }
}

fn open_path(p: &Path) -> Option<TTYPort> {
    serialport::new(p.to_string_lossy(), 115_200)
        .timeout(Duration::from_millis(2))
        .open_native()
        .ok()
}

fn run(mut line: Line, control: Arc<Mutex<Control>>) {
    let mut port: Option<TTYPort> = None;
    let mut board = Board::new();
    let mut buf = [0u8; 256];
    loop {
        if control.lock().unwrap().stop {
            return;
        }
        // Get a port to talk on.
        let p: &mut TTYPort = match &mut line {
            Line::Pair { master, .. } => {
                let _ = master.set_timeout(Duration::from_millis(2));
                master
            }
            Line::Path(path) => {
                if port.is_none() {
                    port = open_path(path);
                    // A replugged board starts from reset.
                    board = Board::new();
                    if port.is_none() {
                        std::thread::sleep(Duration::from_millis(10));
                        continue;
                    }
                }
                port.as_mut().unwrap()
            }
        };
        let mut lost = false;
        match p.read(&mut buf) {
            Ok(n) => board.decoder.push(&buf[..n]),
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
            Err(_) => lost = true,
        }
        let mut out: Vec<Vec<u8>> = Vec::new();
        // The index in `out` of a pump ack that `status_lag` follows.
        let mut lag_after = None;
        let behaviour = control.lock().unwrap().behaviour.clone();
        while let Some(r) = board.decoder.next_frame() {
            let Ok(f) = r else { continue };
            let now = Instant::now();
            {
                let mut c = control.lock().unwrap();
                c.record.received.push((now, f.message.clone()));
                if matches!(f.message, Message::Hello { .. }) {
                    c.record.hellos += 1;
                }
            }
            if behaviour.silent {
                continue;
            }
            match f.message {
                Message::Hello { watchdog_ms, .. } => {
                    board.session = true;
                    let v = Message::Version(Version {
                        protocol: behaviour.protocol,
                        firmware: (9, 8, 7),
                        channels: CHANNELS as u8,
                        max_rate_hz: 100,
                        watchdog_ms,
                    });
                    out.push(board.frame(&v));
                }
                Message::SetRate { hz } => {
                    board.rate_hz = hz;
                    board.next_sample = now;
                    control.lock().unwrap().record.rate_hz = hz;
                    let a = ack(f.seq, 0x03, AckStatus::Ok);
                    out.push(board.frame(&a));
                }
                Message::Pump(c) => {
                    if behaviour.ignore_pump {
                        continue;
                    }
                    let status = behaviour.pump_ack;
                    out.push(board.frame(&ack(f.seq, 0x04, status)));
                    lag_after = Some(out.len() - 1);
                    if status == AckStatus::Ok {
                        board.pump = match c.action {
                            PumpAction::Inflate => PumpStatus::Inflating,
                            PumpAction::Deflate => PumpStatus::Deflating,
                            PumpAction::Hold => PumpStatus::Holding,
                        };
                        board.inflation = if c.action == PumpAction::Inflate { 200 } else { 0 };
                        control.lock().unwrap().record.pump = Some(board.pump);
                        let hb = heartbeat(&board);
                        out.push(board.frame(&hb));
                    }
                }
                _ => {}
            }
        }
        if behaviour.end_session {
            board.session = false;
            board.rate_hz = 0;
            board.pump = PumpStatus::Deflating;
            board.inflation = 0;
            let e = Message::Error(ErrorReport {
                code: error_code::WATCHDOG,
                detail: 512,
                text: "host heartbeat lost: deflated".into(),
            });
            out.push(board.frame(&e));
            let mut c = control.lock().unwrap();
            c.behaviour.end_session = false;
            c.record.sessions_ended += 1;
        }
        if !behaviour.silent {
            let now = Instant::now();
            if now >= board.next_heartbeat {
                let hb = heartbeat(&board);
                out.push(board.frame(&hb));
                board.next_heartbeat = now + Duration::from_millis(50);
            }
            if board.session && board.rate_hz > 0 && now >= board.next_sample {
                let period = Duration::from_secs_f64(1.0 / board.rate_hz as f64);
                board.next_sample += period;
                if now > board.next_sample + period * 2 {
                    board.next_sample = now + period;
                }
                let d = reading(board.tactile_n);
                board.tactile_n += 1;
                let mut bytes = board.frame(&Message::Tactile(d));
                let mut c = control.lock().unwrap();
                c.record.tactile_sent += 1;
                if let Some(k) = behaviour.corrupt_every {
                    if c.record.tactile_sent.is_multiple_of(k) {
                        let last = bytes.len() - 1;
                        bytes[last] ^= 0x40;
                        c.record.tactile_corrupted += 1;
                    }
                }
                out.push(bytes);
            }
        }
        for (index, bytes) in out.into_iter().enumerate() {
            if index > 0 && lag_after == Some(index - 1) && !behaviour.status_lag.is_zero() {
                std::thread::sleep(behaviour.status_lag);
            }
            board.frames_written += 1;
            if let Some(k) = behaviour.garbage_every {
                if board.frames_written.is_multiple_of(k) {
                    // Includes lone sync bytes and a false header with an impossible length.
                    let g = [0x00, 0xA5, 0x13, 0x5A, 0xA5, 0x5A, 0xF0, 0x90, 0xFF, 0xA5];
                    lost |= p.write_all(&g).is_err();
                }
            }
            if behaviour.split_frames {
                let cut = [1usize, 5, bytes.len() / 2 + 3];
                let mut start = 0;
                for c in cut {
                    let c = c.min(bytes.len());
                    if c > start {
                        lost |= p.write_all(&bytes[start..c]).is_err();
                        std::thread::sleep(Duration::from_micros(700));
                        start = c;
                    }
                }
                lost |= p.write_all(&bytes[start..]).is_err();
            } else {
                lost |= p.write_all(&bytes).is_err();
            }
        }
        if lost {
            if let Line::Path(_) = line {
                port = None;
            }
        }
    }
}

fn ack(seq: u16, kind: u8, status: AckStatus) -> Message {
    Message::Ack(Ack {
        acked_seq: seq,
        acked_kind: kind,
        status,
    })
}

fn heartbeat(board: &Board) -> Message {
    Message::BoardHeartbeat(BoardStatus {
        uptime_ms: board.started.elapsed().as_millis() as u32,
        pump: board.pump,
        inflation: board.inflation,
        pressure_pa: NO_PRESSURE,
    })
}

/// Poll `f` every 2 ms until it returns Some or `timeout` passes.
pub fn wait_for<T>(timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let end = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if Instant::now() >= end {
            return None;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}
