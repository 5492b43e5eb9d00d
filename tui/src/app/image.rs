//! The camera frame in terminal graphics (ratatui-image): kitty, sixel or iTerm2 where the terminal has
//! one of them, our own halfblocks ([`super::view`]) everywhere else. The terminal is asked once, before
//! the UI starts reading keys, with a short timeout: a terminal that answers nothing (a dumb one, some
//! multiplexers) costs that timeout once and gets halfblocks; one that is not asked at all (not a tty,
//! `TERM=dumb`, `--image-protocol halfblocks`) costs nothing. The frames come in at most 5 a second
//! (1 over SSH, at half the size there), see [`super::model::FRAME_PERIOD`]; each new frame or pane size
//! is encoded once and redrawn from the encoding until the next.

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

/// The camera pane's graphics encoder, when the terminal has a graphics protocol (None: halfblocks).
pub struct CameraImage {
    picker: Picker,
    /// Over SSH: frames are encoded at most this wide (pixels), a quarter of the bytes of 640x480.
    max_width: Option<u32>,
    /// The frame (camera time) and pane this encoding is for.
    cache: Option<(f64, Rect, Protocol)>,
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
        (
            Some(CameraImage {
                picker,
                max_width,
                cache: None,
            }),
            line,
        )
    }

    /// An encoder for `p` with ratatui-image's default cell size (10x20 px), as when the terminal did
    /// not say: for tests and the render bench, which have no terminal to ask.
    #[allow(dead_code)] // the app asks the terminal (`pick`)
    pub fn with_protocol(p: ProtocolType) -> CameraImage {
        let mut picker = Picker::halfblocks();
        picker.set_protocol_type(p);
        CameraImage {
            picker,
            max_width: None,
            cache: None,
        }
    }

    /// Drop the encoding: the next draw encodes the frame again (the bench's "new image").
    #[allow(dead_code)] // the render bench only
    pub fn forget(&mut self) {
        self.cache = None;
    }

    pub fn protocol(&self) -> &'static str {
        protocol_name(self.picker.protocol_type())
    }

    /// Draw `frame` (taken at camera time `t`) into `area`, encoding it when the frame or the pane
    /// changed. False when it could not (bad frame, encoder error): the caller draws halfblocks.
    pub fn render(&mut self, t: f64, frame: &Frame, area: Rect, buf: &mut Buffer) -> bool {
        let fresh = self
            .cache
            .as_ref()
            .is_some_and(|(seen, at, _)| *seen == t && *at == area);
        if !fresh {
            self.cache = self.encode(frame, area).map(|p| (t, area, p));
        }
        match &self.cache {
            Some((_, _, p)) => {
                // Centred in the pane, as the halfblocks are.
                let size = p.size();
                let x = area.x + area.width.saturating_sub(size.width) / 2;
                let r = Rect::new(
                    x,
                    area.y,
                    size.width.min(area.width),
                    size.height.min(area.height),
                );
                ratatui::widgets::Widget::render(Image::new(p), r, buf);
                true
            }
            None => false,
        }
    }

    fn encode(&self, frame: &Frame, area: Rect) -> Option<Protocol> {
        let (w, h) = (frame.width, frame.height);
        let bytes = (w as usize).checked_mul(h as usize)?.checked_mul(3)?;
        if w == 0 || h == 0 || frame.rgb.len() < bytes || area.width == 0 || area.height == 0 {
            return None;
        }
        let rgb = image::RgbImage::from_raw(w, h, frame.rgb[..bytes].to_vec())?;
        let mut img = image::DynamicImage::ImageRgb8(rgb);
        if let Some(max) = self.max_width.filter(|m| w > *m) {
            img = img.resize(max, h * max / w, image::imageops::FilterType::Triangle);
        }
        // Fit scales down only; a small frame in a big pane is scaled up to fill it.
        let font = self.picker.font_size();
        let fits = Size::new(
            (img.width().div_ceil(font.width as u32)) as u16,
            (img.height().div_ceil(font.height as u32)) as u16,
        );
        let resize = if fits.width < area.width && fits.height < area.height {
            Resize::Scale(None)
        } else {
            Resize::Fit(None)
        };
        match self.picker.new_protocol(img, area.as_size(), resize) {
            Ok(p) => Some(p),
            Err(e) => {
                tracing::warn!(%e, "camera image: encoding failed, drawing halfblocks");
                None
            }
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

    /// The kitty and sixel encoders of ratatui-image on a real frame: the pane holds the encoding, not
    /// our halfblocks (the picker is built by hand, as a terminal answer would leave it).
    #[test]
    fn graphics_protocols_encode_a_frame_into_the_pane() {
        let (w, h) = (64u32, 48u32);
        let rgb: Vec<u8> = (0..w * h).flat_map(|i| [(i % 256) as u8, 40, 200]).collect();
        let frame = Frame {
            width: w,
            height: h,
            rgb: std::sync::Arc::new(rgb),
        };
        for p in [ProtocolType::Kitty, ProtocolType::Sixel, ProtocolType::Iterm2] {
            let mut ci = CameraImage::with_protocol(p);
            let area = Rect::new(0, 0, 40, 12);
            let mut buf = Buffer::empty(area);
            assert!(ci.render(1.0, &frame, area, &mut buf), "{p:?}");
            let cells: String = buf.content.iter().map(|c| c.symbol()).collect();
            assert!(!cells.contains('▀'), "{p:?} drew halfblocks");
            assert!(cells.trim() != "", "{p:?} drew nothing");
            // Same frame, same pane: the encoding is reused, not redone.
            let before = ci.cache.as_ref().map(|(t, a, _)| (*t, *a));
            assert!(ci.render(1.0, &frame, area, &mut buf));
            assert_eq!(ci.cache.as_ref().map(|(t, a, _)| (*t, *a)), before);
            // A frame shorter than its size says is refused, not read past its end.
            let bad = Frame {
                width: w,
                height: h + 1,
                rgb: frame.rgb.clone(),
            };
            assert!(!ci.render(2.0, &bad, area, &mut buf));
        }
    }
}
