//! The host link against the board emulator on real pseudo-terminals.

mod common;

use common::{reading, wait_for, Behaviour, Emulator};
use softgrasp_hal::clock::{Clock, WallClock};
use softgrasp_hal::devices::{
    DeviceError, Gripper, GripperCommand, LinkState, PumpState, Tactile, TactileFrame,
};
use softgrasp_tactile::protocol::{AckStatus, PumpAction};
use softgrasp_tactile::{BoardConfig, LinkLossAction, SerialTactile, TactileBoard, TactileError};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

fn clock() -> Arc<dyn Clock> {
    Arc::new(WallClock::new())
}

/// A generous link timeout: a loaded machine may starve the host's reader for longer than the 150 ms
/// default, and these tests are about what the link carries, not how fast it notices silence.
fn test_config() -> BoardConfig {
    BoardConfig {
        handshake_timeout: Duration::from_secs(2),
        link_timeout: Duration::from_secs(1),
        ..BoardConfig::default()
    }
}

/// The default 150 ms link timeout, for the tests that measure how soon silence or an unplug is noticed.
const MEASURED_LINK_TIMEOUT: Duration = Duration::from_millis(150);

fn measured_config() -> BoardConfig {
    BoardConfig {
        link_timeout: MEASURED_LINK_TIMEOUT,
        ..test_config()
    }
}

/// Frame `f` carries exactly the emulator's reading number `f.seq`.
fn assert_is_reading(f: &TactileFrame) {
    let want = reading(f.seq);
    let filtered: Vec<f64> = want.filtered.iter().map(|&v| v as f64).collect();
    let baseline: Vec<f64> = want.baseline.iter().map(|&v| v as f64).collect();
    assert_eq!(f.filtered, filtered, "frame {}", f.seq);
    assert_eq!(f.baseline.as_ref(), Some(&baseline), "frame {}", f.seq);
}

fn collect(t: &mut SerialTactile, n: usize) -> Vec<TactileFrame> {
    (0..n)
        .map(|_| t.next_frame(Duration::from_secs(1)).expect("frame"))
        .collect()
}

#[test]
fn streams_every_frame_with_exact_values() {
    let emu = Emulator::pair(Behaviour::default());
    let (mut tactile, mut gripper) = TactileBoard::open(&emu.host_path, test_config(), clock()).unwrap();
    assert!(
        tactile.describe().contains("firmware 9.8.7"),
        "{}",
        tactile.describe()
    );
    let frames = collect(&mut tactile, 60);
    for (i, f) in frames.iter().enumerate() {
        assert_eq!(f.seq, frames[0].seq + i as u64, "no gaps");
        assert_is_reading(f);
    }
    assert!(frames.windows(2).all(|w| w[1].time >= w[0].time));
    let latest = tactile.read().unwrap();
    assert!(latest.seq >= frames[59].seq);
    let snap = tactile.snapshot();
    assert_eq!(snap.link, LinkState::Connected);
    assert_eq!(snap.stats.decoder.dropped, 0);
    assert_eq!(snap.stats.decoder.corrupt, 0);
    assert_eq!(emu.record(|r| r.rate_hz), 100);
    // The handshake put the pump in the configured safe state first.
    assert_eq!(gripper.state().unwrap().pump, PumpState::Deflating);
    assert_eq!(
        emu.record(|r| r.pumps_after_hello(1))[0].action,
        PumpAction::Deflate
    );
}

#[test]
fn garbage_between_frames_loses_nothing() {
    let emu = Emulator::pair(Behaviour {
        garbage_every: Some(2),
        ..Behaviour::default()
    });
    let (mut tactile, _g) = TactileBoard::open(&emu.host_path, test_config(), clock()).unwrap();
    let frames = collect(&mut tactile, 60);
    for (i, f) in frames.iter().enumerate() {
        assert_eq!(f.seq, frames[0].seq + i as u64);
        assert_is_reading(f);
    }
    let s = tactile.snapshot().stats.decoder;
    assert!(s.garbage_bytes > 100, "{s:?}");
    // The false header `A5 5A F0` is counted corrupt; no real frame is lost.
    assert!(s.corrupt > 0, "{s:?}");
    assert_eq!(s.dropped, 0, "{s:?}");
}

#[test]
fn frames_split_across_reads_are_reassembled() {
    let emu = Emulator::pair(Behaviour {
        split_frames: true,
        ..Behaviour::default()
    });
    let (mut tactile, _g) = TactileBoard::open(&emu.host_path, test_config(), clock()).unwrap();
    let frames = collect(&mut tactile, 40);
    for (i, f) in frames.iter().enumerate() {
        assert_eq!(f.seq, frames[0].seq + i as u64);
        assert_is_reading(f);
    }
    let s = tactile.snapshot().stats.decoder;
    assert_eq!((s.corrupt, s.dropped, s.garbage_bytes), (0, 0, 0), "{s:?}");
}

#[test]
fn wrong_checksums_are_counted_and_skipped() {
    let emu = Emulator::pair(Behaviour {
        corrupt_every: Some(5),
        ..Behaviour::default()
    });
    let (mut tactile, _g) = TactileBoard::open(&emu.host_path, test_config(), clock()).unwrap();
    let frames = collect(&mut tactile, 80);
    // Every frame that arrives is intact; the corrupted ones show up as sequence gaps.
    for f in &frames {
        assert_is_reading(f);
        assert_ne!(
            (f.seq + 1) % 5,
            0,
            "frame {} was corrupted and must not be delivered",
            f.seq
        );
    }
    let s = tactile.snapshot().stats.decoder;
    // The counters are in the device's description, which the TUI header shows.
    let d = tactile.describe();
    assert!(d.contains(" dropped, ") && !d.contains(" 0 corrupt)"), "{d}");
    let corrupted = emu.record(|r| r.tactile_corrupted);
    assert!(s.corrupt >= 15, "{s:?}");
    assert!(s.corrupt <= corrupted, "{s:?} vs {corrupted}");
    // Tactile gaps == tactile frames corrupted in between (one less at most, for one still in flight).
    let gaps = frames.last().unwrap().seq - frames[0].seq + 1 - frames.len() as u64;
    assert!(gaps >= 15 && s.dropped >= gaps, "gaps {gaps}, {s:?}");
}

#[test]
fn silent_board_is_noticed_after_the_link_timeout_and_comes_back() {
    let emu = Emulator::pair(Behaviour::default());
    let config = BoardConfig {
        on_link_loss: LinkLossAction::Hold,
        ..measured_config()
    };
    let (mut tactile, mut gripper) = TactileBoard::open(&emu.host_path, config, clock()).unwrap();
    tactile.read().unwrap();
    emu.set(|b| b.silent = true);
    let t0 = Instant::now();
    let err = wait_for(Duration::from_secs(3), || tactile.read().err()).expect("silence noticed");
    let noticed = t0.elapsed();
    // Not before the link timeout (less a little for the last frame already in flight at t0); the upper
    // bound only catches "never noticed" (a loaded machine may delay the reader by a lot).
    assert!(
        noticed >= MEASURED_LINK_TIMEOUT - Duration::from_millis(10)
            && noticed < MEASURED_LINK_TIMEOUT + Duration::from_secs(1),
        "noticed after {noticed:?}"
    );
    assert!(matches!(err, DeviceError::Timeout { .. }), "{err:?}");
    assert!(err.is_link_loss());
    assert_eq!(tactile.snapshot().link, LinkState::Lost);
    assert!(matches!(gripper.command(GripperCommand::Inflate), Err(e) if e.is_link_loss()));
    assert!(gripper.state().is_err());
    // The host told the (mute but maybe listening) board to hold as soon as it noticed.
    let hold_on_loss = wait_for(Duration::from_secs(4), || {
        emu.record(|r| {
            r.received
                .iter()
                .any(|(t, m)| {
                    *t >= t0 && matches!(m, softgrasp_tactile::protocol::Message::Pump(c) if c.action == PumpAction::Hold)
                })
                .then_some(())
        })
    });
    assert!(hold_on_loss.is_some(), "safe command on loss");

    emu.set(|b| b.silent = false);
    let f = wait_for(Duration::from_secs(2), || tactile.read().ok()).expect("reconnected");
    assert_is_reading(&f);
    let snap = tactile.snapshot();
    assert_eq!(snap.link, LinkState::Connected);
    assert_eq!(
        (snap.stats.link_losses, snap.stats.reconnects),
        (1, 1),
        "{:?}",
        snap.stats
    );
    // After the new handshake the first pump command is the configured safe one (the emulator records it
    // on its own thread, which a loaded machine may run a little after the host's first read).
    let after = wait_for(Duration::from_secs(3), || {
        let hellos = emu.record(|r| r.hellos) as usize;
        let after = emu.record(|r| r.pumps_after_hello(hellos));
        (hellos >= 2 && !after.is_empty()).then_some(after)
    })
    .unwrap_or_else(|| {
        panic!(
            "no pump command after the new handshake: {} hellos",
            emu.record(|r| r.hellos)
        )
    });
    assert_eq!(
        after.first().map(|c| c.action),
        Some(PumpAction::Hold),
        "{after:?}"
    );
    gripper.command(GripperCommand::Inflate).unwrap();
}

#[test]
fn board_ending_the_session_is_a_link_loss_and_the_host_handshakes_again() {
    let emu = Emulator::pair(Behaviour::default());
    let (mut tactile, _g) = TactileBoard::open(&emu.host_path, test_config(), clock()).unwrap();
    collect(&mut tactile, 10);
    // As the firmware does when its host watchdog expires: error 3, no more data, heartbeats go on.
    emu.set(|b| b.end_session = true);
    let t0 = Instant::now();
    // The new handshake follows within milliseconds, so the loss is seen in the counters (a read might
    // fall between the two and never see it).
    wait_for(Duration::from_secs(2), || {
        (tactile.snapshot().stats.link_losses == 1).then_some(())
    })
    .expect("session end noticed");
    // Heartbeats go on, so only the error frame can end the session (last_board_error is checked below).
    let noticed = t0.elapsed();
    assert!(noticed < Duration::from_secs(2), "noticed after {noticed:?}");
    // A new Hello at once, and the data comes back without reopening the port.
    let f = wait_for(Duration::from_secs(2), || {
        tactile.next_frame(Duration::from_millis(20)).ok()
    })
    .expect("data after the new handshake");
    assert_is_reading(&f);
    // The reconnect is counted once the handshake completes, which may land just after the frame read.
    let snap = wait_for(Duration::from_secs(2), || {
        let s = tactile.snapshot();
        (s.link == LinkState::Connected && s.stats.reconnects == 1).then_some(s)
    })
    .unwrap_or_else(|| panic!("not reconnected: {:?}", tactile.snapshot()));
    assert_eq!(
        (snap.stats.link_losses, snap.stats.reconnects),
        (1, 1),
        "{:?}",
        snap.stats
    );
    let (sessions_ended, hellos) = emu.record(|r| (r.sessions_ended, r.hellos));
    assert_eq!(sessions_ended, 1);
    assert!(hellos >= 2, "hellos {hellos}");
    assert_eq!(snap.last_board_error.map(|e| e.code), Some(3));
}

#[test]
fn pump_commands_are_acked_refused_or_time_out() {
    // The new state's heartbeat comes 30 ms after the ack, as it may on a loaded machine.
    let emu = Emulator::pair(Behaviour {
        status_lag: Duration::from_millis(30),
        ..Behaviour::default()
    });
    // Acks that must succeed get a generous timeout; the ignored-ack case below measures it.
    let config = BoardConfig {
        ack_timeout: Duration::from_secs(1),
        ..test_config()
    };
    let (_t, mut gripper) = TactileBoard::open(&emu.host_path, config, clock()).unwrap();
    gripper.command(GripperCommand::Inflate).unwrap();
    assert_eq!(
        emu.record(|r| r.pump),
        Some(softgrasp_tactile::protocol::PumpStatus::Inflating)
    );
    // The state read straight after the acknowledgement already shows the command (the host waits for
    // the board's next heartbeat rather than report the one from before it obeyed).
    let s = gripper.state().unwrap();
    assert_eq!(s.pump, PumpState::Inflating);
    assert!((s.inflation - 200.0 / 255.0).abs() < 1e-9);
    gripper.command(GripperCommand::Hold).unwrap();
    assert_eq!(gripper.state().unwrap().pump, PumpState::Holding);

    emu.set(|b| b.pump_ack = AckStatus::OutOfRange);
    let e = gripper.command(GripperCommand::Deflate).unwrap_err();
    assert!(matches!(e, DeviceError::Refused { .. }), "{e:?}");
    assert!(e.to_string().contains("OutOfRange"), "{e}");

    emu.set(|b| {
        b.pump_ack = AckStatus::Ok;
        b.ignore_pump = true;
    });
    let t0 = Instant::now();
    let e = gripper.command(GripperCommand::Deflate).unwrap_err();
    assert!(matches!(e, DeviceError::Timeout { after_ms: 1000, .. }), "{e:?}");
    let took = t0.elapsed();
    assert!(
        took >= Duration::from_secs(1) && took < Duration::from_secs(3),
        "{took:?}"
    );
    let sent = emu.record(|r| r.pumps_after_hello(1));
    let actions: Vec<PumpAction> = sent.iter().map(|c| c.action).collect();
    assert_eq!(
        actions,
        [
            PumpAction::Deflate,
            PumpAction::Inflate,
            PumpAction::Hold,
            PumpAction::Deflate,
            PumpAction::Deflate
        ]
    );
}

#[test]
fn open_reports_missing_port_silent_board_and_wrong_version() {
    let e = TactileBoard::open("/nonexistent/tty-board", test_config(), clock())
        .err()
        .unwrap();
    assert!(matches!(e, TactileError::Open { .. }), "{e}");
    assert!(e.to_string().contains("/nonexistent/tty-board"));

    let mute = Emulator::pair(Behaviour {
        silent: true,
        ..Behaviour::default()
    });
    let config = BoardConfig {
        handshake_timeout: Duration::from_millis(300),
        ..BoardConfig::default()
    };
    let e = TactileBoard::open(&mute.host_path, config, clock())
        .err()
        .unwrap();
    assert!(matches!(e, TactileError::Handshake { waited_ms: 300, .. }), "{e}");

    let future = Emulator::pair(Behaviour {
        protocol: 2,
        ..Behaviour::default()
    });
    let e = TactileBoard::open(&future.host_path, test_config(), clock())
        .err()
        .unwrap();
    assert!(
        matches!(
            e,
            TactileError::VersionMismatch {
                board: 2,
                host: 1,
                ..
            }
        ),
        "{e}"
    );
}

struct Socat {
    child: Child,
}

impl Socat {
    fn start(host: &std::path::Path, board: &std::path::Path) -> Socat {
        let child = Command::new("socat")
            .arg(format!("pty,link={},raw,echo=0", host.display()))
            .arg(format!("pty,link={},raw,echo=0", board.display()))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("socat is installed (apt-get install socat)");
        assert!(
            wait_for(Duration::from_secs(3), || (host.exists() && board.exists())
                .then_some(()))
            .is_some(),
            "socat made its links"
        );
        Socat { child }
    }

    /// SIGTERM to our own child, by its pid, so socat removes its links as a vanished device node would.
    fn unplug(mut self) {
        let status = Command::new("kill")
            .arg("-TERM")
            .arg(self.child.id().to_string())
            .status()
            .unwrap();
        assert!(status.success());
        self.child.wait().unwrap();
    }
}

impl Drop for Socat {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[test]
fn unplug_and_replug_reconnects_on_the_same_path_and_deflates() {
    let dir = tempfile::tempdir().unwrap();
    let host = dir.path().join("ttyHOST");
    let board = dir.path().join("ttyBOARD");
    let socat = Socat::start(&host, &board);
    let emu = Emulator::on_path(&board, &host, Behaviour::default());
    let (mut tactile, mut gripper) =
        TactileBoard::open(&emu.host_path, measured_config(), clock()).expect("open through socat");
    gripper.command(GripperCommand::Inflate).unwrap();
    let before = collect(&mut tactile, 20);
    for f in &before {
        assert_is_reading(f);
    }

    socat.unplug();
    let t0 = Instant::now();
    let err = wait_for(Duration::from_secs(3), || tactile.read().err()).expect("unplug noticed");
    assert!(
        t0.elapsed() < Duration::from_secs(2),
        "noticed after {:?}",
        t0.elapsed()
    );
    assert!(err.is_link_loss(), "{err:?}");
    assert!(gripper.command(GripperCommand::Inflate).is_err());

    std::thread::sleep(Duration::from_millis(300));
    let _socat = Socat::start(&host, &board);
    let f = wait_for(Duration::from_secs(4), || tactile.read().ok()).expect("reconnected after replug");
    assert_is_reading(&f);
    let snap = tactile.snapshot();
    assert_eq!(snap.link, LinkState::Connected);
    assert!(snap.stats.reconnects >= 1, "{:?}", snap.stats);
    // The replugged board came up from reset; the first thing it was told about the pump: deflate (the
    // emulator records it on its own thread, maybe a little after the host's first read).
    let after = wait_for(Duration::from_secs(3), || {
        let hellos = emu.record(|r| r.hellos) as usize;
        let after = emu.record(|r| r.pumps_after_hello(hellos));
        (!after.is_empty()).then_some(after)
    })
    .unwrap_or_default();
    assert_eq!(
        after.first().map(|c| c.action),
        Some(PumpAction::Deflate),
        "{after:?}"
    );
    assert_eq!(gripper.state().unwrap().pump, PumpState::Deflating);
}
