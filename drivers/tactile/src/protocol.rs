//! The tactile board's serial protocol (docs/tactile-protocol.md): framing, CRC, typed messages, and a
//! streaming decoder that resynchronises after garbage or a partial frame.
//!
//! Frame (all multi-byte fields little-endian):
//! `A5 5A | len u8 | type u8 | seq u16 | payload[len] | crc16 u16`, where the CRC is CRC-16/CCITT-FALSE
//! (poly 0x1021, init 0xFFFF, no reflection, no final xor) over `len, type, seq, payload`.
//!
//! The firmware (drivers/firmware/protocol.h) implements the same layout in C++; a test compiles it with
//! g++ and checks both ends agree byte for byte.

use std::collections::{HashMap, VecDeque};

pub const SYNC0: u8 = 0xA5;
pub const SYNC1: u8 = 0x5A;
/// Sync (2) + len (1) + type (1) + seq (2).
pub const HEADER_LEN: usize = 6;
pub const CRC_LEN: usize = 2;
/// Largest payload any frame type uses (tactile data is 54 bytes). Kept small so that a corrupted length
/// byte cannot make the decoder wait for hundreds of bytes before it resynchronises.
pub const MAX_PAYLOAD: usize = 64;
pub const MAX_FRAME: usize = HEADER_LEN + MAX_PAYLOAD + CRC_LEN;
/// Version of this protocol; the board reports its own in [`Version`].
pub const PROTOCOL_VERSION: u8 = 1;
/// Channels in a tactile data frame (MPR121 electrodes 0..11).
pub const CHANNELS: usize = 12;
/// Highest streaming rate a board must support.
pub const MAX_RATE_HZ: u8 = 100;
/// Longest text in an error report.
pub const MAX_ERROR_TEXT: usize = 32;

/// Frame type codes. Host-to-board codes are below 0x80, board-to-host codes at or above it.
pub mod kind {
    pub const HELLO: u8 = 0x01;
    pub const HOST_HEARTBEAT: u8 = 0x02;
    pub const SET_RATE: u8 = 0x03;
    pub const PUMP: u8 = 0x04;
    pub const VERSION: u8 = 0x81;
    pub const BOARD_HEARTBEAT: u8 = 0x82;
    pub const TACTILE: u8 = 0x90;
    pub const ACK: u8 = 0x91;
    pub const ERROR: u8 = 0xE0;
}

/// CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, not reflected, no final xor. Check value of
/// "123456789" is 0x29B1.
pub fn crc16_ccitt_false(data: &[u8]) -> u16 {
    let mut crc: u16 = 0xFFFF;
    for &b in data {
        crc ^= (b as u16) << 8;
        for _ in 0..8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x1021
            } else {
                crc << 1
            };
        }
    }
    crc
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PumpAction {
    Deflate = 0,
    Inflate = 1,
    Hold = 2,
}

impl PumpAction {
    fn from_u8(v: u8) -> Option<PumpAction> {
        match v {
            0 => Some(PumpAction::Deflate),
            1 => Some(PumpAction::Inflate),
            2 => Some(PumpAction::Hold),
            _ => None,
        }
    }
}

/// A pump command. `duration_ms` 0 means "until the next command" (the firmware still caps continuous
/// inflation); `pressure_pa` 0 means no pressure target (a board with a pressure sensor stops inflating,
/// and goes to hold, once it reaches the target).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PumpCommand {
    pub action: PumpAction,
    pub duration_ms: u16,
    pub pressure_pa: u16,
}

/// What the pump does now, as the board reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PumpStatus {
    Idle = 0,
    Inflating = 1,
    Deflating = 2,
    Holding = 3,
}

impl PumpStatus {
    fn from_u8(v: u8) -> Option<PumpStatus> {
        match v {
            0 => Some(PumpStatus::Idle),
            1 => Some(PumpStatus::Inflating),
            2 => Some(PumpStatus::Deflating),
            3 => Some(PumpStatus::Holding),
            _ => None,
        }
    }
}

/// Reply to a Hello.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Version {
    pub protocol: u8,
    pub firmware: (u8, u8, u8),
    pub channels: u8,
    pub max_rate_hz: u8,
    /// Host-heartbeat watchdog the board now enforces, ms: with no host frame for this long it deflates.
    pub watchdog_ms: u16,
}

/// The board's periodic status (20 Hz whether or not data streams).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BoardStatus {
    pub uptime_ms: u32,
    pub pump: PumpStatus,
    /// 0 = deflated, 255 = fully inflated, as far as the board estimates.
    pub inflation: u8,
    /// Measured pressure, Pa; `NO_PRESSURE` when the board has no sensor.
    pub pressure_pa: u16,
}

pub const NO_PRESSURE: u16 = 0xFFFF;

/// One MPR121 reading: 10-bit filtered counts and baselines (the baseline register's 8 bits shifted left
/// by 2, so both are in the same counts).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TactileData {
    pub board_ms: u32,
    /// Bit i set: electrode i is touched (MPR121 touch status, thresholds 12/6).
    pub touched: u16,
    pub filtered: [u16; CHANNELS],
    pub baseline: [u16; CHANNELS],
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AckStatus {
    Ok = 0,
    Malformed = 1,
    UnknownType = 2,
    OutOfRange = 3,
    UnsupportedVersion = 4,
    NoSession = 5,
}

impl AckStatus {
    fn from_u8(v: u8) -> Option<AckStatus> {
        match v {
            0 => Some(AckStatus::Ok),
            1 => Some(AckStatus::Malformed),
            2 => Some(AckStatus::UnknownType),
            3 => Some(AckStatus::OutOfRange),
            4 => Some(AckStatus::UnsupportedVersion),
            5 => Some(AckStatus::NoSession),
            _ => None,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ack {
    pub acked_seq: u16,
    pub acked_kind: u8,
    pub status: AckStatus,
}

/// Error codes in an error report.
pub mod error_code {
    /// The MPR121 did not answer on I2C (detail: Wire status).
    pub const SENSOR: u8 = 1;
    /// A host frame failed its CRC (detail: count so far).
    pub const HOST_CRC: u8 = 2;
    /// No host frame for the watchdog period: the board deflated (detail: ms since the last one).
    pub const WATCHDOG: u8 = 3;
    /// The streaming rate could not be held (detail: frames skipped).
    pub const OVERRUN: u8 = 4;
    /// The continuous-inflation cap stopped the pump (detail: ms inflated).
    pub const INFLATE_CAP: u8 = 5;
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ErrorReport {
    pub code: u8,
    pub detail: u16,
    /// ASCII, at most [`MAX_ERROR_TEXT`] bytes.
    pub text: String,
}

/// Every message of the protocol, both directions.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Message {
    /// Host -> board: open a session. `watchdog_ms` 0 keeps the firmware's default.
    Hello {
        protocol: u8,
        watchdog_ms: u16,
    },
    /// Host -> board: I am alive (resets the board's watchdog; so does any valid host frame).
    HostHeartbeat,
    /// Host -> board: stream tactile data at this rate; 0 stops streaming.
    SetRate {
        hz: u8,
    },
    Pump(PumpCommand),
    Version(Version),
    BoardHeartbeat(BoardStatus),
    Tactile(TactileData),
    Ack(Ack),
    Error(ErrorReport),
}

impl Message {
    pub fn kind(&self) -> u8 {
        match self {
            Message::Hello { .. } => kind::HELLO,
            Message::HostHeartbeat => kind::HOST_HEARTBEAT,
            Message::SetRate { .. } => kind::SET_RATE,
            Message::Pump(_) => kind::PUMP,
            Message::Version(_) => kind::VERSION,
            Message::BoardHeartbeat(_) => kind::BOARD_HEARTBEAT,
            Message::Tactile(_) => kind::TACTILE,
            Message::Ack(_) => kind::ACK,
            Message::Error(_) => kind::ERROR,
        }
    }

    /// The payload bytes of this message.
    pub fn payload(&self) -> Vec<u8> {
        let mut p = Vec::with_capacity(MAX_PAYLOAD);
        match self {
            Message::Hello {
                protocol,
                watchdog_ms,
            } => {
                p.push(*protocol);
                p.extend_from_slice(&watchdog_ms.to_le_bytes());
            }
            Message::HostHeartbeat => {}
            Message::SetRate { hz } => p.push(*hz),
            Message::Pump(c) => {
                p.push(c.action as u8);
                p.extend_from_slice(&c.duration_ms.to_le_bytes());
                p.extend_from_slice(&c.pressure_pa.to_le_bytes());
            }
            Message::Version(v) => {
                p.extend_from_slice(&[v.protocol, v.firmware.0, v.firmware.1, v.firmware.2]);
                p.extend_from_slice(&[v.channels, v.max_rate_hz]);
                p.extend_from_slice(&v.watchdog_ms.to_le_bytes());
            }
            Message::BoardHeartbeat(s) => {
                p.extend_from_slice(&s.uptime_ms.to_le_bytes());
                p.push(s.pump as u8);
                p.push(s.inflation);
                p.extend_from_slice(&s.pressure_pa.to_le_bytes());
            }
            Message::Tactile(t) => {
                p.extend_from_slice(&t.board_ms.to_le_bytes());
                p.extend_from_slice(&t.touched.to_le_bytes());
                for v in t.filtered.iter().chain(t.baseline.iter()) {
                    p.extend_from_slice(&v.to_le_bytes());
                }
            }
            Message::Ack(a) => {
                p.extend_from_slice(&a.acked_seq.to_le_bytes());
                p.push(a.acked_kind);
                p.push(a.status as u8);
            }
            Message::Error(e) => {
                p.push(e.code);
                p.extend_from_slice(&e.detail.to_le_bytes());
                // Only printable ASCII, cut to the limit, so the frame always fits and decodes back.
                p.extend(
                    e.text
                        .bytes()
                        .filter(|b| (0x20..0x7F).contains(b))
                        .take(MAX_ERROR_TEXT),
                );
            }
        }
        p
    }

    /// Parse a payload of frame type `kind`.
    pub fn parse(kind_code: u8, p: &[u8]) -> Result<Message, PayloadError> {
        let want = |n: usize| {
            if p.len() == n {
                Ok(())
            } else {
                Err(PayloadError::Length {
                    kind: kind_code,
                    expected: n,
                    got: p.len(),
                })
            }
        };
        let u16_at = |i: usize| u16::from_le_bytes([p[i], p[i + 1]]);
        let u32_at = |i: usize| u32::from_le_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]]);
        let bad = |field: &'static str, value: u8| PayloadError::Field {
            kind: kind_code,
            field,
            value,
        };
        Ok(match kind_code {
            kind::HELLO => {
                want(3)?;
                Message::Hello {
                    protocol: p[0],
                    watchdog_ms: u16_at(1),
                }
            }
            kind::HOST_HEARTBEAT => {
                want(0)?;
                Message::HostHeartbeat
            }
            kind::SET_RATE => {
                want(1)?;
                Message::SetRate { hz: p[0] }
            }
            kind::PUMP => {
                want(5)?;
                Message::Pump(PumpCommand {
                    action: PumpAction::from_u8(p[0]).ok_or(bad("action", p[0]))?,
                    duration_ms: u16_at(1),
                    pressure_pa: u16_at(3),
                })
            }
            kind::VERSION => {
                want(8)?;
                Message::Version(Version {
                    protocol: p[0],
                    firmware: (p[1], p[2], p[3]),
                    channels: p[4],
                    max_rate_hz: p[5],
                    watchdog_ms: u16_at(6),
                })
            }
            kind::BOARD_HEARTBEAT => {
                want(8)?;
                Message::BoardHeartbeat(BoardStatus {
                    uptime_ms: u32_at(0),
                    pump: PumpStatus::from_u8(p[4]).ok_or(bad("pump", p[4]))?,
                    inflation: p[5],
                    pressure_pa: u16_at(6),
                })
            }
            kind::TACTILE => {
                want(6 + 4 * CHANNELS)?;
                let mut filtered = [0u16; CHANNELS];
                let mut baseline = [0u16; CHANNELS];
                for i in 0..CHANNELS {
                    filtered[i] = u16_at(6 + 2 * i);
                    baseline[i] = u16_at(6 + 2 * (CHANNELS + i));
                }
                Message::Tactile(TactileData {
                    board_ms: u32_at(0),
                    touched: u16_at(4),
                    filtered,
                    baseline,
                })
            }
            kind::ACK => {
                want(4)?;
                Message::Ack(Ack {
                    acked_seq: u16_at(0),
                    acked_kind: p[2],
                    status: AckStatus::from_u8(p[3]).ok_or(bad("status", p[3]))?,
                })
            }
            kind::ERROR => {
                if p.len() < 3 || p.len() > 3 + MAX_ERROR_TEXT {
                    return Err(PayloadError::Length {
                        kind: kind_code,
                        expected: 3,
                        got: p.len(),
                    });
                }
                let text = &p[3..];
                if let Some(&b) = text.iter().find(|b| !(0x20..0x7F).contains(*b)) {
                    return Err(bad("text", b));
                }
                Message::Error(ErrorReport {
                    code: p[0],
                    detail: u16_at(1),
                    text: text.iter().map(|&b| b as char).collect(),
                })
            }
            other => return Err(PayloadError::UnknownKind(other)),
        })
    }
}

/// A CRC-valid frame whose payload does not make a message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PayloadError {
    #[error("unknown frame type 0x{0:02X}")]
    UnknownKind(u8),
    #[error("frame type 0x{kind:02X}: payload of {got} bytes, expected {expected}")]
    Length { kind: u8, expected: usize, got: usize },
    #[error("frame type 0x{kind:02X}: field `{field}` has invalid value {value}")]
    Field {
        kind: u8,
        field: &'static str,
        value: u8,
    },
}

/// One decoded frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    pub seq: u16,
    pub message: Message,
}

/// Append the frame for `message` with sequence number `seq` to `out`.
pub fn encode_into(out: &mut Vec<u8>, seq: u16, message: &Message) {
    let payload = message.payload();
    // Invariant: every Message::payload above is at most 3 + MAX_ERROR_TEXT or 54 bytes, below MAX_PAYLOAD.
    debug_assert!(payload.len() <= MAX_PAYLOAD);
    let start = out.len();
    out.extend_from_slice(&[SYNC0, SYNC1, payload.len() as u8, message.kind()]);
    out.extend_from_slice(&seq.to_le_bytes());
    out.extend_from_slice(&payload);
    let crc = crc16_ccitt_false(&out[start + 2..]);
    out.extend_from_slice(&crc.to_le_bytes());
}

pub fn encode(seq: u16, message: &Message) -> Vec<u8> {
    let mut out = Vec::with_capacity(MAX_FRAME);
    encode_into(&mut out, seq, message);
    out
}

/// Something wrong in the byte stream; the decoder has already skipped past it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("frame type 0x{kind:02X} seq {seq}: CRC 0x{got:04X}, computed 0x{computed:04X}")]
    Crc {
        kind: u8,
        seq: u16,
        got: u16,
        computed: u16,
    },
    #[error("length byte {0} exceeds the maximum payload of {MAX_PAYLOAD}")]
    Length(u8),
    #[error("frame seq {seq}: {source}")]
    Payload {
        seq: u16,
        #[source]
        source: PayloadError,
    },
}

/// Counters of one direction of the link.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecoderStats {
    /// Frames that decoded into a message.
    pub frames: u64,
    /// Frames lost in transit, from gaps in the sequence numbers.
    pub dropped: u64,
    /// Frames with a wrong CRC or an impossible length.
    pub corrupt: u64,
    /// CRC-valid frames whose payload made no message.
    pub malformed: u64,
    /// Bytes skipped while looking for a frame start.
    pub garbage_bytes: u64,
}

/// Streaming decoder: push bytes as they arrive, pull frames. After garbage, a cut frame or a bad CRC it
/// drops one byte and searches for the next sync pair, so a good frame right after a bad one is kept.
#[derive(Debug, Default)]
pub struct Decoder {
    buf: VecDeque<u8>,
    /// Last sequence number seen, per frame type (each type is numbered on its own).
    last_seq: HashMap<u8, u16>,
    stats: DecoderStats,
}

impl Decoder {
    pub fn new() -> Decoder {
        Decoder::default()
    }

    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend(bytes);
    }

    pub fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Forget buffered bytes and the sequence (a new port: a partial frame from the old one must not be
    /// glued to the new stream, and the board may have restarted its count).
    pub fn reset(&mut self) {
        self.buf.clear();
        self.last_seq.clear();
    }

    /// Bytes waiting for the rest of their frame.
    pub fn buffered(&self) -> usize {
        self.buf.len()
    }

    /// The next frame or stream error, or `None` when more bytes are needed.
    pub fn next_frame(&mut self) -> Option<Result<Frame, DecodeError>> {
        // Find the sync pair; bytes before it are garbage. Keep a trailing SYNC0 (it may start a frame).
        let mut skipped = 0;
        while !self.buf.is_empty() {
            if self.buf[0] == SYNC0 && (self.buf.len() < 2 || self.buf[1] == SYNC1) {
                break;
            }
            self.buf.pop_front();
            skipped += 1;
        }
        self.stats.garbage_bytes += skipped;
        if self.buf.len() < HEADER_LEN {
            return None;
        }
        let len = self.buf[2];
        if len as usize > MAX_PAYLOAD {
            self.stats.corrupt += 1;
            self.buf.pop_front();
            return Some(Err(DecodeError::Length(len)));
        }
        let total = HEADER_LEN + len as usize + CRC_LEN;
        if self.buf.len() < total {
            return None;
        }
        let frame: Vec<u8> = self.buf.iter().take(total).copied().collect();
        let kind_code = frame[3];
        let seq = u16::from_le_bytes([frame[4], frame[5]]);
        let computed = crc16_ccitt_false(&frame[2..total - CRC_LEN]);
        let got = u16::from_le_bytes([frame[total - 2], frame[total - 1]]);
        if computed != got {
            self.stats.corrupt += 1;
            // Only the first sync byte goes: a real frame may start inside this false one.
            self.buf.pop_front();
            return Some(Err(DecodeError::Crc {
                kind: kind_code,
                seq,
                got,
                computed,
            }));
        }
        self.buf.drain(..total);
        self.count_sequence(seq, kind_code);
        Some(
            match Message::parse(kind_code, &frame[HEADER_LEN..total - CRC_LEN]) {
                Ok(message) => {
                    self.stats.frames += 1;
                    Ok(Frame { seq, message })
                }
                Err(source) => {
                    self.stats.malformed += 1;
                    Err(DecodeError::Payload { seq, source })
                }
            },
        )
    }

    fn count_sequence(&mut self, seq: u16, kind_code: u8) {
        // A Version frame answers a Hello, possibly from a board that just rebooted and restarted its count.
        if kind_code == kind::VERSION {
            self.last_seq.clear();
        } else if let Some(&last) = self.last_seq.get(&kind_code) {
            let gap = seq.wrapping_sub(last).wrapping_sub(1);
            // A "gap" of more than half the range is a repeat or reordering, not 60000 lost frames.
            if gap < 0x8000 {
                self.stats.dropped += gap as u64;
            }
        }
        self.last_seq.insert(kind_code, seq);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_check_value() {
        assert_eq!(crc16_ccitt_false(b"123456789"), 0x29B1);
    }

    #[test]
    fn decoder_counts_gaps_and_survives_wrap() {
        let mut d = Decoder::new();
        for seq in [65534u16, 65535, 0, 3] {
            d.push(&encode(seq, &Message::HostHeartbeat));
        }
        let mut n = 0;
        while let Some(r) = d.next_frame() {
            r.unwrap();
            n += 1;
        }
        assert_eq!(n, 4);
        assert_eq!(d.stats().dropped, 2);
    }

    #[test]
    fn sequences_are_counted_per_frame_type() {
        let mut d = Decoder::new();
        for (seq, m) in [
            (0, Message::HostHeartbeat),
            (0, Message::SetRate { hz: 1 }),
            (1, Message::HostHeartbeat),
        ] {
            d.push(&encode(seq, &m));
        }
        while let Some(r) = d.next_frame() {
            r.unwrap();
        }
        assert_eq!(d.stats().dropped, 0);
    }

    #[test]
    fn oversize_length_is_corrupt_and_skipped() {
        let mut d = Decoder::new();
        let mut bytes = vec![SYNC0, SYNC1, 200, 0x90, 0, 0];
        bytes.extend(encode(1, &Message::SetRate { hz: 50 }));
        d.push(&bytes);
        assert!(matches!(d.next_frame(), Some(Err(DecodeError::Length(200)))));
        assert_eq!(
            d.next_frame(),
            Some(Ok(Frame {
                seq: 1,
                message: Message::SetRate { hz: 50 }
            }))
        );
        assert_eq!(d.stats().corrupt, 1);
        assert_eq!(d.stats().garbage_bytes, 5);
    }
}
