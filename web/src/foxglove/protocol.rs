//! The Foxglove WebSocket protocol (`foxglove.websocket.v1`, the spec of
//! github.com/foxglove/ws-protocol), the part a read-only live source needs, without a socket:
//! the channel table built from the bus's keys and encodings, the server's JSON messages
//! (`serverInfo`, `advertise`, `status`), the binary `messageData` frame, and the client's
//! `subscribe` / `unsubscribe`, with every other or malformed client message an error the
//! server answers with a status message.
//!
//! Payloads are never re-encoded: taco's wire bytes are already what a Foxglove channel carries
//! (Foxglove protobuf with its `FileDescriptorSet`, or JSON with its JSON Schema), so a channel
//! is advertised with the schema `proto` holds for the encoding and messages pass verbatim.

use std::collections::HashMap;

use base64::Engine as _;
use serde::Deserialize;
use serde_json::{Value, json};

/// The subprotocol a client must ask for.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";

/// `messageData`'s opcode in a binary server frame.
pub const MESSAGE_DATA: u8 = 0x01;

/// Largest client text message taken, bytes (subscribe lists are small).
pub const MAX_CLIENT_MESSAGE_BYTES: usize = 64 * 1024;

/// One advertised channel: a bus key with one encoding.
#[derive(Debug, Clone, PartialEq)]
pub struct Channel {
    pub id: u32,
    pub topic: String,
    /// The message encoding: `protobuf` or `json`.
    pub encoding: &'static str,
    pub schema_name: &'static str,
    /// `protobuf` (base64 `FileDescriptorSet`) or `jsonschema` (the schema's text).
    pub schema_encoding: &'static str,
    pub schema: String,
}

impl Channel {
    fn to_json(&self) -> Value {
        json!({
            "id": self.id,
            "topic": self.topic,
            "encoding": self.encoding,
            "schemaName": self.schema_name,
            "schema": self.schema,
            "schemaEncoding": self.schema_encoding,
        })
    }
}

/// Why a sample has no channel.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ChannelError {
    #[error("encoding `{0}` is not a taco or foxglove message")]
    UnknownEncoding(String),
}

/// The channels seen so far, by key and encoding; ids count from 1 and are never reused.
#[derive(Debug, Default)]
pub struct Channels {
    /// Key → (Zenoh encoding, id): looked up with the sample's own strings, every sample.
    by_key: HashMap<String, Vec<(String, u32)>>,
    list: Vec<Channel>,
}

impl Channels {
    /// The channel of a sample: `(id, Some(channel))` when it is new and must be advertised.
    pub fn channel_for(
        &mut self,
        key: &str,
        encoding: &str,
    ) -> Result<(u32, Option<Channel>), ChannelError> {
        let known = self
            .by_key
            .get(key)
            .and_then(|encodings| encodings.iter().find(|(e, _)| e == encoding));
        if let Some((_, id)) = known {
            return Ok((*id, None));
        }
        let unknown = || ChannelError::UnknownEncoding(encoding.to_owned());
        let schema = taco_proto::all_schemas()
            .into_iter()
            .find(|(e, _)| *e == encoding)
            .map(|(_, s)| s)
            .ok_or_else(unknown)?;
        let message_encoding =
            taco_dataset::episode::message_encoding(encoding).ok_or_else(unknown)?;
        let schema_text = if schema.encoding == "protobuf" {
            base64::engine::general_purpose::STANDARD.encode(&schema.data)
        } else {
            String::from_utf8_lossy(&schema.data).into_owned()
        };
        let id = u32::try_from(self.list.len() + 1).unwrap_or(u32::MAX);
        let channel = Channel {
            id,
            topic: key.to_owned(),
            encoding: message_encoding,
            schema_name: schema.name,
            schema_encoding: schema.encoding,
            schema: schema_text,
        };
        self.by_key
            .entry(key.to_owned())
            .or_default()
            .push((encoding.to_owned(), id));
        self.list.push(channel.clone());
        Ok((id, Some(channel)))
    }

    pub fn all(&self) -> &[Channel] {
        &self.list
    }

    pub fn contains(&self, id: u32) -> bool {
        id >= 1 && (id as usize) <= self.list.len()
    }
}

/// `serverInfo`, the first message of every connection.
pub fn server_info(name: &str, robot: &str, session_id: &str) -> String {
    json!({
        "op": "serverInfo",
        "name": name,
        "capabilities": [],
        "metadata": { "robot": robot },
        "sessionId": session_id,
    })
    .to_string()
}

/// `advertise` of `channels` (one message for many).
pub fn advertise(channels: &[Channel]) -> String {
    json!({
        "op": "advertise",
        "channels": channels.iter().map(Channel::to_json).collect::<Vec<_>>(),
    })
    .to_string()
}

/// A status message's level.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    Info = 0,
    Warning = 1,
    Error = 2,
}

/// `status`: what the server tells the client (a refused message, dropped data).
pub fn status(level: Level, message: &str) -> String {
    json!({ "op": "status", "level": level as u8, "message": message }).to_string()
}

/// The binary `messageData` frame: opcode, subscription id (u32 LE), log time (u64 LE ns), the
/// payload as it came.
pub fn message_data(subscription_id: u32, log_time_ns: u64, payload: &[u8]) -> Vec<u8> {
    let mut frame = Vec::with_capacity(13 + payload.len());
    frame.push(MESSAGE_DATA);
    frame.extend_from_slice(&subscription_id.to_le_bytes());
    frame.extend_from_slice(&log_time_ns.to_le_bytes());
    frame.extend_from_slice(payload);
    frame
}

/// What a client asked for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ClientOp {
    /// `(subscription id, channel id)` pairs.
    Subscribe(Vec<(u32, u32)>),
    Unsubscribe(Vec<u32>),
}

/// Why a client message was refused (the connection goes on).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ClientError {
    #[error("message is not JSON of the Foxglove WebSocket protocol: {0}")]
    Malformed(String),
    #[error("`{0}` is not supported by this server (it only publishes: subscribe / unsubscribe)")]
    Unsupported(String),
    #[error("message of {0} bytes is over the 64 KiB limit")]
    TooLarge(usize),
}

#[derive(Deserialize)]
#[serde(tag = "op", rename_all = "camelCase")]
enum Wire {
    Subscribe {
        subscriptions: Vec<WireSub>,
    },
    Unsubscribe {
        #[serde(rename = "subscriptionIds")]
        subscription_ids: Vec<u32>,
    },
}

#[derive(Deserialize)]
struct WireSub {
    id: u32,
    #[serde(rename = "channelId")]
    channel_id: u32,
}

/// Parses a client's text message.
pub fn parse_client(text: &str) -> Result<ClientOp, ClientError> {
    if text.len() > MAX_CLIENT_MESSAGE_BYTES {
        return Err(ClientError::TooLarge(text.len()));
    }
    let value: Value =
        serde_json::from_str(text).map_err(|e| ClientError::Malformed(e.to_string()))?;
    let op = value
        .get("op")
        .and_then(Value::as_str)
        .ok_or_else(|| ClientError::Malformed("no `op`".into()))?
        .to_owned();
    if op != "subscribe" && op != "unsubscribe" {
        return Err(ClientError::Unsupported(op));
    }
    match serde_json::from_value::<Wire>(value) {
        Ok(Wire::Subscribe { subscriptions }) => Ok(ClientOp::Subscribe(
            subscriptions
                .into_iter()
                .map(|s| (s.id, s.channel_id))
                .collect(),
        )),
        Ok(Wire::Unsubscribe { subscription_ids }) => Ok(ClientOp::Unsubscribe(subscription_ids)),
        Err(e) => Err(ClientError::Malformed(format!("{op}: {e}"))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use taco_proto::{FrameTransform, RobotState, WireMessage};

    #[test]
    fn channels_carry_the_schema_of_their_encoding_once() {
        let mut c = Channels::default();
        let (id, new) = c
            .channel_for("taco/r1/tf/tcp", FrameTransform::ENCODING)
            .unwrap();
        let new = new.unwrap();
        assert_eq!(
            (id, new.encoding, new.schema_name),
            (1, "protobuf", "foxglove.FrameTransform")
        );
        let descriptors = base64::engine::general_purpose::STANDARD
            .decode(&new.schema)
            .unwrap();
        assert_eq!(descriptors, FrameTransform::schema().data.as_ref());
        assert_eq!(
            c.channel_for("taco/r1/tf/tcp", FrameTransform::ENCODING)
                .unwrap(),
            (1, None)
        );
        let (id, json) = c
            .channel_for("taco/r1/robot/state", RobotState::ENCODING)
            .unwrap();
        let json = json.unwrap();
        assert_eq!(
            (id, json.encoding, json.schema_encoding),
            (2, "json", "jsonschema")
        );
        assert!(json.schema.contains("base_from_tcp"));
        assert!(c.channel_for("taco/r1/x", "text/plain").is_err());
        assert!(c.contains(2) && !c.contains(3) && !c.contains(0));
    }

    #[test]
    fn message_frames_are_opcode_subscription_time_payload() {
        let f = message_data(7, 0x0102_0304_0506_0708, b"abc");
        assert_eq!(f[0], 1);
        assert_eq!(&f[1..5], &7u32.to_le_bytes());
        assert_eq!(&f[5..13], &0x0102_0304_0506_0708u64.to_le_bytes());
        assert_eq!(&f[13..], b"abc");
    }

    #[test]
    fn client_messages_parse_or_are_refused_with_a_reason() {
        assert_eq!(
            parse_client(r#"{"op":"subscribe","subscriptions":[{"id":0,"channelId":3}]}"#),
            Ok(ClientOp::Subscribe(vec![(0, 3)]))
        );
        assert_eq!(
            parse_client(r#"{"op":"unsubscribe","subscriptionIds":[0,1]}"#),
            Ok(ClientOp::Unsubscribe(vec![0, 1]))
        );
        assert!(matches!(parse_client("{"), Err(ClientError::Malformed(_))));
        assert!(matches!(
            parse_client(r#"{"nop":1}"#),
            Err(ClientError::Malformed(_))
        ));
        assert!(matches!(
            parse_client(r#"{"op":"subscribe","subscriptions":[{"id":-1,"channelId":3}]}"#),
            Err(ClientError::Malformed(_))
        ));
        assert!(matches!(
            parse_client(r#"{"op":"advertise","channels":[]}"#),
            Err(ClientError::Unsupported(op)) if op == "advertise"
        ));
        let big = format!(
            r#"{{"op":"subscribe","subscriptions":[],"pad":"{}"}}"#,
            "x".repeat(70_000)
        );
        assert!(matches!(parse_client(&big), Err(ClientError::TooLarge(_))));
    }
}
