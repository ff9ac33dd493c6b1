//! Every `WireMessage` decoder (JSON, CBOR and protobuf): the first byte picks the message type,
//! the rest is its payload. What decodes must encode again (decoding checked the same
//! invariants encoding does) and decode to the same message.

use std::sync::OnceLock;

use taco_proto::any::{all_schemas, decode_any};

fn encodings() -> &'static [&'static str] {
    static ENCODINGS: OnceLock<Vec<&'static str>> = OnceLock::new();
    ENCODINGS.get_or_init(|| all_schemas().into_iter().map(|(e, _)| e).collect())
}

/// The input that asks to decode `payload` as the message of `encoding` (seeds, tests).
pub fn input(encoding: &str, payload: &[u8]) -> Option<Vec<u8>> {
    let i = encodings().iter().position(|e| *e == encoding)?;
    let mut out = vec![u8::try_from(i).ok()?];
    out.extend_from_slice(payload);
    Some(out)
}

pub fn run(data: &[u8]) {
    let Some((&pick, payload)) = data.split_first() else {
        return;
    };
    let encoding = encodings()[usize::from(pick) % encodings().len()];
    let Ok(message) = decode_any(encoding, payload) else {
        return;
    };
    assert_eq!(message.encoding(), encoding);
    let bytes = message
        .encode()
        .unwrap_or_else(|e| panic!("{encoding}: decoded, but does not encode again: {e}"));
    let again = decode_any(encoding, &bytes)
        .unwrap_or_else(|e| panic!("{encoding}: its own encoding does not decode: {e}"));
    assert_eq!(
        again, message,
        "{encoding}: changed by encoding and decoding"
    );
}
