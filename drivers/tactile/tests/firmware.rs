//! Both ends agree: the firmware's C++ protocol and board logic (drivers/firmware), built with g++ for
//! this machine, against the Rust codec and host link. Fixtures in tests/fixtures/ are captures of the
//! C++ encoder's output (and of the Rust host's), checked against both on every run.

mod common;

use common::wait_for;
use softgrasp_hal::clock::WallClock;
use softgrasp_hal::devices::{Gripper, GripperCommand, PumpState};
use softgrasp_tactile::protocol::{
    self, encode, error_code, Ack, AckStatus, BoardStatus, Decoder, Message, PumpAction, PumpCommand,
    PumpStatus, TactileData, Version, CHANNELS, NO_PRESSURE,
};
use softgrasp_tactile::{BoardConfig, TactileBoard};
use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

fn firmware_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../firmware")
}

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

/// Compile host_test.cpp once per test run.
fn host_test() -> &'static Path {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("softgrasp_host_test");
        let status = Command::new("g++")
            .args(["-std=c++11", "-Wall", "-Wextra", "-Werror", "-O2", "-o"])
            .arg(&out)
            .arg(firmware_dir().join("host_test.cpp"))
            .status()
            .expect("g++ is installed");
        assert!(status.success(), "host_test.cpp compiles");
        out
    })
}

fn run_host_test(mode: &str, stdin: &[u8]) -> Vec<u8> {
    let mut child = Command::new(host_test())
        .arg(mode)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(stdin).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
    out.stdout
}

fn canonical_tactile(k: u16, board_ms: u32, touched: u16) -> TactileData {
    let mut filtered = [0u16; CHANNELS];
    let mut baseline = [0u16; CHANNELS];
    for i in 0..CHANNELS as u16 {
        filtered[i as usize] = 700 - 10 * i - k;
        baseline[i as usize] = 720 - 4 * i;
    }
    TactileData {
        board_ms,
        touched,
        filtered,
        baseline,
    }
}

/// The frames host_test's `encode-board` writes, as Rust values.
fn canonical_board_frames() -> Vec<(u16, Message)> {
    let mut v = vec![
        (
            0,
            Message::Version(Version {
                protocol: 1,
                firmware: (1, 0, 0),
                channels: 12,
                max_rate_hz: 100,
                watchdog_ms: 500,
            }),
        ),
        (
            0,
            Message::BoardHeartbeat(BoardStatus {
                uptime_ms: 123456,
                pump: PumpStatus::Inflating,
                inflation: 128,
                pressure_pa: NO_PRESSURE,
            }),
        ),
    ];
    for k in 0..3u16 {
        v.push((
            k,
            Message::Tactile(canonical_tactile(k, 1000 + 10 * k as u32, 0x0005 << k)),
        ));
    }
    v.push((
        0,
        Message::Ack(Ack {
            acked_seq: 7,
            acked_kind: protocol::kind::PUMP,
            status: AckStatus::Ok,
        }),
    ));
    v.push((
        0,
        Message::Error(protocol::ErrorReport {
            code: error_code::WATCHDOG,
            detail: 512,
            text: "host heartbeat lost: deflated".into(),
        }),
    ));
    v.push((65535, Message::Tactile(canonical_tactile(3, 0xFFFF_FFF0, 0x0FFF))));
    v
}

fn canonical_host_frames() -> Vec<(u16, Message)> {
    let pump = |action, duration_ms, pressure_pa| {
        Message::Pump(PumpCommand {
            action,
            duration_ms,
            pressure_pa,
        })
    };
    vec![
        (
            0,
            Message::Hello {
                protocol: 1,
                watchdog_ms: 500,
            },
        ),
        (0, Message::HostHeartbeat),
        (1, Message::HostHeartbeat),
        (0, Message::SetRate { hz: 100 }),
        (7, pump(PumpAction::Inflate, 1200, 30000)),
        (8, pump(PumpAction::Deflate, 0, 0)),
        (9, pump(PumpAction::Hold, 0, 0)),
    ]
}

fn encode_all(frames: &[(u16, Message)]) -> Vec<u8> {
    frames.iter().flat_map(|(s, m)| encode(*s, m)).collect()
}

fn decode_all(bytes: &[u8]) -> Vec<(u16, Message)> {
    let mut d = Decoder::new();
    d.push(bytes);
    let mut out = Vec::new();
    while let Some(r) = d.next_frame() {
        let f = r.expect("clean stream");
        out.push((f.seq, f.message));
    }
    out
}

/// When `SOFTGRASP_UPDATE_FIXTURES` is set, rewrite the fixture from the C++ output (a new capture);
/// otherwise compare.
fn check_fixture(name: &str, captured: &[u8]) {
    let path = fixture(name);
    if std::env::var_os("SOFTGRASP_UPDATE_FIXTURES").is_some() {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, captured).unwrap();
    }
    let stored = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(
        stored, captured,
        "{name}: firmware output differs from the stored capture"
    );
}

#[test]
fn board_frames_agree_byte_for_byte() {
    let from_cpp = run_host_test("encode-board", b"");
    check_fixture("board_frames.bin", &from_cpp);
    let expected = canonical_board_frames();
    assert_eq!(encode_all(&expected), from_cpp, "Rust and C++ encoders");
    assert_eq!(decode_all(&from_cpp), expected, "Rust decoder on the C++ capture");
}

#[test]
fn host_frames_agree_byte_for_byte() {
    let from_cpp = run_host_test("encode-host", b"");
    check_fixture("host_frames.bin", &from_cpp);
    let expected = canonical_host_frames();
    assert_eq!(encode_all(&expected), from_cpp, "Rust and C++ encoders");
    assert_eq!(decode_all(&from_cpp), expected);
}

/// The decoder lines host_test prints, computed with the Rust decoder.
fn rust_decode_report(bytes: &[u8]) -> String {
    let mut d = Decoder::new();
    d.push(bytes);
    let mut out = String::new();
    let mut frames = 0;
    while let Some(r) = d.next_frame() {
        // host_test's decoder knows framing only, so compare at the raw-frame level: re-encode the payload.
        if let Ok(f) = r {
            frames += 1;
            let hex: String = f.message.payload().iter().map(|b| format!("{b:02x}")).collect();
            out += &format!(
                "frame kind=0x{:02X} seq={} payload={hex}\n",
                f.message.kind(),
                f.seq
            );
        }
    }
    let s = d.stats();
    assert_eq!(s.frames, frames);
    out += &format!(
        "stats frames={} corrupt={} garbage={}\n",
        s.frames, s.corrupt, s.garbage_bytes
    );
    out
}

#[test]
fn decoders_agree_on_a_damaged_stream() {
    let mut stream = vec![0x00, 0xA5, 0xA5, 0x13];
    for (i, (seq, m)) in canonical_board_frames()
        .into_iter()
        .chain(canonical_host_frames())
        .enumerate()
    {
        let mut f = encode(seq, &m);
        match i % 4 {
            1 => {
                let n = f.len();
                f[n - 1] ^= 0x01; // bad CRC
            }
            2 => f.truncate(f.len() / 2),                             // cut frame
            3 => stream.extend_from_slice(&[0xA5, 0x5A, 0xFF, 0x10]), // impossible length
            _ => {}
        }
        stream.extend(f);
        stream.extend_from_slice(&[0x5A, 0x00]);
    }
    stream.extend(encode(3, &Message::HostHeartbeat));
    stream.extend_from_slice(&[0xA5, 0x5A, 0x04]); // partial header at the end
    let cpp = String::from_utf8(run_host_test("decode", &stream)).unwrap();
    let rust = rust_decode_report(&stream);
    assert_eq!(cpp, rust);
    assert!(rust.contains("corrupt=") && !rust.contains("corrupt=0"), "{rust}");
    assert!(rust.lines().count() > 6, "{rust}");
}

/// The firmware's board logic running on a pseudo-terminal.
struct FirmwareBoard {
    child: Child,
    path: String,
}

impl FirmwareBoard {
    fn start(seconds: f64) -> FirmwareBoard {
        let mut child = Command::new(host_test())
            .arg("board")
            .arg(seconds.to_string())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        FirmwareBoard {
            child,
            path: line.trim().to_string(),
        }
    }
}

impl Drop for FirmwareBoard {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[test]
fn host_link_runs_against_the_firmware_logic() {
    let board = FirmwareBoard::start(20.0);
    // A generous link timeout: this test is about what the link carries, and a loaded machine may starve
    // the host's reader for longer than the 150 ms default.
    let config = BoardConfig {
        handshake_timeout: Duration::from_secs(2),
        link_timeout: Duration::from_secs(1),
        ..BoardConfig::default()
    };
    let (mut tactile, mut gripper) =
        TactileBoard::open(&board.path, config, Arc::new(WallClock::new())).unwrap();
    assert!(tactile.snapshot().version.unwrap().firmware == (1, 0, 0));
    let first = tactile.next_frame(Duration::from_secs(1)).unwrap();
    let mut last = first.clone();
    for _ in 0..50 {
        let f = tactile.next_frame(Duration::from_secs(1)).unwrap();
        assert_eq!(f.seq, last.seq + 1, "no tactile frame lost");
        // The synthetic MPR121: baselines 720-4i, one electrode pressed by 60 counts, the others by 2.
        let base = f.baseline.clone().unwrap();
        for (i, (&b, &v)) in base.iter().zip(&f.filtered).enumerate() {
            assert_eq!(b, 720.0 - 4.0 * i as f64);
            let drop = b - v;
            assert!(drop == 2.0 || drop == 62.0, "channel {i}: {drop}");
        }
        last = f;
    }
    // 51 frames at 100 Hz: about half a second of host clock (stamped on arrival, so a loaded machine
    // may stretch it; the lower bound shows frames are not stamped faster than the board sends them).
    let span = last.time - first.time;
    assert!((0.3..2.0).contains(&span), "{span}");

    gripper.command(GripperCommand::Inflate).unwrap();
    let s = wait_for(Duration::from_secs(4), || {
        gripper.state().ok().filter(|s| s.pump == PumpState::Inflating)
    });
    assert!(s.is_some(), "firmware reports inflating");
    gripper.command(GripperCommand::Deflate).unwrap();
    let s = tactile.snapshot();
    assert_eq!(
        (s.stats.decoder.dropped, s.stats.decoder.corrupt),
        (0, 0),
        "{:?}",
        s.stats
    );
}

#[test]
fn firmware_deflates_on_its_own_when_the_host_goes_quiet() {
    let board = FirmwareBoard::start(10.0);
    let mut port = serialport::new(&board.path, 115_200)
        .timeout(Duration::from_millis(5))
        .open_native()
        .unwrap();
    let mut seq = 0u16;
    let mut send = |port: &mut serialport::TTYPort, m: Message| {
        port.write_all(&encode(seq, &m)).unwrap();
        seq += 1;
    };
    send(
        &mut port,
        Message::Hello {
            protocol: 1,
            watchdog_ms: 300,
        },
    );
    // Taken before the last host frame is written, so the watchdog cannot look early because this thread
    // was preempted between the write and the clock read.
    let last_host_frame = Instant::now();
    send(
        &mut port,
        Message::Pump(PumpCommand {
            action: PumpAction::Inflate,
            duration_ms: 0,
            pressure_pa: 0,
        }),
    );
    // From now on the host says nothing. Watch the board's heartbeats and error reports.
    let mut d = Decoder::new();
    let mut buf = [0u8; 256];
    let mut saw_version = None;
    let mut saw_inflating = false;
    let mut watchdog_at = None;
    let mut deflating_at = None;
    let end = Instant::now() + Duration::from_secs(4);
    while Instant::now() < end && deflating_at.is_none() {
        if let Ok(n) = port.read(&mut buf) {
            d.push(&buf[..n]);
        }
        while let Some(Ok(f)) = d.next_frame() {
            match f.message {
                Message::Version(v) => saw_version = Some(v),
                Message::BoardHeartbeat(s) if s.pump == PumpStatus::Inflating => saw_inflating = true,
                Message::BoardHeartbeat(s)
                    if saw_inflating && matches!(s.pump, PumpStatus::Deflating | PumpStatus::Idle) =>
                {
                    deflating_at = Some(last_host_frame.elapsed())
                }
                Message::Error(e) if e.code == error_code::WATCHDOG => {
                    watchdog_at = Some((last_host_frame.elapsed(), e))
                }
                _ => {}
            }
        }
    }
    assert_eq!(
        saw_version.map(|v| v.watchdog_ms),
        Some(300),
        "the board took the host's watchdog"
    );
    assert!(saw_inflating, "pump started");
    let (at, report) = watchdog_at.expect("watchdog error report");
    assert!(report.text.contains("deflated"), "{report:?}");
    assert!(
        at >= Duration::from_millis(290) && at < Duration::from_secs(2),
        "watchdog fired after {at:?}"
    );
    let deflating = deflating_at.expect("pump deflating after the watchdog");
    assert!(deflating >= at, "{deflating:?} {at:?}");
}

/// The sketch itself, not only its logic, builds for the real chip: drivers/firmware/build-avr.sh runs
/// arduino-builder on Debian's Arduino AVR core and avr-gcc for an Uno (ATmega328P). Needs the apt
/// packages arduino-core-avr, arduino-builder and universal-ctags; without them this test fails and says so.
#[test]
fn sketch_builds_for_the_atmega328p() {
    let build = Path::new(env!("CARGO_TARGET_TMPDIR")).join("softgrasp_firmware_avr");
    let out = Command::new("sh")
        .arg(firmware_dir().join("build-avr.sh"))
        .arg(&build)
        .output()
        .expect("sh runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "build-avr.sh failed (apt-get install arduino-core-avr arduino-builder universal-ctags):\n{stdout}\n{stderr}"
    );
    // The builder's own size report against the ATmega328P's limits (it fails the build past them).
    let flash: u64 = stdout
        .lines()
        .find_map(|l| l.strip_prefix("Sketch uses "))
        .and_then(|l| l.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no size report in:\n{stdout}"));
    assert!(flash > 2000 && flash <= 32256, "flash {flash} bytes");
    // No warning from our own sources (the core's and Wire's own warnings are not ours to fix).
    let ours: Vec<&str> = stderr
        .lines()
        // The builder compiles copies of the sketch's headers from BUILD_DIR/sketch/.
        .filter(|l| (l.contains("drivers/firmware/") || l.contains("/sketch/")) && l.contains("warning"))
        .collect();
    assert!(ours.is_empty(), "warnings in the firmware:\n{}", ours.join("\n"));
    // A well-formed Intel HEX image of the program, ending with its end-of-file record.
    let hex = std::fs::read_to_string(build.join("softgrasp_tactile.ino.hex")).unwrap();
    assert!(hex.lines().all(|l| l.starts_with(':')), "not Intel HEX");
    assert_eq!(hex.lines().last(), Some(":00000001FF"));
    let data_bytes: u64 = hex
        .lines()
        .filter(|l| l.get(7..9) == Some("00"))
        .map(|l| u64::from_str_radix(&l[1..3], 16).unwrap())
        .sum();
    assert_eq!(data_bytes, flash, "hex image size matches the size report");
}
