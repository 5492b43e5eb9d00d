//! The camera frame in terminal graphics (ratatui-image): kitty, sixel or iTerm2 where the terminal has
//! one of them, our own halfblocks ([`super::view`]) everywhere else. The terminal is asked once, before
//! the UI starts reading keys, with a short timeout: a terminal that answers nothing (a dumb one, some
//! multiplexers) costs that timeout once and gets halfblocks; one that is not asked at all (not a tty,
//! `TERM=dumb`, `--image-protocol halfblocks`) costs nothing. The frames come in at most 5 a second
//! (1 over SSH, at half the size there), see [`super::model::FRAME_PERIOD`]; each new frame or pane size
//! is encoded once, on a thread of its own ([`CameraImage`]), and redrawn from the encoding until the
//! next.

use ratatui::buffer::Buffer;
use ratatui::layout::{Rect, Size};
use ratatui_image::picker::cap_parser::QueryStdioOptions;
use ratatui_image::picker::{Picker, ProtocolType};
use ratatui_image::protocol::Protocol;
use ratatui_image::{Image, Resize};
use softgrasp_engine::devices::Frame;

/// `--image-protocol`: how the camera frame is drawn.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ImageProtocol {
    /// Ask the terminal; halfblocks when it has no graphics protocol or does not answer.
    #[default]
    Auto,
    Kitty,
    Sixel,
    Iterm2,
    /// Unicode half blocks in true colour: works everywhere, SSH and tmux included.
    Halfblocks,
}

/// What the environment tells before anything is asked.
#[derive(Debug, Clone, PartialEq)]
pub struct TermHints {
    /// `$TERM`.
    pub term: Option<String>,
    /// Standard input and output are a terminal (the query reads the answer from stdin).
    pub tty: bool,
}

impl TermHints {
    pub fn from_env() -> TermHints {
        use std::io::IsTerminal;
        TermHints {
            term: std::env::var("TERM").ok(),
            tty: std::io::stdin().is_terminal() && std::io::stdout().is_terminal(),
        }
    }
}

/// The first half of the choice: ask the terminal or not.
#[derive(Debug, Clone, PartialEq)]
pub enum Plan {
    /// Halfblocks without asking, for this reason.
    Halfblocks(&'static str),
    /// Ask the terminal (for its graphics protocol and its cell size in pixels); `forced` is the
    /// protocol the operator named, used whatever the answer (the cell size is still needed).
    Query { forced: Option<ProtocolType> },
}

pub fn plan(arg: ImageProtocol, hints: &TermHints) -> Plan {
    let forced = match arg {
        ImageProtocol::Halfblocks => return Plan::Halfblocks("--image-protocol halfblocks"),
        ImageProtocol::Auto => None,
        ImageProtocol::Kitty => Some(ProtocolType::Kitty),
        ImageProtocol::Sixel => Some(ProtocolType::Sixel),
        ImageProtocol::Iterm2 => Some(ProtocolType::Iterm2),
    };
    if !hints.tty {
        // Nobody to answer a query, nobody to see graphics.
        return Plan::Halfblocks("not a terminal");
    }
    let dumb = hints.term.as_deref().is_none_or(|t| t.is_empty() || t == "dumb");
    if dumb && forced.is_none() {
        // A dumb terminal would print the query's escape codes as text.
        return Plan::Halfblocks("TERM is dumb or unset");
    }
    Plan::Query { forced }
}

/// The second half: the protocol to use once the terminal answered (`answered`: what it reported, None
/// when it reported no graphics protocol or did not answer in time).
pub fn resolve(forced: Option<ProtocolType>, answered: Option<ProtocolType>) -> ProtocolType {
    forced.or(answered).unwrap_or(ProtocolType::Halfblocks)
}

pub fn protocol_name(p: ProtocolType) -> &'static str {
    match p {
        ProtocolType::Halfblocks => "halfblocks",
        ProtocolType::Sixel => "sixel",
        ProtocolType::Kitty => "kitty",
        ProtocolType::Iterm2 => "iterm2",
    }
}

/// How long the terminal gets to answer the query. Terminals answer within a few milliseconds (the
/// query ends with a status report every terminal answers); over a slow SSH link a round trip can
/// take a few hundred.
const QUERY_TIMEOUT_MS: i32 = 800;

/// Which frame (camera time) for which pane an encoding is for.
type Key = (f64, Rect);

/// The newest frame waiting for the encoder thread (an older one still waiting is replaced: only the
/// newest frame is worth encoding), and whether the UI side is gone.
struct Slot {
    job: Option<(Key, Frame)>,
    closed: bool,
}

/// What the UI thread and the encoder thread share.
struct Shared {
    slot: std::sync::Mutex<Slot>,
    wake: std::sync::Condvar,
    /// Held by the encoder thread while it encodes; the UI thread never takes it (a test holds it to
    /// keep the thread busy for as long as it needs).
    encoding: std::sync::Mutex<()>,
}

/// The camera pane's graphics encoder, when the terminal has a graphics protocol (None: halfblocks).
/// Encoding a 640x480 frame takes 15-30 ms (kitty, sixel), far over a frame's budget, so it runs on a
/// thread of its own: the UI thread hands it the newest frame and keeps drawing the last finished
/// encoding (halfblocks before the first one) until the new one is back; it never waits for it.
pub struct CameraImage {
    protocol: ProtocolType,
    shared: std::sync::Arc<Shared>,
    done: std::sync::mpsc::Receiver<(Key, Option<Protocol>)>,
    /// The last finished encoding: what is drawn.
    shown: Option<(Key, Protocol)>,
    /// The frame and pane last handed to the encoder thread (its result may be in `shown` already).
    asked: Option<Key>,
    /// The encoder failed on the frame and pane `asked`: halfblocks until the next frame.
    failed: bool,
    /// A finished encoding arrived that was not drawn yet (see [`CameraImage::take_arrived`]).
    arrived: bool,
}

impl Drop for CameraImage {
    fn drop(&mut self) {
        // The thread ends after the encoding it is doing, if any; nobody waits for it.
        if let Ok(mut slot) = self.shared.slot.lock() {
            slot.closed = true;
        }
        self.shared.wake.notify_all();
    }
}

impl CameraImage {
    /// Ask the terminal as [`plan`] says. Must run before the UI reads any key (the answer comes on
    /// stdin). Returns the encoder (None for halfblocks) and a line for the log saying what was chosen.
    pub fn pick(arg: ImageProtocol, over_ssh: bool) -> (Option<CameraImage>, String) {
        let forced = match plan(arg, &TermHints::from_env()) {
            Plan::Halfblocks(why) => return (None, format!("camera image: halfblocks ({why})")),
            Plan::Query { forced } => forced,
        };
        let options = QueryStdioOptions {
            timeout_ms: QUERY_TIMEOUT_MS,
            ..QueryStdioOptions::default()
        };
        let (mut picker, note) = match Picker::from_query_stdio_with_options(options) {
            Ok(p) => (p, String::new()),
            // Without an answer the cell size is a guess: a forced protocol still draws, maybe scaled.
            Err(e) => (Picker::halfblocks(), format!(", terminal query failed: {e}")),
        };
        let answered = Some(picker.protocol_type()).filter(|p| *p != ProtocolType::Halfblocks);
        let chosen = resolve(forced, answered);
        let how = if forced.is_some() {
            "--image-protocol"
        } else {
            "the terminal's answer"
        };
        let line = format!("camera image: {} ({how}{note})", protocol_name(chosen));
        if chosen == ProtocolType::Halfblocks {
            return (None, line);
        }
        picker.set_protocol_type(chosen);
        let max_width = over_ssh.then_some(320);
        match CameraImage::start(picker, max_width) {
            Ok(ci) => (Some(ci), line),
            Err(e) => (
                None,
                format!("camera image: halfblocks (no encoder thread: {e}; the terminal has {line})"),
            ),
        }
    }

    /// An encoder for `p` with ratatui-image's default cell size (10x20 px), as when the terminal did
    /// not say: for tests and the render bench, which have no terminal to ask.
    #[allow(dead_code)] // the app asks the terminal (`pick`)
    pub fn with_protocol(p: ProtocolType) -> std::io::Result<CameraImage> {
        let mut picker = Picker::halfblocks();
        picker.set_protocol_type(p);
        CameraImage::start(picker, None)
    }

    fn start(picker: Picker, max_width: Option<u32>) -> std::io::Result<CameraImage> {
        let shared = std::sync::Arc::new(Shared {
            slot: std::sync::Mutex::new(Slot {
                job: None,
                closed: false,
            }),
            wake: std::sync::Condvar::new(),
            encoding: std::sync::Mutex::new(()),
        });
        let (tx, done) = std::sync::mpsc::channel();
        let protocol = picker.protocol_type();
        let theirs = shared.clone();
        std::thread::Builder::new()
            .name("camera-image".into())
            .spawn(move || encoder_thread(&theirs, &picker, max_width, &tx))?;
        Ok(CameraImage {
            protocol,
            shared,
            done,
            shown: None,
            asked: None,
            failed: false,
            arrived: false,
        })
    }

    pub fn protocol(&self) -> &'static str {
        protocol_name(self.protocol)
    }

    /// Collect what the encoder thread finished; true when a new encoding came since the last call
    /// (or the last draw): the app redraws then, even when nothing else changed.
    pub fn take_arrived(&mut self) -> bool {
        self.collect();
        std::mem::take(&mut self.arrived)
    }

    fn collect(&mut self) {
        while let Ok((key, result)) = self.done.try_recv() {
            self.accept(key, result);
        }
    }

    fn accept(&mut self, key: Key, result: Option<Protocol>) {
        match result {
            Some(p) => {
                self.shown = Some((key, p));
                self.arrived = true;
            }
            None if Some(key) == self.asked => self.failed = true,
            // A failure on a frame already superseded: the next result is coming.
            None => {}
        }
    }

    /// Draw `frame` (taken at camera time `t`) into `area`. A new frame or pane size is handed to the
    /// encoder thread; until its encoding is back the last finished one is drawn (when it fits the
    /// pane). False when there is nothing to draw: no encoding yet, a bad frame, an encoder error, an
    /// old encoding bigger than the pane; the caller draws halfblocks.
    pub fn render(&mut self, t: f64, frame: &Frame, area: Rect, buf: &mut Buffer) -> bool {
        self.collect();
        self.arrived = false;
        let key = (t, area);
        if self.asked != Some(key) {
            if !frame_is_whole(frame) || area.width == 0 || area.height == 0 {
                // Checked here, not on the thread: a bad frame is halfblocks (which say so) at once.
                return false;
            }
            self.asked = Some(key);
            self.failed = false;
            if let Ok(mut slot) = self.shared.slot.lock() {
                // Replaces a frame the thread has not started on yet.
                slot.job = Some((key, frame.clone()));
            }
            self.shared.wake.notify_one();
        }
        if self.failed {
            return false;
        }
        match &self.shown {
            Some((_, p)) if p.size().width <= area.width && p.size().height <= area.height => {
                // Centred in the pane, as the halfblocks are.
                let size = p.size();
                let x = area.x + (area.width - size.width) / 2;
                let r = Rect::new(x, area.y, size.width, size.height);
                ratatui::widgets::Widget::render(Image::new(p), r, buf);
                true
            }
            _ => false,
        }
    }

    /// The frame and pane of the encoding drawn now.
    #[allow(dead_code)] // tests and the render bench
    pub fn shown(&self) -> Option<(f64, Rect)> {
        self.shown.as_ref().map(|(k, _)| *k)
    }

    /// Wait (up to `timeout`) until the encoder thread has finished the last frame handed to it; true
    /// when it has. Tests and the render bench only: the app never waits.
    #[allow(dead_code)]
    pub fn wait_encoded(&mut self, timeout: std::time::Duration) -> bool {
        let until = std::time::Instant::now() + timeout;
        loop {
            self.collect();
            if self.failed || (self.asked.is_some() && self.shown() == self.asked) {
                return true;
            }
            let left = until.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                return false;
            }
            match self.done.recv_timeout(left) {
                Ok((key, result)) => self.accept(key, result),
                Err(_) => return false,
            }
        }
    }
}

/// The frame holds as many bytes as its size says (3 per pixel) and is not empty.
fn frame_is_whole(frame: &Frame) -> bool {
    let bytes = (frame.width as usize)
        .checked_mul(frame.height as usize)
        .and_then(|n| n.checked_mul(3));
    frame.width > 0 && frame.height > 0 && bytes.is_some_and(|b| frame.rgb.len() >= b)
}

/// The encoder thread: encodes the newest frame handed over, sends the result back, waits for the next;
/// ends when the [`CameraImage`] is dropped.
fn encoder_thread(
    shared: &Shared,
    picker: &Picker,
    max_width: Option<u32>,
    done: &std::sync::mpsc::Sender<(Key, Option<Protocol>)>,
) {
    loop {
        let (key, frame) = {
            let Ok(mut slot) = shared.slot.lock() else {
                return; // the UI thread panicked holding the lock
            };
            loop {
                if slot.closed {
                    return;
                }
                if let Some(job) = slot.job.take() {
                    break job;
                }
                slot = match shared.wake.wait(slot) {
                    Ok(s) => s,
                    Err(_) => return,
                };
            }
        };
        let result = {
            // Poisoned only by a panic inside a previous encoding on this very thread.
            let _busy = shared.encoding.lock();
            encode(picker, max_width, &frame, key.1)
        };
        if done.send((key, result)).is_err() {
            return;
        }
    }
}

fn encode(picker: &Picker, max_width: Option<u32>, frame: &Frame, area: Rect) -> Option<Protocol> {
    let (w, h) = (frame.width, frame.height);
    let bytes = (w as usize).checked_mul(h as usize)?.checked_mul(3)?;
    if w == 0 || h == 0 || frame.rgb.len() < bytes || area.width == 0 || area.height == 0 {
        return None;
    }
    let rgb = image::RgbImage::from_raw(w, h, frame.rgb[..bytes].to_vec())?;
    let mut img = image::DynamicImage::ImageRgb8(rgb);
    if let Some(max) = max_width.filter(|m| w > *m) {
        img = img.resize(max, h * max / w, image::imageops::FilterType::Triangle);
    }
    // Fit scales down only; a small frame in a big pane is scaled up to fill it.
    let font = picker.font_size();
    let fits = Size::new(
        (img.width().div_ceil(font.width as u32)) as u16,
        (img.height().div_ceil(font.height as u32)) as u16,
    );
    let resize = if fits.width < area.width && fits.height < area.height {
        Resize::Scale(None)
    } else {
        Resize::Fit(None)
    };
    match picker.new_protocol(img, area.as_size(), resize) {
        Ok(p) => Some(p),
        Err(e) => {
            tracing::warn!(%e, "camera image: encoding failed, drawing halfblocks");
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hints(term: Option<&str>, tty: bool) -> TermHints {
        TermHints {
            term: term.map(String::from),
            tty,
        }
    }

    #[test]
    fn the_protocol_choice_asks_only_a_terminal_that_can_answer_and_falls_back_to_halfblocks() {
        let xterm = hints(Some("xterm-256color"), true);
        // Auto asks a real terminal and takes its answer; no answer or no graphics is halfblocks.
        assert_eq!(plan(ImageProtocol::Auto, &xterm), Plan::Query { forced: None });
        assert_eq!(resolve(None, Some(ProtocolType::Kitty)), ProtocolType::Kitty);
        assert_eq!(resolve(None, Some(ProtocolType::Sixel)), ProtocolType::Sixel);
        assert_eq!(resolve(None, None), ProtocolType::Halfblocks);
        // tmux is asked too (ratatui-image passes the query through to the outer terminal).
        assert_eq!(
            plan(ImageProtocol::Auto, &hints(Some("tmux-256color"), true)),
            Plan::Query { forced: None }
        );
        // A dumb terminal, no TERM, or no terminal at all: never asked.
        for h in [
            hints(Some("dumb"), true),
            hints(None, true),
            hints(Some(""), true),
        ] {
            assert!(
                matches!(plan(ImageProtocol::Auto, &h), Plan::Halfblocks(_)),
                "{h:?}"
            );
        }
        assert_eq!(
            plan(ImageProtocol::Kitty, &hints(Some("xterm-kitty"), false)),
            Plan::Halfblocks("not a terminal")
        );
        // A protocol the operator names wins over the answer (the query still measures the cells),
        // even on a TERM the operator knows better than.
        for (arg, p) in [
            (ImageProtocol::Kitty, ProtocolType::Kitty),
            (ImageProtocol::Sixel, ProtocolType::Sixel),
            (ImageProtocol::Iterm2, ProtocolType::Iterm2),
        ] {
            assert_eq!(plan(arg, &xterm), Plan::Query { forced: Some(p) });
            assert_eq!(
                plan(arg, &hints(Some("dumb"), true)),
                Plan::Query { forced: Some(p) }
            );
            assert_eq!(resolve(Some(p), None), p);
            assert_eq!(resolve(Some(p), Some(ProtocolType::Halfblocks)), p);
        }
        assert_eq!(
            plan(ImageProtocol::Halfblocks, &xterm),
            Plan::Halfblocks("--image-protocol halfblocks")
        );
    }

    fn gradient(w: u32, h: u32, blue: u8) -> Frame {
        let rgb: Vec<u8> = (0..w * h).flat_map(|i| [(i % 256) as u8, 40, blue]).collect();
        Frame {
            width: w,
            height: h,
            rgb: std::sync::Arc::new(rgb),
        }
    }

    fn cells(buf: &Buffer) -> String {
        buf.content.iter().map(|c| c.symbol()).collect()
    }

    /// Generous: the encoder thread may wait for a core on a loaded CI machine.
    const PATIENCE: std::time::Duration = std::time::Duration::from_secs(60);

    /// The kitty and sixel encoders of ratatui-image on a real frame: the pane holds the encoding, not
    /// our halfblocks (the picker is built by hand, as a terminal answer would leave it).
    #[test]
    fn graphics_protocols_encode_a_frame_into_the_pane() {
        let (w, h) = (64u32, 48u32);
        let frame = gradient(w, h, 200);
        for p in [ProtocolType::Kitty, ProtocolType::Sixel, ProtocolType::Iterm2] {
            let mut ci = CameraImage::with_protocol(p).expect("encoder thread");
            let area = Rect::new(0, 0, 40, 12);
            let mut buf = Buffer::empty(area);
            // The first draw hands the frame over; nothing is encoded yet, the caller draws halfblocks.
            assert!(!ci.render(1.0, &frame, area, &mut buf), "{p:?}");
            assert!(ci.wait_encoded(PATIENCE), "{p:?} encoder thread finished");
            assert!(ci.take_arrived(), "{p:?} a finished encoding asks for a redraw");
            assert!(!ci.take_arrived(), "{p:?} once");
            assert!(ci.render(1.0, &frame, area, &mut buf), "{p:?}");
            let drawn = cells(&buf);
            assert!(!drawn.contains('▀'), "{p:?} drew halfblocks");
            assert!(drawn.trim() != "", "{p:?} drew nothing");
            // Same frame, same pane: the encoding is reused, nothing is handed over again.
            assert_eq!(ci.shown(), Some((1.0, area)));
            assert!(ci.render(1.0, &frame, area, &mut buf));
            assert!(ci.wait_encoded(PATIENCE));
            assert!(!ci.take_arrived(), "{p:?} encoded the same frame twice");
            // A frame shorter than its size says is refused, not read past its end.
            let bad = Frame {
                width: w,
                height: h + 1,
                rgb: frame.rgb.clone(),
            };
            assert!(!ci.render(2.0, &bad, area, &mut buf));
        }
    }

    /// The draw after a new frame does not wait for its encoding: it returns with the previous frame's
    /// encoding while the encoder thread works, and the newest frame is drawn once its encoding is back.
    /// The thread is held inside its encoding step (its `encoding` lock) for as long as the test needs,
    /// so a draw that waited for the encoding would never return.
    #[test]
    fn a_new_frame_is_encoded_off_the_draw_and_the_old_encoding_is_drawn_meanwhile() {
        let area = Rect::new(0, 0, 40, 12);
        let (first, second, third) = (gradient(64, 48, 200), gradient(64, 48, 10), gradient(64, 48, 90));
        for p in [ProtocolType::Kitty, ProtocolType::Sixel] {
            let mut ci = CameraImage::with_protocol(p).expect("encoder thread");
            let mut buf = Buffer::empty(area);
            ci.render(1.0, &first, area, &mut buf);
            assert!(ci.wait_encoded(PATIENCE));
            {
                let shared = ci.shared.clone();
                let held = shared.encoding.lock().expect("encoding lock");
                for (t, frame) in [(2.0, &second), (3.0, &third)] {
                    let mut buf = Buffer::empty(area);
                    assert!(
                        ci.render(t, frame, area, &mut buf),
                        "{p:?} draws the old encoding"
                    );
                    let drawn = cells(&buf);
                    assert!(!drawn.contains('▀') && drawn.trim() != "", "{p:?} drew {drawn:?}");
                    assert_eq!(
                        ci.shown(),
                        Some((1.0, area)),
                        "{p:?} frame 1's encoding meanwhile"
                    );
                }
                assert!(
                    !ci.take_arrived(),
                    "{p:?} nothing finished while the thread is held"
                );
                drop(held);
            }
            // Frame 2 was started on or dropped for 3; either way 3, the newest, is drawn in the end.
            assert!(ci.wait_encoded(PATIENCE), "{p:?}");
            assert!(ci.take_arrived());
            assert_eq!(ci.shown(), Some((3.0, area)), "{p:?} the newest frame is drawn");
            let mut buf = Buffer::empty(area);
            assert!(ci.render(3.0, &third, area, &mut buf));
            assert!(!cells(&buf).contains('▀'));
        }
    }
}
