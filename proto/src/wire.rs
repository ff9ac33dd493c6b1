//! The one path between messages and bytes.
//!
//! Every message type implements [`WireMessage`]: a schema name, an encoding string, a QoS
//! class, a size limit, and `encode`/`decode`. `decode` is the only way bytes become a message
//! anywhere in taco, and it checks, in order: encoding, size, syntax, invariants. Encoding
//! refuses what decoding would refuse, so a taco producer never puts a payload that its own
//! consumers would drop.
//!
//! Formats (DESIGN.md §4): JSON for state and events (a JSON Schema generated from the Rust
//! type), Foxglove protobuf for images and calibration, CBOR for the policy request/reply that
//! carries raw image bytes.

use std::borrow::Cow;
use std::fmt;

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::error::{DecodeError, EncodeError, FormatError};
use crate::validate::Validate;

/// The serialization of a message on the wire and in MCAP.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Format {
    Json,
    Protobuf,
    Cbor,
}

impl Format {
    /// MIME part of the Zenoh encoding string.
    pub const fn mime(self) -> &'static str {
        match self {
            Format::Json => "application/json",
            Format::Protobuf => "application/protobuf",
            Format::Cbor => "application/cbor",
        }
    }

    /// MCAP channel `message_encoding` (MCAP well-known names).
    pub const fn mcap_message_encoding(self) -> &'static str {
        match self {
            Format::Json => "json",
            Format::Protobuf => "protobuf",
            Format::Cbor => "cbor",
        }
    }
}

/// How a stream should be carried. The bus maps each class to Zenoh priority, congestion
/// control and express; proto only names the intent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Qos {
    /// Commands to the robot and controller input: newest wins, lowest latency.
    Control,
    /// Robot state: high priority, never queued behind images.
    State,
    /// Camera streams: dropped under congestion, never block the producer.
    Stream,
    /// Periodic status for dashboards: low priority, droppable.
    Status,
    /// Must arrive: events, dataset bytes, checkpoints, requests and replies.
    Reliable,
}

/// A message schema as MCAP and Foxglove want it: name, schema encoding, schema bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Schema {
    /// e.g. `taco.RobotState` or `foxglove.RawImage`.
    pub name: &'static str,
    /// `jsonschema` or `protobuf` (a FileDescriptorSet).
    pub encoding: &'static str,
    pub data: Cow<'static, [u8]>,
}

/// A message that travels on the bus and lands in MCAP.
pub trait WireMessage: Sized + Send + Sync + fmt::Debug + 'static {
    /// Schema name, e.g. `taco.RobotState`.
    const NAME: &'static str;
    /// Zenoh encoding string, `<mime>;<NAME>`.
    const ENCODING: &'static str;
    const FORMAT: Format;
    const QOS: Qos;
    /// Largest payload accepted, in bytes; bigger ones are refused before parsing.
    const MAX_BYTES: usize;

    /// Serializes after checking the invariants.
    fn encode(&self) -> Result<Vec<u8>, EncodeError>;
    /// Parses and checks the invariants; never panics.
    fn decode(bytes: &[u8]) -> Result<Self, DecodeError>;
    /// The schema record for MCAP.
    fn schema() -> Schema;
}

/// Decodes `bytes` as `M`, first checking that `encoding` names `M`.
pub fn decode<M: WireMessage>(encoding: &str, bytes: &[u8]) -> Result<M, DecodeError> {
    if encoding != M::ENCODING {
        return Err(DecodeError::WrongEncoding {
            expected: M::ENCODING,
            actual: encoding.into(),
        });
    }
    M::decode(bytes)
}

/// Size checks shared by every format.
pub(crate) fn check_size(schema: &'static str, len: usize, max: usize) -> Result<(), DecodeError> {
    if len == 0 {
        return Err(DecodeError::Empty { schema });
    }
    if len > max {
        return Err(DecodeError::Oversized { schema, len, max });
    }
    Ok(())
}

fn invalid_for_encode(schema: &'static str, v: &impl Validate) -> Result<(), EncodeError> {
    v.validate()
        .map_err(|source| EncodeError::Invalid { schema, source })
}

fn check_encoded(schema: &'static str, bytes: Vec<u8>, max: usize) -> Result<Vec<u8>, EncodeError> {
    if bytes.len() > max {
        return Err(EncodeError::Oversized {
            schema,
            len: bytes.len(),
            max,
        });
    }
    Ok(bytes)
}

pub(crate) fn json_encode<T: Serialize + Validate>(
    schema: &'static str,
    max: usize,
    msg: &T,
) -> Result<Vec<u8>, EncodeError> {
    invalid_for_encode(schema, msg)?;
    let bytes = serde_json::to_vec(msg).map_err(|e| EncodeError::Serialize {
        schema,
        source: e.into(),
    })?;
    check_encoded(schema, bytes, max)
}

pub(crate) fn json_decode<T: DeserializeOwned + Validate>(
    schema: &'static str,
    max: usize,
    bytes: &[u8],
) -> Result<T, DecodeError> {
    check_size(schema, bytes.len(), max)?;
    let msg: T = serde_json::from_slice(bytes).map_err(|e| {
        if e.is_eof() {
            DecodeError::Truncated {
                schema,
                len: bytes.len(),
                source: e.into(),
            }
        } else {
            DecodeError::Malformed {
                schema,
                source: e.into(),
            }
        }
    })?;
    msg.validate()
        .map_err(|source| DecodeError::Invalid { schema, source })?;
    Ok(msg)
}

pub(crate) fn cbor_encode<T: Serialize + Validate>(
    schema: &'static str,
    max: usize,
    msg: &T,
) -> Result<Vec<u8>, EncodeError> {
    invalid_for_encode(schema, msg)?;
    let mut bytes = Vec::new();
    ciborium::into_writer(msg, &mut bytes).map_err(|e| EncodeError::Serialize {
        schema,
        source: e.into(),
    })?;
    check_encoded(schema, bytes, max)
}

pub(crate) fn cbor_decode<T: DeserializeOwned + Validate>(
    schema: &'static str,
    max: usize,
    bytes: &[u8],
) -> Result<T, DecodeError> {
    use ciborium::de::Error as E;
    check_size(schema, bytes.len(), max)?;
    let mut reader = bytes;
    let msg: T = ciborium::from_reader(&mut reader).map_err(|e| match e {
        E::Io(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => DecodeError::Truncated {
            schema,
            len: bytes.len(),
            source: io.into(),
        },
        other => DecodeError::Malformed {
            schema,
            source: other.into(),
        },
    })?;
    if !reader.is_empty() {
        return Err(DecodeError::Malformed {
            schema,
            source: FormatError::TrailingBytes(reader.len()),
        });
    }
    msg.validate()
        .map_err(|source| DecodeError::Invalid { schema, source })?;
    Ok(msg)
}

pub(crate) fn protobuf_encode<T: prost::Message + Validate>(
    schema: &'static str,
    max: usize,
    msg: &T,
) -> Result<Vec<u8>, EncodeError> {
    invalid_for_encode(schema, msg)?;
    check_encoded(schema, msg.encode_to_vec(), max)
}

pub(crate) fn protobuf_decode<T: prost::Message + Default + Validate>(
    schema: &'static str,
    max: usize,
    bytes: &[u8],
) -> Result<T, DecodeError> {
    check_size(schema, bytes.len(), max)?;
    let msg = T::decode(bytes).map_err(|e| {
        let reason = e.to_string();
        // prost reports a field cut short as a buffer underflow or an unexpected end.
        if reason.contains("underflow") || reason.contains("unexpected end") {
            DecodeError::Truncated {
                schema,
                len: bytes.len(),
                source: e.into(),
            }
        } else {
            DecodeError::Malformed {
                schema,
                source: e.into(),
            }
        }
    })?;
    msg.validate()
        .map_err(|source| DecodeError::Invalid { schema, source })?;
    Ok(msg)
}

/// The JSON Schema of `T`, as bytes for an MCAP schema record.
pub(crate) fn json_schema_bytes<T: schemars::JsonSchema>() -> Cow<'static, [u8]> {
    let schema = schemars::schema_for!(T);
    // A generated schema always serializes; an empty object would still be a valid schema.
    Cow::Owned(serde_json::to_vec(&schema).unwrap_or_else(|_| b"{}".to_vec()))
}

/// Implements [`WireMessage`] for a serde type in JSON or CBOR.
macro_rules! serde_message {
    ($ty:ty, $name:literal, Json, $qos:ident, $max:expr) => {
        $crate::wire::serde_message!(@impl $ty, $name, "application/json;", Json, json_encode, json_decode, $qos, $max);
    };
    ($ty:ty, $name:literal, Cbor, $qos:ident, $max:expr) => {
        $crate::wire::serde_message!(@impl $ty, $name, "application/cbor;", Cbor, cbor_encode, cbor_decode, $qos, $max);
    };
    (@impl $ty:ty, $name:literal, $mime:literal, $fmt:ident, $enc:ident, $dec:ident, $qos:ident, $max:expr) => {
        impl $crate::wire::WireMessage for $ty {
            const NAME: &'static str = $name;
            const ENCODING: &'static str = concat!($mime, $name);
            const FORMAT: $crate::wire::Format = $crate::wire::Format::$fmt;
            const QOS: $crate::wire::Qos = $crate::wire::Qos::$qos;
            const MAX_BYTES: usize = $max;

            fn encode(&self) -> Result<Vec<u8>, $crate::EncodeError> {
                $crate::wire::$enc(Self::NAME, Self::MAX_BYTES, self)
            }

            fn decode(bytes: &[u8]) -> Result<Self, $crate::DecodeError> {
                $crate::wire::$dec(Self::NAME, Self::MAX_BYTES, bytes)
            }

            fn schema() -> $crate::wire::Schema {
                $crate::wire::Schema {
                    name: $name,
                    encoding: "jsonschema",
                    data: $crate::wire::json_schema_bytes::<$ty>(),
                }
            }
        }
    };
}
pub(crate) use serde_message;
