//! `softgrasp tactile monitor`: live readings of the tactile board over its serial port.

use anyhow::{Context, Result};
use softgrasp_engine::clock::{Clock, WallClock};
use softgrasp_engine::devices::{DeviceError, TactileFrame};
use softgrasp_tactile::{BoardConfig, LinkLossAction, LinkSnapshot, TactileBoard};
use std::io::{IsTerminal, Write};
use std::process::ExitCode;
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(clap::Subcommand, Debug)]
pub enum TactileCmd {
    /// Print live readings of the board: 12 channels (filtered, baseline, touch depth), seq, dropped and
    /// corrupt frame counts. Keeps going through link losses (the link reconnects on its own).
    Monitor {
        /// Serial port of the board, e.g. /dev/ttyACM0.
        #[arg(long)]
        port: String,
        /// One JSON object per frame (and per link change) on stdout.
        #[arg(long)]
        json: bool,
        /// Stop after this many seconds (default: until Ctrl-C).
        #[arg(long)]
        seconds: Option<f64>,
        /// Streaming rate asked of the board, 1..=100 Hz.
        #[arg(long, default_value_t = 100)]
        rate: u8,
        /// What the pump is told when the link is lost and again when it is back: `deflate` (let go) or
        /// `hold` (keep a grasp). The board itself still deflates when it hears no host for its watchdog.
        #[arg(long, value_enum, default_value = "deflate")]
        on_link_loss: OnLinkLoss,
    },
}

#[derive(clap::ValueEnum, Debug, Clone, Copy, Default)]
pub enum OnLinkLoss {
    #[default]
    Deflate,
    Hold,
}

impl OnLinkLoss {
    pub fn action(self) -> LinkLossAction {
        match self {
            OnLinkLoss::Deflate => LinkLossAction::Deflate,
            OnLinkLoss::Hold => LinkLossAction::Hold,
        }
    }
}

pub fn run(cmd: &TactileCmd, devices: &crate::setup::DeviceArgs) -> Result<ExitCode> {
    match cmd {
        TactileCmd::Monitor {
            port,
            json,
            seconds,
            rate,
            on_link_loss,
        } => {
            let config = BoardConfig {
                rate_hz: *rate,
                on_link_loss: on_link_loss.action(),
                // The global --tactile-link-timeout; the monitor's own --on-link-loss wins over the global
                // --tactile-on-loss.
                ..crate::setup::tactile_board_config(devices)
            };
            monitor(port, *json, *seconds, config)
        }
    }
}

/// Touch depth in counts at which a bar is full.
const FULL_SCALE_COUNTS: f64 = 100.0;
const BAR_WIDTH: usize = 30;

fn monitor(port: &str, json: bool, seconds: Option<f64>, config: BoardConfig) -> Result<ExitCode> {
    if let Some(s) = seconds {
        anyhow::ensure!(
            s.is_finite() && s > 0.0,
            "--seconds {s}: must be a positive number"
        );
    }
    let clock: Arc<dyn Clock> = Arc::new(WallClock::new());
    let (mut tactile, _gripper) =
        TactileBoard::open(port, config, clock).with_context(|| format!("tactile monitor --port {port}"))?;
    let end = seconds.map(|s| Instant::now() + Duration::from_secs_f64(s));
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let redraw = !json && std::io::stdout().is_terminal();
    let mut last_drawn = Instant::now() - Duration::from_secs(1);
    let mut was_up = true;
    let mut frames = 0u64;
    loop {
        let wait = match end {
            Some(e) if Instant::now() >= e => break,
            Some(e) => (e - Instant::now()).min(Duration::from_millis(200)),
            None => Duration::from_millis(200),
        };
        match tactile.next_frame(wait) {
            Ok(frame) => {
                frames += 1;
                if !was_up {
                    was_up = true;
                    link_line(&mut out, json, redraw, port, &tactile.snapshot())?;
                }
                let snap = tactile.snapshot();
                if json {
                    writeln!(out, "{}", frame_json(&frame, &snap))?;
                } else if redraw {
                    // A terminal gets a fixed screen at 10 Hz: one line per frame would scroll at 100 Hz.
                    if last_drawn.elapsed() >= Duration::from_millis(100) {
                        last_drawn = Instant::now();
                        write!(out, "\x1b[H\x1b[2J{}", screen(port, &frame, &snap))?;
                    }
                } else {
                    writeln!(out, "{}", frame_line(&frame, &snap))?;
                }
            }
            Err(DeviceError::Timeout { .. })
                if tactile.snapshot().link == softgrasp_engine::devices::LinkState::Connected => {}
            Err(e) => {
                if was_up {
                    was_up = false;
                    link_line(&mut out, json, redraw, port, &tactile.snapshot())?;
                    if !json {
                        eprintln!("softgrasp: tactile board: {e}; waiting for it to come back");
                    }
                }
                // The link thread reconnects on its own; do not spin while it does.
                std::thread::sleep(Duration::from_millis(20));
            }
        }
        out.flush()?;
    }
    let s = tactile.snapshot().stats;
    eprintln!(
        "softgrasp: tactile monitor: {frames} frames shown, {} dropped, {} corrupt, {} garbage bytes, {} link losses, {} reconnects",
        s.decoder.dropped, s.decoder.corrupt, s.decoder.garbage_bytes, s.link_losses, s.reconnects
    );
    Ok(ExitCode::SUCCESS)
}

/// A change of the link, in the monitor's current form: a JSON object, a text line, or (on a terminal) a
/// screen that replaces the readings, so a frozen screen never looks live.
fn link_line(out: &mut impl Write, json: bool, redraw: bool, port: &str, snap: &LinkSnapshot) -> Result<()> {
    let s = snap.stats;
    if json {
        let v = serde_json::json!({
            "link": snap.link,
            "reason": snap.reason,
            "dropped": s.decoder.dropped,
            "corrupt": s.decoder.corrupt,
            "link_losses": s.link_losses,
            "reconnects": s.reconnects,
        });
        writeln!(out, "{v}")?;
        return Ok(());
    }
    let text = match &snap.reason {
        Some(reason) => format!(
            "link {:?}: {reason}; waiting for the board to come back",
            snap.link
        ),
        None => format!("link {:?}", snap.link),
    };
    let counters = format!(
        "dropped {} corrupt {} link losses {} reconnects {}",
        s.decoder.dropped, s.decoder.corrupt, s.link_losses, s.reconnects
    );
    if redraw {
        write!(
            out,
            "\x1b[H\x1b[2Jtactile board {port}   {text}\r\n{counters}\r\n"
        )?;
    } else {
        writeln!(out, "{text} | {counters}")?;
    }
    Ok(())
}

fn depth(frame: &TactileFrame, i: usize) -> f64 {
    frame
        .baseline
        .as_ref()
        .and_then(|b| b.get(i))
        .map(|b| b - frame.filtered[i])
        .unwrap_or(0.0)
}

fn frame_json(frame: &TactileFrame, snap: &LinkSnapshot) -> serde_json::Value {
    serde_json::json!({
        "time": frame.time,
        "seq": frame.seq,
        "filtered": frame.filtered,
        "baseline": frame.baseline,
        "dropped": snap.stats.decoder.dropped,
        "corrupt": snap.stats.decoder.corrupt,
        "link": snap.link,
    })
}

fn frame_line(frame: &TactileFrame, snap: &LinkSnapshot) -> String {
    let values: Vec<String> = frame.filtered.iter().map(|v| format!("{v:4.0}")).collect();
    format!(
        "seq {:>7} t {:>9.3} s dropped {} corrupt {} | {}",
        frame.seq,
        frame.time,
        snap.stats.decoder.dropped,
        snap.stats.decoder.corrupt,
        values.join(" ")
    )
}

fn screen(port: &str, frame: &TactileFrame, snap: &LinkSnapshot) -> String {
    let mut s = format!(
        "tactile board {port}   {:?}   seq {}   dropped {}   corrupt {}   reconnects {}\r\n\r\n",
        snap.link, frame.seq, snap.stats.decoder.dropped, snap.stats.decoder.corrupt, snap.stats.reconnects
    );
    for i in 0..frame.filtered.len() {
        let d = depth(frame, i);
        let filled = ((d / FULL_SCALE_COUNTS).clamp(0.0, 1.0) * BAR_WIDTH as f64).round() as usize;
        let base = frame
            .baseline
            .as_ref()
            .and_then(|b| b.get(i))
            .copied()
            .unwrap_or(f64::NAN);
        s += &format!(
            "ch{i:02} {:>5.0} / {:>5.0}  {}{}  {:>4.0}\r\n",
            frame.filtered[i],
            base,
            "#".repeat(filled),
            ".".repeat(BAR_WIDTH - filled),
            d
        );
    }
    if let Some(st) = &snap.status {
        s += &format!(
            "\r\npump {:?}, inflation {:.0} %\r\n",
            st.pump,
            st.inflation as f64 / 2.55
        );
    }
    s
}
