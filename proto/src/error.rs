//! Errors of the wire layer. Every failure to turn bytes into a message is one typed
//! [`DecodeError`]; nothing in this crate panics on input.

use std::fmt;

/// A field that fails a message's invariants (non-finite number, inconsistent sizes…).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Invalid {
    /// Dotted path of the offending field, e.g. `base_from_tcp.pos_m`.
    pub field: String,
    /// What is wrong with it.
    pub reason: String,
}

impl Invalid {
    pub fn new(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// The same error, one level deeper: `prefix.field`.
    #[must_use]
    pub fn within(mut self, prefix: &str) -> Self {
        self.field = format!("{prefix}.{}", self.field);
        self
    }
}

impl fmt::Display for Invalid {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "field `{}` {}", self.field, self.reason)
    }
}

impl std::error::Error for Invalid {}

/// Why a payload could not be decoded into a message.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DecodeError {
    #[error("expected encoding `{expected}`, got `{actual}`")]
    WrongEncoding {
        expected: &'static str,
        actual: String,
    },
    #[error("unknown encoding `{0}`: not a taco or foxglove message")]
    UnknownEncoding(String),
    #[error("empty {schema} payload")]
    Empty { schema: &'static str },
    #[error("{schema} payload of {len} bytes exceeds the limit of {max} bytes")]
    Oversized {
        schema: &'static str,
        len: usize,
        max: usize,
    },
    #[error("truncated {schema} payload ({len} bytes): {source}")]
    Truncated {
        schema: &'static str,
        len: usize,
        #[source]
        source: FormatError,
    },
    #[error("malformed {schema} payload: {source}")]
    Malformed {
        schema: &'static str,
        #[source]
        source: FormatError,
    },
    #[error("invalid {schema}: {source}")]
    Invalid {
        schema: &'static str,
        #[source]
        source: Invalid,
    },
}

/// Why a message could not be encoded: the wire never carries a message that would not decode.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EncodeError {
    #[error("refusing to encode invalid {schema}: {source}")]
    Invalid {
        schema: &'static str,
        #[source]
        source: Invalid,
    },
    #[error("encoded {schema} is {len} bytes, over the limit of {max} bytes")]
    Oversized {
        schema: &'static str,
        len: usize,
        max: usize,
    },
    #[error("could not serialize {schema}: {source}")]
    Serialize {
        schema: &'static str,
        #[source]
        source: FormatError,
    },
}

/// What the serialization library of a message's format reported, kept as its own error; it
/// shows as that error does.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FormatError {
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    #[error(transparent)]
    CborDecode(#[from] ciborium::de::Error<std::io::Error>),
    #[error(transparent)]
    CborEncode(#[from] ciborium::ser::Error<std::io::Error>),
    /// The reader gave out before the message ended (CBOR reports a cut payload this way).
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Protobuf(#[from] prost::DecodeError),
    /// The message parsed, but bytes are left after it.
    #[error("{0} trailing bytes after the message")]
    TrailingBytes(usize),
}

/// An id that cannot be used as a key-expression segment.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid {kind} id {id:?}: {reason}")]
pub struct KeyError {
    pub kind: &'static str,
    pub id: String,
    pub reason: &'static str,
}
