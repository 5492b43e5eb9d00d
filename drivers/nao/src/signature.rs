//! qi type signatures: the strings (`(mmf)`, `[f]`, `{sm}` ...) that say how a value is laid out on the
//! wire. Parsed into a [`Sig`] tree that drives the codec in [`crate::value`].

use std::fmt;

/// Deepest nesting a signature may have. Real signatures nest a few levels (the metaObject's own is 4);
/// the cap keeps a hostile signature from overflowing the stack of the recursive codec.
pub const MAX_SIGNATURE_DEPTH: usize = 32;

/// One qi type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Sig {
    Void,
    Bool,
    Int8,
    UInt8,
    Int16,
    UInt16,
    Int32,
    UInt32,
    Int64,
    UInt64,
    Float,
    Double,
    String,
    Raw,
    Object,
    /// `m`: a signature string followed by a value of that signature.
    Dynamic,
    /// `+T`: a bool, then the value when the bool is true.
    Optional(Box<Sig>),
    /// `[T]`: a u32 count, then the elements.
    List(Box<Sig>),
    /// `{KV}`: a u32 count, then key, value pairs.
    Map(Box<Sig>, Box<Sig>),
    /// `(T...)`, with the struct annotation `<Name,field,...>` kept verbatim (it is not on the wire).
    Tuple(Vec<Sig>, Option<String>),
    /// `#T`: variable arguments, laid out as a list of T.
    VarArgs(Box<Sig>),
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("bad signature {signature:?} at character {at}: {reason}")]
pub struct SignatureError {
    pub signature: String,
    pub at: usize,
    pub reason: String,
}

impl Sig {
    /// Parse one complete signature (nothing may follow it).
    pub fn parse(text: &str) -> Result<Sig, SignatureError> {
        let mut p = Parser {
            text,
            bytes: text.as_bytes(),
            pos: 0,
        };
        let sig = p.one(0)?;
        if p.pos != p.bytes.len() {
            return Err(p.error("unexpected characters after the signature"));
        }
        Ok(sig)
    }

    /// Smallest number of bytes a value of this type takes on the wire. Used to refuse list counts that
    /// the remaining bytes cannot hold, before allocating anything.
    pub fn min_wire_size(&self) -> usize {
        match self {
            Sig::Void => 0,
            Sig::Bool | Sig::Int8 | Sig::UInt8 | Sig::Optional(_) => 1,
            Sig::Int16 | Sig::UInt16 => 2,
            Sig::Int32 | Sig::UInt32 | Sig::Float => 4,
            Sig::Int64 | Sig::UInt64 | Sig::Double => 8,
            Sig::String | Sig::Raw | Sig::List(_) | Sig::Map(..) | Sig::VarArgs(_) => 4,
            // A dynamic value carries at least its signature's length.
            Sig::Dynamic => 4,
            // An object carries at least its metaObject's two maps and its ids; 4 is a safe lower bound.
            Sig::Object => 4,
            Sig::Tuple(fields, _) => fields.iter().map(Sig::min_wire_size).sum(),
        }
    }
}

struct Parser<'a> {
    text: &'a str,
    bytes: &'a [u8],
    pos: usize,
}

impl Parser<'_> {
    fn error(&self, reason: &str) -> SignatureError {
        SignatureError {
            signature: self.text.to_string(),
            at: self.pos,
            reason: reason.to_string(),
        }
    }

    fn one(&mut self, depth: usize) -> Result<Sig, SignatureError> {
        if depth > MAX_SIGNATURE_DEPTH {
            return Err(self.error("nested too deeply"));
        }
        let Some(&c) = self.bytes.get(self.pos) else {
            return Err(self.error("ends where a type was expected"));
        };
        self.pos += 1;
        let sig = match c {
            b'v' => Sig::Void,
            b'b' => Sig::Bool,
            b'c' => Sig::Int8,
            b'C' => Sig::UInt8,
            b'w' => Sig::Int16,
            b'W' => Sig::UInt16,
            b'i' => Sig::Int32,
            b'I' => Sig::UInt32,
            b'l' => Sig::Int64,
            b'L' => Sig::UInt64,
            b'f' => Sig::Float,
            b'd' => Sig::Double,
            b's' => Sig::String,
            b'r' => Sig::Raw,
            b'o' => Sig::Object,
            b'm' => Sig::Dynamic,
            b'+' => Sig::Optional(Box::new(self.one(depth + 1)?)),
            b'#' => Sig::VarArgs(Box::new(self.one(depth + 1)?)),
            b'[' => {
                let element = self.one(depth + 1)?;
                self.expect(b']')?;
                Sig::List(Box::new(element))
            }
            b'{' => {
                let key = self.one(depth + 1)?;
                let value = self.one(depth + 1)?;
                self.expect(b'}')?;
                Sig::Map(Box::new(key), Box::new(value))
            }
            b'(' => {
                let mut fields = Vec::new();
                while self.bytes.get(self.pos) != Some(&b')') {
                    fields.push(self.one(depth + 1)?);
                }
                self.pos += 1;
                let annotation = self.annotation()?;
                Sig::Tuple(fields, annotation)
            }
            _ => {
                self.pos -= 1;
                return Err(self.error(&format!("unknown type character {:?}", c as char)));
            }
        };
        Ok(sig)
    }

    fn expect(&mut self, c: u8) -> Result<(), SignatureError> {
        if self.bytes.get(self.pos) == Some(&c) {
            self.pos += 1;
            Ok(())
        } else {
            Err(self.error(&format!("expected {:?}", c as char)))
        }
    }

    /// `<Name,field,...>` after a tuple: kept as text. Annotations may nest (`<A,<B>>` is not seen from
    /// libqi, but counting brackets costs nothing).
    fn annotation(&mut self) -> Result<Option<String>, SignatureError> {
        if self.bytes.get(self.pos) != Some(&b'<') {
            return Ok(None);
        }
        let start = self.pos;
        let mut level = 0usize;
        while let Some(&c) = self.bytes.get(self.pos) {
            self.pos += 1;
            match c {
                b'<' => level += 1,
                b'>' => {
                    level -= 1;
                    if level == 0 {
                        return Ok(Some(self.text[start..self.pos].to_string()));
                    }
                }
                _ => {}
            }
        }
        Err(self.error("struct annotation `<...>` is not closed"))
    }
}

impl fmt::Display for Sig {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Sig::Void => f.write_str("v"),
            Sig::Bool => f.write_str("b"),
            Sig::Int8 => f.write_str("c"),
            Sig::UInt8 => f.write_str("C"),
            Sig::Int16 => f.write_str("w"),
            Sig::UInt16 => f.write_str("W"),
            Sig::Int32 => f.write_str("i"),
            Sig::UInt32 => f.write_str("I"),
            Sig::Int64 => f.write_str("l"),
            Sig::UInt64 => f.write_str("L"),
            Sig::Float => f.write_str("f"),
            Sig::Double => f.write_str("d"),
            Sig::String => f.write_str("s"),
            Sig::Raw => f.write_str("r"),
            Sig::Object => f.write_str("o"),
            Sig::Dynamic => f.write_str("m"),
            Sig::Optional(t) => write!(f, "+{t}"),
            Sig::VarArgs(t) => write!(f, "#{t}"),
            Sig::List(t) => write!(f, "[{t}]"),
            Sig::Map(k, v) => write!(f, "{{{k}{v}}}"),
            Sig::Tuple(fields, annotation) => {
                f.write_str("(")?;
                for t in fields {
                    write!(f, "{t}")?;
                }
                f.write_str(")")?;
                if let Some(a) = annotation {
                    f.write_str(a)?;
                }
                Ok(())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metaobject_signature_round_trips() {
        let text =
            "({I(Issss[(ss)<MetaMethodParameter,name,description>]s)<MetaMethod,uid,returnSignature,name,\
parametersSignature,description,parameters,returnDescription>}{I(Iss)<MetaSignal,uid,name,signature>}\
{I(Iss)<MetaProperty,uid,name,signature>}s)<MetaObject,methods,signals,properties,description>";
        let sig = Sig::parse(text).unwrap();
        assert_eq!(sig.to_string(), text);
        let Sig::Tuple(fields, Some(a)) = &sig else {
            panic!("not an annotated tuple: {sig:?}")
        };
        assert_eq!(fields.len(), 4);
        assert!(a.starts_with("<MetaObject,"));
    }

    #[test]
    fn every_primitive_and_container_parses() {
        for text in [
            "v",
            "b",
            "cCwWiIlLfdsrom",
            "+s",
            "#m",
            "[f]",
            "{sm}",
            "(mmf)",
            "[(sIsI[s]ss)<X,a>]",
        ] {
            // A bare run of primitives is not one signature; wrap it in a tuple.
            let t = if text.len() > 1 && !text.starts_with(['+', '#', '[', '{', '(']) {
                format!("({text})")
            } else {
                text.to_string()
            };
            assert_eq!(Sig::parse(&t).unwrap().to_string(), t);
        }
    }

    #[test]
    fn errors_name_the_place() {
        let e = Sig::parse("(mmx)").unwrap_err();
        assert_eq!(e.at, 3);
        assert!(e.to_string().contains("'x'"), "{e}");
        assert!(Sig::parse("[f").is_err());
        assert!(Sig::parse("ff").is_err());
        assert!(Sig::parse("(s)<Open").is_err());
        assert!(Sig::parse(&"[".repeat(100)).unwrap_err().reason.contains("deep"));
    }
}
