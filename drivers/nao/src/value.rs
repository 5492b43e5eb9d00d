//! qi values and their wire form, driven by a [`Sig`]: little-endian primitives, u32 lengths and counts,
//! tuples as their fields in order, dynamic values as a signature string followed by the value.
//!
//! The decoder reads untrusted bytes from the network: every length and count is checked against the
//! bytes that remain before anything is allocated, and nesting is capped, so no input can make it panic,
//! allocate without bound or overflow the stack.

use crate::signature::{Sig, SignatureError};

/// Most dynamic values nested inside one another (each carries its own signature, so the signature depth
/// cap alone does not bound the recursion).
pub const MAX_DYNAMIC_DEPTH: usize = 16;
/// Most elements a list or map of zero-sized elements (`[v]`, `[()]`) may claim: nothing on the wire
/// bounds those counts, and no real message has them.
pub const MAX_ZERO_SIZED_ELEMENTS: usize = 1024;

#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Void,
    Bool(bool),
    Int8(i8),
    UInt8(u8),
    Int16(i16),
    UInt16(u16),
    Int32(i32),
    UInt32(u32),
    Int64(i64),
    UInt64(u64),
    Float(f32),
    Double(f64),
    /// qi strings are bytes; NAOqi's are UTF-8. A string that is not UTF-8 (ServiceInfo's objectUid is a
    /// binary SHA-1) decodes as [`Value::Raw`] so that its bytes survive.
    String(String),
    Raw(Vec<u8>),
    Dynamic(Sig, Box<Value>),
    Optional(Option<Box<Value>>),
    List(Vec<Value>),
    Map(Vec<(Value, Value)>),
    Tuple(Vec<Value>),
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("{what}: needs {needed} bytes at offset {offset}, only {left} left")]
    Truncated {
        what: String,
        offset: usize,
        needed: usize,
        left: usize,
    },
    #[error("{what} at offset {offset}: count {count} cannot fit in the {left} bytes left")]
    CountTooLarge {
        what: String,
        offset: usize,
        count: u64,
        left: usize,
    },
    #[error("dynamic value at offset {offset}: {0}", offset = .1)]
    BadSignature(SignatureError, usize),
    #[error("value at offset {offset}: dynamic values nested deeper than {MAX_DYNAMIC_DEPTH}")]
    TooDeep { offset: usize },
    #[error("value at offset {offset}: {what} values are not supported by this client")]
    Unsupported { what: &'static str, offset: usize },
    #[error("{what}: {extra} bytes left over after the value")]
    TrailingBytes { what: String, extra: usize },
    #[error("bool at offset {offset} is {byte}, not 0 or 1")]
    BadBool { offset: usize, byte: u8 },
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("cannot encode {value} as `{sig}`")]
pub struct EncodeError {
    pub sig: String,
    pub value: String,
}

/// Decode one value of `sig` that must fill `bytes` exactly.
pub fn decode_all(sig: &Sig, bytes: &[u8], what: &str) -> Result<Value, DecodeError> {
    let mut r = Reader { bytes, pos: 0 };
    let v = r.value(sig, 0)?;
    if r.pos != bytes.len() {
        return Err(DecodeError::TrailingBytes {
            what: what.to_string(),
            extra: bytes.len() - r.pos,
        });
    }
    Ok(v)
}

/// Decode one value of `sig` from the front of `bytes`; returns it and the bytes it used.
pub fn decode_prefix(sig: &Sig, bytes: &[u8]) -> Result<(Value, usize), DecodeError> {
    let mut r = Reader { bytes, pos: 0 };
    let v = r.value(sig, 0)?;
    Ok((v, r.pos))
}

struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn left(&self) -> usize {
        self.bytes.len() - self.pos
    }

    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], DecodeError> {
        if n > self.left() {
            return Err(DecodeError::Truncated {
                what: what.to_string(),
                offset: self.pos,
                needed: n,
                left: self.left(),
            });
        }
        let s = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn array<const N: usize>(&mut self, what: &str) -> Result<[u8; N], DecodeError> {
        let mut out = [0u8; N];
        out.copy_from_slice(self.take(N, what)?);
        Ok(out)
    }

    fn u32(&mut self, what: &str) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.array(what)?))
    }

    /// A count of elements each at least `min_size` bytes long, checked against what is left.
    fn count(&mut self, min_size: usize, what: &str) -> Result<usize, DecodeError> {
        let offset = self.pos;
        let count = self.u32(what)? as usize;
        // Zero-sized elements cannot be bounded by the bytes left, so they get a fixed cap.
        let fits = match self.left().checked_div(min_size) {
            Some(per_element) => count <= per_element,
            None => count <= MAX_ZERO_SIZED_ELEMENTS,
        };
        if !fits {
            return Err(DecodeError::CountTooLarge {
                what: what.to_string(),
                offset,
                count: count as u64,
                left: self.left(),
            });
        }
        Ok(count)
    }

    fn bytes_field(&mut self, what: &str) -> Result<&'a [u8], DecodeError> {
        let n = self.count(1, what)?;
        self.take(n, what)
    }

    fn value(&mut self, sig: &Sig, dyn_depth: usize) -> Result<Value, DecodeError> {
        Ok(match sig {
            Sig::Void => Value::Void,
            Sig::Bool => {
                let offset = self.pos;
                match self.array::<1>("bool")?[0] {
                    0 => Value::Bool(false),
                    1 => Value::Bool(true),
                    byte => return Err(DecodeError::BadBool { offset, byte }),
                }
            }
            Sig::Int8 => Value::Int8(i8::from_le_bytes(self.array("int8")?)),
            Sig::UInt8 => Value::UInt8(u8::from_le_bytes(self.array("uint8")?)),
            Sig::Int16 => Value::Int16(i16::from_le_bytes(self.array("int16")?)),
            Sig::UInt16 => Value::UInt16(u16::from_le_bytes(self.array("uint16")?)),
            Sig::Int32 => Value::Int32(i32::from_le_bytes(self.array("int32")?)),
            Sig::UInt32 => Value::UInt32(u32::from_le_bytes(self.array("uint32")?)),
            Sig::Int64 => Value::Int64(i64::from_le_bytes(self.array("int64")?)),
            Sig::UInt64 => Value::UInt64(u64::from_le_bytes(self.array("uint64")?)),
            Sig::Float => Value::Float(f32::from_le_bytes(self.array("float")?)),
            Sig::Double => Value::Double(f64::from_le_bytes(self.array("double")?)),
            Sig::String => {
                let b = self.bytes_field("string")?;
                match std::str::from_utf8(b) {
                    Ok(s) => Value::String(s.to_string()),
                    Err(_) => Value::Raw(b.to_vec()),
                }
            }
            Sig::Raw => Value::Raw(self.bytes_field("raw buffer")?.to_vec()),
            Sig::Object => {
                return Err(DecodeError::Unsupported {
                    what: "object",
                    offset: self.pos,
                })
            }
            Sig::Dynamic => {
                let offset = self.pos;
                if dyn_depth >= MAX_DYNAMIC_DEPTH {
                    return Err(DecodeError::TooDeep { offset });
                }
                let text = self.bytes_field("dynamic value's signature")?;
                let text = String::from_utf8_lossy(text);
                let inner = Sig::parse(&text).map_err(|e| DecodeError::BadSignature(e, offset))?;
                let v = self.value(&inner, dyn_depth + 1)?;
                Value::Dynamic(inner, Box::new(v))
            }
            Sig::Optional(t) => {
                let offset = self.pos;
                match self.array::<1>("optional's flag")?[0] {
                    0 => Value::Optional(None),
                    1 => Value::Optional(Some(Box::new(self.value(t, dyn_depth)?))),
                    byte => return Err(DecodeError::BadBool { offset, byte }),
                }
            }
            Sig::List(t) | Sig::VarArgs(t) => {
                let n = self.count(t.min_wire_size(), "list count")?;
                let mut out = Vec::with_capacity(n);
                for _ in 0..n {
                    out.push(self.value(t, dyn_depth)?);
                }
                Value::List(out)
            }
            Sig::Map(k, v) => {
                let n = self.count(k.min_wire_size() + v.min_wire_size(), "map count")?;
                let mut out = Vec::with_capacity(n);
                for _ in 0..n {
                    let key = self.value(k, dyn_depth)?;
                    let value = self.value(v, dyn_depth)?;
                    out.push((key, value));
                }
                Value::Map(out)
            }
            Sig::Tuple(fields, _) => {
                let mut out = Vec::with_capacity(fields.len());
                for t in fields {
                    out.push(self.value(t, dyn_depth)?);
                }
                Value::Tuple(out)
            }
        })
    }
}

/// Append the wire form of `value` as `sig` to `out`.
pub fn encode(sig: &Sig, value: &Value, out: &mut Vec<u8>) -> Result<(), EncodeError> {
    let mismatch = || EncodeError {
        sig: sig.to_string(),
        value: format!("{value:?}"),
    };
    match (sig, value) {
        (Sig::Void, Value::Void) => {}
        (Sig::Bool, Value::Bool(b)) => out.push(u8::from(*b)),
        (Sig::Int8, Value::Int8(x)) => out.extend_from_slice(&x.to_le_bytes()),
        (Sig::UInt8, Value::UInt8(x)) => out.push(*x),
        (Sig::Int16, Value::Int16(x)) => out.extend_from_slice(&x.to_le_bytes()),
        (Sig::UInt16, Value::UInt16(x)) => out.extend_from_slice(&x.to_le_bytes()),
        (Sig::Int32, Value::Int32(x)) => out.extend_from_slice(&x.to_le_bytes()),
        (Sig::UInt32, Value::UInt32(x)) => out.extend_from_slice(&x.to_le_bytes()),
        (Sig::Int64, Value::Int64(x)) => out.extend_from_slice(&x.to_le_bytes()),
        (Sig::UInt64, Value::UInt64(x)) => out.extend_from_slice(&x.to_le_bytes()),
        (Sig::Float, Value::Float(x)) => out.extend_from_slice(&x.to_le_bytes()),
        (Sig::Double, Value::Double(x)) => out.extend_from_slice(&x.to_le_bytes()),
        (Sig::String, Value::String(s)) => put_bytes(s.as_bytes(), out).ok_or_else(mismatch)?,
        (Sig::Raw | Sig::String, Value::Raw(b)) => put_bytes(b, out).ok_or_else(mismatch)?,
        (Sig::Dynamic, Value::Dynamic(inner, v)) => {
            put_bytes(inner.to_string().as_bytes(), out).ok_or_else(mismatch)?;
            encode(inner, v, out)?;
        }
        (Sig::Optional(_), Value::Optional(None)) => out.push(0),
        (Sig::Optional(t), Value::Optional(Some(v))) => {
            out.push(1);
            encode(t, v, out)?;
        }
        (Sig::List(t) | Sig::VarArgs(t), Value::List(items)) => {
            put_count(items.len(), out).ok_or_else(mismatch)?;
            for v in items {
                encode(t, v, out)?;
            }
        }
        (Sig::Map(k, v), Value::Map(pairs)) => {
            put_count(pairs.len(), out).ok_or_else(mismatch)?;
            for (key, value) in pairs {
                encode(k, key, out)?;
                encode(v, value, out)?;
            }
        }
        (Sig::Tuple(fields, _), Value::Tuple(values)) if fields.len() == values.len() => {
            for (t, v) in fields.iter().zip(values) {
                encode(t, v, out)?;
            }
        }
        _ => return Err(mismatch()),
    }
    Ok(())
}

fn put_count(n: usize, out: &mut Vec<u8>) -> Option<()> {
    out.extend_from_slice(&u32::try_from(n).ok()?.to_le_bytes());
    Some(())
}

fn put_bytes(b: &[u8], out: &mut Vec<u8>) -> Option<()> {
    put_count(b.len(), out)?;
    out.extend_from_slice(b);
    Some(())
}

impl Value {
    /// A string as a dynamic value (how ALMotion takes joint names).
    pub fn dyn_string(s: &str) -> Value {
        Value::Dynamic(Sig::String, Box::new(Value::String(s.to_string())))
    }
    /// A list of strings as a dynamic value `[s]`.
    pub fn dyn_strings<'a>(items: impl IntoIterator<Item = &'a str>) -> Value {
        Value::Dynamic(
            Sig::List(Box::new(Sig::String)),
            Box::new(Value::List(
                items.into_iter().map(|s| Value::String(s.to_string())).collect(),
            )),
        )
    }
    /// A list of f32 as a dynamic value `[f]` (ALMotion's angle and stiffness lists).
    pub fn dyn_floats(items: impl IntoIterator<Item = f32>) -> Value {
        Value::Dynamic(
            Sig::List(Box::new(Sig::Float)),
            Box::new(Value::List(items.into_iter().map(Value::Float).collect())),
        )
    }

    /// Look through dynamic wrappers.
    pub fn undynamic(&self) -> &Value {
        match self {
            Value::Dynamic(_, v) => v.undynamic(),
            v => v,
        }
    }

    pub fn as_str(&self) -> Option<&str> {
        match self.undynamic() {
            Value::String(s) => Some(s),
            _ => None,
        }
    }

    /// Any integer that fits u32.
    pub fn as_u32(&self) -> Option<u32> {
        match *self.undynamic() {
            Value::UInt32(x) => Some(x),
            Value::Int32(x) => u32::try_from(x).ok(),
            Value::UInt64(x) => u32::try_from(x).ok(),
            Value::Int64(x) => u32::try_from(x).ok(),
            Value::UInt8(x) => Some(u32::from(x)),
            Value::UInt16(x) => Some(u32::from(x)),
            Value::Int8(x) => u32::try_from(x).ok(),
            Value::Int16(x) => u32::try_from(x).ok(),
            _ => None,
        }
    }

    /// Any number as f64.
    pub fn as_f64(&self) -> Option<f64> {
        match *self.undynamic() {
            Value::Float(x) => Some(f64::from(x)),
            Value::Double(x) => Some(x),
            Value::Int32(x) => Some(f64::from(x)),
            Value::UInt32(x) => Some(f64::from(x)),
            Value::Int8(x) => Some(f64::from(x)),
            Value::UInt8(x) => Some(f64::from(x)),
            Value::Int16(x) => Some(f64::from(x)),
            Value::UInt16(x) => Some(f64::from(x)),
            // 64-bit integers lose precision above 2^53; fine for what they carry here (states, ids).
            Value::Int64(x) => Some(x as f64),
            Value::UInt64(x) => Some(x as f64),
            _ => None,
        }
    }

    pub fn as_bool(&self) -> Option<bool> {
        match *self.undynamic() {
            Value::Bool(b) => Some(b),
            _ => None,
        }
    }

    pub fn as_list(&self) -> Option<&[Value]> {
        match self.undynamic() {
            Value::List(v) | Value::Tuple(v) => Some(v),
            _ => None,
        }
    }

    pub fn as_map(&self) -> Option<&[(Value, Value)]> {
        match self.undynamic() {
            Value::Map(v) => Some(v),
            _ => None,
        }
    }

    /// The value for a string key of a map.
    pub fn get(&self, key: &str) -> Option<&Value> {
        self.as_map()?
            .iter()
            .find(|(k, _)| k.as_str() == Some(key))
            .map(|(_, v)| v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sig(s: &str) -> Sig {
        Sig::parse(s).unwrap()
    }

    #[test]
    fn reference_set_angles_payload() {
        // From qi-protocol.md: `(sff)` "RShoulderPitch", 0.5, 0.1.
        let v = Value::Tuple(vec![
            Value::String("RShoulderPitch".into()),
            Value::Float(0.5),
            Value::Float(0.1),
        ]);
        let mut out = Vec::new();
        encode(&sig("(sff)"), &v, &mut out).unwrap();
        let mut want = vec![0x0e, 0, 0, 0];
        want.extend_from_slice(b"RShoulderPitch");
        want.extend_from_slice(&[0, 0, 0, 0x3f, 0xcd, 0xcc, 0xcc, 0x3d]);
        assert_eq!(out, want);
        assert_eq!(decode_all(&sig("(sff)"), &out, "t").unwrap(), v);
    }

    #[test]
    fn round_trip_of_every_kind() {
        let s = sig("(bcCwWiIlLfdsr+s+s[m]{sI}(v))");
        let v = Value::Tuple(vec![
            Value::Bool(true),
            Value::Int8(-3),
            Value::UInt8(200),
            Value::Int16(-300),
            Value::UInt16(60000),
            Value::Int32(-70000),
            Value::UInt32(4_000_000_000),
            Value::Int64(-5_000_000_000),
            Value::UInt64(u64::MAX),
            Value::Float(1.5),
            Value::Double(-2.25),
            Value::String("héllo".into()),
            Value::Raw(vec![0, 1, 2, 255]),
            Value::Optional(None),
            Value::Optional(Some(Box::new(Value::String("x".into())))),
            Value::List(vec![Value::dyn_string("RArm"), Value::dyn_floats([0.5, 1.0])]),
            Value::Map(vec![(Value::String("a".into()), Value::UInt32(7))]),
            Value::Tuple(vec![Value::Void]),
        ]);
        let mut out = Vec::new();
        encode(&s, &v, &mut out).unwrap();
        assert_eq!(decode_all(&s, &out, "t").unwrap(), v);
        assert!(decode_all(&s, &out[..out.len() - 1], "t").is_err());
    }

    #[test]
    fn hostile_counts_and_depths_are_refused_before_allocating() {
        // A list claiming 2^32-1 floats in 4 bytes.
        let e = decode_all(&sig("[f]"), &[0xff, 0xff, 0xff, 0xff, 0, 0, 0, 0], "t").unwrap_err();
        assert!(matches!(e, DecodeError::CountTooLarge { .. }), "{e}");
        let e = decode_all(&sig("[v]"), &[0xff, 0xff, 0, 0], "t").unwrap_err();
        assert!(matches!(e, DecodeError::CountTooLarge { .. }), "{e}");
        // A dynamic value of a dynamic value of ... 100 deep.
        let mut bytes = Vec::new();
        for _ in 0..100 {
            bytes.extend_from_slice(&[1, 0, 0, 0, b'm']);
        }
        let e = decode_all(&Sig::Dynamic, &bytes, "t").unwrap_err();
        assert!(matches!(e, DecodeError::TooDeep { .. }), "{e}");
        let e = decode_all(&Sig::Bool, &[2], "t").unwrap_err();
        assert!(e.to_string().contains("not 0 or 1"), "{e}");
    }

    #[test]
    fn encode_refuses_a_value_of_another_shape() {
        let e = encode(
            &sig("(mmf)"),
            &Value::Tuple(vec![Value::Float(1.0)]),
            &mut Vec::new(),
        )
        .unwrap_err();
        assert_eq!(e.sig, "(mmf)");
    }
}
