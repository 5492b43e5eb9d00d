//! The qi message: a 28-byte header (magic big-endian, the rest little-endian) and a payload.

use std::io::{self, Read};

pub const MAGIC: u32 = 0x42de_ad42;
pub const HEADER_LEN: usize = 28;
/// Largest payload accepted from the network. The biggest message softgrasp meets is a metaObject reply
/// (a few kB; a full robot ALMotion's is ~100 kB); a size field past this is a broken or hostile stream.
pub const MAX_PAYLOAD: u32 = 16 * 1024 * 1024;

/// Header flag: the payload is a dynamic value (signature + value) instead of the method's own type.
pub const FLAG_DYNAMIC_PAYLOAD: u8 = 0x01;
/// Header flag: a call carries its expected return signature after the arguments.
pub const FLAG_RETURN_TYPE: u8 = 0x02;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MessageType {
    Call,
    Reply,
    Error,
    Post,
    Event,
    Capability,
    Cancel,
    Canceled,
    /// A type this client does not know; kept so the stream stays in step.
    Other(u8),
}

impl MessageType {
    pub fn from_u8(b: u8) -> MessageType {
        match b {
            1 => MessageType::Call,
            2 => MessageType::Reply,
            3 => MessageType::Error,
            4 => MessageType::Post,
            5 => MessageType::Event,
            6 => MessageType::Capability,
            7 => MessageType::Cancel,
            8 => MessageType::Canceled,
            other => MessageType::Other(other),
        }
    }
    pub fn to_u8(self) -> u8 {
        match self {
            MessageType::Call => 1,
            MessageType::Reply => 2,
            MessageType::Error => 3,
            MessageType::Post => 4,
            MessageType::Event => 5,
            MessageType::Capability => 6,
            MessageType::Cancel => 7,
            MessageType::Canceled => 8,
            MessageType::Other(b) => b,
        }
    }
}

/// Where a message goes: service, object, action (method, signal or property id).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Address {
    pub service: u32,
    pub object: u32,
    pub action: u32,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Header {
    pub id: u32,
    pub size: u32,
    pub version: u16,
    pub kind: MessageType,
    pub flags: u8,
    pub address: Address,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Message {
    pub id: u32,
    pub version: u16,
    pub kind: MessageType,
    pub flags: u8,
    pub address: Address,
    pub payload: Vec<u8>,
}

#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    #[error("bad magic {found:#010x} (expected 0x42dead42): not a qi stream, or out of step")]
    BadMagic { found: u32 },
    #[error("payload of {size} bytes announced; the limit is {MAX_PAYLOAD}")]
    TooLarge { size: u32 },
    #[error("{0}")]
    Io(#[from] io::Error),
}

impl Header {
    /// Parse and check the 28 header bytes.
    pub fn parse(b: &[u8; HEADER_LEN]) -> Result<Header, FrameError> {
        let u32le = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        let magic = u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
        if magic != MAGIC {
            return Err(FrameError::BadMagic { found: magic });
        }
        let size = u32le(8);
        if size > MAX_PAYLOAD {
            return Err(FrameError::TooLarge { size });
        }
        Ok(Header {
            id: u32le(4),
            size,
            version: u16::from_le_bytes([b[12], b[13]]),
            kind: MessageType::from_u8(b[14]),
            flags: b[15],
            address: Address {
                service: u32le(16),
                object: u32le(20),
                action: u32le(24),
            },
        })
    }
}

impl Message {
    pub fn new(id: u32, kind: MessageType, address: Address, payload: Vec<u8>) -> Message {
        Message {
            id,
            version: 0,
            kind,
            flags: 0,
            address,
            payload,
        }
    }

    /// Header and payload, as on the wire. `None` when the payload does not fit a u32 size.
    pub fn to_bytes(&self) -> Option<Vec<u8>> {
        let size = u32::try_from(self.payload.len()).ok()?;
        let mut out = Vec::with_capacity(HEADER_LEN + self.payload.len());
        out.extend_from_slice(&MAGIC.to_be_bytes());
        out.extend_from_slice(&self.id.to_le_bytes());
        out.extend_from_slice(&size.to_le_bytes());
        out.extend_from_slice(&self.version.to_le_bytes());
        out.push(self.kind.to_u8());
        out.push(self.flags);
        out.extend_from_slice(&self.address.service.to_le_bytes());
        out.extend_from_slice(&self.address.object.to_le_bytes());
        out.extend_from_slice(&self.address.action.to_le_bytes());
        out.extend_from_slice(&self.payload);
        Some(out)
    }

    /// Parse one whole message from a byte slice (a capture); the slice must hold exactly one.
    pub fn from_bytes(bytes: &[u8]) -> Result<Message, FrameError> {
        let mut r = bytes;
        let m = Message::read_from(&mut r)?;
        if !r.is_empty() {
            return Err(FrameError::Io(io::Error::new(
                io::ErrorKind::InvalidData,
                format!("{} bytes after the message", r.len()),
            )));
        }
        Ok(m)
    }

    /// Read one message. The payload buffer is allocated only after the size passed the cap, and is
    /// filled by `read_exact`, so a lying size costs at most [`MAX_PAYLOAD`] bytes.
    pub fn read_from(r: &mut impl Read) -> Result<Message, FrameError> {
        let mut hb = [0u8; HEADER_LEN];
        r.read_exact(&mut hb)?;
        let h = Header::parse(&hb)?;
        let mut payload = vec![0u8; h.size as usize];
        r.read_exact(&mut payload)?;
        Ok(Message {
            id: h.id,
            version: h.version,
            kind: h.kind,
            flags: h.flags,
            address: h.address,
            payload,
        })
    }
}
