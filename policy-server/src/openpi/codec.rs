//! msgpack with NumPy arrays, as openpi's client packs them (`openpi_client.msgpack_numpy`): an
//! array is a map `{"__ndarray__": true, "data": <bytes>, "dtype": "<f4", "shape": [..]}` and a
//! NumPy scalar `{"__npgeneric__": true, "data": <value>, "dtype": ".."}`, the keys being
//! msgpack binary strings (Python `bytes`). Nested dicts are flattened to `a/b` keys, the form
//! openpi's own examples use (`observation/image`) either way.

use std::collections::BTreeMap;

use rmpv::Value;

/// Largest message taken or made, bytes.
pub const MAX_MESSAGE_BYTES: usize = 64 << 20;
/// Deepest nesting of dicts taken.
const MAX_DEPTH: usize = 16;

/// A decoded NumPy array: its dtype string, shape and bytes (C order).
#[derive(Debug, Clone, PartialEq)]
pub struct NdArray {
    pub dtype: String,
    pub shape: Vec<usize>,
    pub data: Vec<u8>,
}

/// One value of an observation dict.
#[derive(Debug, Clone, PartialEq)]
pub enum Item {
    Array(NdArray),
    Text(String),
    Number(f64),
    Bool(bool),
    /// Anything else (lists, nil, bytes): kept only to say it is not understood.
    Other(&'static str),
}

/// Why a message is not an observation dict.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CodecError {
    #[error("not msgpack: {0}")]
    Msgpack(String),
    #[error("the message must be a dict (msgpack map), not {0}")]
    NotAMap(&'static str),
    #[error("key {0:?} is not a string")]
    BadKey(String),
    #[error("{key}: {reason}")]
    BadArray { key: String, reason: String },
    #[error("dicts nested deeper than {MAX_DEPTH}")]
    TooDeep,
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Nil => "nil",
        Value::Boolean(_) => "a bool",
        Value::Integer(_) | Value::F32(_) | Value::F64(_) => "a number",
        Value::String(_) => "a string",
        Value::Binary(_) => "bytes",
        Value::Array(_) => "a list",
        Value::Map(_) => "a dict",
        Value::Ext(..) => "an extension type",
    }
}

fn key_text(k: &Value) -> Option<&str> {
    match k {
        Value::String(s) => s.as_str(),
        Value::Binary(b) => std::str::from_utf8(b).ok(),
        _ => None,
    }
}

fn field<'a>(map: &'a [(Value, Value)], name: &str) -> Option<&'a Value> {
    map.iter()
        .find(|(k, _)| key_text(k) == Some(name))
        .map(|(_, v)| v)
}

fn number(v: &Value) -> Option<f64> {
    match v {
        Value::Integer(i) => i.as_f64(),
        Value::F32(f) => Some(f64::from(*f)),
        Value::F64(f) => Some(*f),
        _ => None,
    }
}

/// Bytes per element of a little-endian (or byte-sized) dtype taco reads.
pub fn itemsize(dtype: &str) -> Option<usize> {
    match dtype {
        "|u1" | "|i1" | "|b1" | "u1" | "i1" => Some(1),
        "<u2" | "<i2" | "<f2" => Some(2),
        "<u4" | "<i4" | "<f4" => Some(4),
        "<u8" | "<i8" | "<f8" => Some(8),
        _ => None,
    }
}

fn array(key: &str, map: &[(Value, Value)]) -> Result<NdArray, CodecError> {
    let bad = |reason: String| CodecError::BadArray {
        key: key.to_owned(),
        reason,
    };
    let dtype = field(map, "dtype")
        .and_then(|v| key_text(v))
        .ok_or_else(|| bad("an array without a dtype string".into()))?
        .to_owned();
    let size = itemsize(&dtype).ok_or_else(|| {
        bad(format!(
            "dtype {dtype:?} is not a little-endian integer, float or bool (big-endian and object arrays are refused)"
        ))
    })?;
    let shape = match field(map, "shape") {
        Some(Value::Array(dims)) => dims
            .iter()
            .map(|d| match d {
                Value::Integer(i) => i.as_u64().and_then(|u| usize::try_from(u).ok()),
                _ => None,
            })
            .collect::<Option<Vec<usize>>>()
            .ok_or_else(|| bad("shape must be a list of non-negative integers".into()))?,
        _ => return Err(bad("an array without a shape".into())),
    };
    let data = match field(map, "data") {
        Some(Value::Binary(b)) => b.clone(),
        _ => return Err(bad("an array without its data bytes".into())),
    };
    let elements = shape
        .iter()
        .try_fold(1usize, |n, &d| n.checked_mul(d))
        .ok_or_else(|| bad("shape overflows".into()))?;
    if elements.checked_mul(size) != Some(data.len()) {
        return Err(bad(format!(
            "shape {shape:?} of {dtype} needs {} bytes, the data has {}",
            elements.saturating_mul(size),
            data.len()
        )));
    }
    Ok(NdArray { dtype, shape, data })
}

fn flatten(
    prefix: &str,
    map: &[(Value, Value)],
    depth: usize,
    out: &mut BTreeMap<String, Item>,
) -> Result<(), CodecError> {
    if depth > MAX_DEPTH {
        return Err(CodecError::TooDeep);
    }
    for (k, v) in map {
        let name = key_text(k).ok_or_else(|| CodecError::BadKey(format!("{k}")))?;
        let key = if prefix.is_empty() {
            name.to_owned()
        } else {
            format!("{prefix}/{name}")
        };
        let item = match v {
            Value::Map(inner) if field(inner, "__ndarray__").is_some() => {
                Item::Array(array(&key, inner)?)
            }
            Value::Map(inner) if field(inner, "__npgeneric__").is_some() => {
                match field(inner, "data") {
                    Some(Value::Boolean(b)) => Item::Bool(*b),
                    Some(n) => number(n).map_or(Item::Other("a NumPy scalar"), Item::Number),
                    None => Item::Other("a NumPy scalar"),
                }
            }
            Value::Map(inner) => {
                flatten(&key, inner, depth + 1, out)?;
                continue;
            }
            Value::String(s) => Item::Text(s.as_str().unwrap_or_default().to_owned()),
            Value::Boolean(b) => Item::Bool(*b),
            other => number(other).map_or(Item::Other(kind(other)), Item::Number),
        };
        out.insert(key, item);
    }
    Ok(())
}

/// Decodes a client's message into its flattened dict.
pub fn decode(bytes: &[u8]) -> Result<BTreeMap<String, Item>, CodecError> {
    let mut rd = bytes;
    let value = rmpv::decode::read_value_with_max_depth(&mut rd, 4 * MAX_DEPTH)
        .map_err(|e| CodecError::Msgpack(e.to_string()))?;
    if !rd.is_empty() {
        return Err(CodecError::Msgpack(format!(
            "{} bytes after the first value",
            rd.len()
        )));
    }
    let Value::Map(map) = value else {
        return Err(CodecError::NotAMap(kind(&value)));
    };
    let mut out = BTreeMap::new();
    flatten("", &map, 0, &mut out)?;
    Ok(out)
}

/// A NumPy array as openpi's `pack_array` makes it (and its `unpack_array` rebuilds it).
pub fn array_value(dtype: &str, shape: &[usize], data: Vec<u8>) -> Value {
    Value::Map(vec![
        (Value::Binary(b"__ndarray__".to_vec()), Value::Boolean(true)),
        (Value::Binary(b"data".to_vec()), Value::Binary(data)),
        (Value::Binary(b"dtype".to_vec()), Value::from(dtype)),
        (
            Value::Binary(b"shape".to_vec()),
            Value::Array(shape.iter().map(|&d| Value::from(d as u64)).collect()),
        ),
    ])
}

/// A NumPy array of `f32`.
pub fn f32_array(values: &[f32], shape: &[usize]) -> Value {
    let data: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    array_value("<f4", shape, data)
}

/// A dict with string keys.
pub fn dict(entries: Vec<(&str, Value)>) -> Value {
    Value::Map(
        entries
            .into_iter()
            .map(|(k, v)| (Value::from(k), v))
            .collect(),
    )
}

/// Packs `value` as one message.
pub fn encode(value: &Value) -> Vec<u8> {
    let mut out = Vec::new();
    // Writing into a Vec cannot fail.
    let _ = rmpv::encode::write_value(&mut out, value);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn nd(dtype: &str, shape: &[usize], data: Vec<u8>) -> Value {
        array_value(dtype, shape, data)
    }

    #[test]
    fn nested_dicts_flatten_and_arrays_decode() {
        let msg = dict(vec![
            ("prompt", Value::from("pick")),
            (
                "observation",
                dict(vec![
                    (
                        "state",
                        nd(
                            "<f4",
                            &[2],
                            [1.5f32, -2.0]
                                .iter()
                                .flat_map(|v| v.to_le_bytes())
                                .collect(),
                        ),
                    ),
                    (
                        "images",
                        dict(vec![("static", nd("|u1", &[2, 2, 3], vec![7; 12]))]),
                    ),
                ]),
            ),
        ]);
        let d = decode(&encode(&msg)).unwrap();
        assert_eq!(d["prompt"], Item::Text("pick".into()));
        let Item::Array(state) = &d["observation/state"] else {
            panic!("{d:?}")
        };
        assert_eq!(
            (state.dtype.as_str(), state.shape.as_slice()),
            ("<f4", &[2usize][..])
        );
        let Item::Array(img) = &d["observation/images/static"] else {
            panic!("{d:?}")
        };
        assert_eq!(img.shape, [2, 2, 3]);
    }

    #[test]
    fn bad_messages_say_what_is_wrong() {
        assert!(matches!(
            decode(b"\xc1 trailing"),
            Err(CodecError::Msgpack(_))
        ));
        assert!(matches!(decode(b"\x81"), Err(CodecError::Msgpack(_))));
        assert!(matches!(
            decode(&encode(&Value::from(3))),
            Err(CodecError::NotAMap(_))
        ));
        let short = dict(vec![("s", nd("<f4", &[3], vec![0; 8]))]);
        let e = decode(&encode(&short)).unwrap_err().to_string();
        assert!(e.contains("needs 12 bytes"), "{e}");
        let big_endian = dict(vec![("s", nd(">f4", &[1], vec![0; 4]))]);
        assert!(
            decode(&encode(&big_endian))
                .unwrap_err()
                .to_string()
                .contains("big-endian")
        );
        let int_key = Value::Map(vec![(Value::from(1), Value::from(2))]);
        assert!(matches!(
            decode(&encode(&int_key)),
            Err(CodecError::BadKey(_))
        ));
        let mut deep = Value::from(1);
        for _ in 0..40 {
            deep = dict(vec![("a", deep)]);
        }
        assert!(decode(&encode(&deep)).is_err());
    }
}
