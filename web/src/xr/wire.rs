//! The WebXR link's messages (web/XR.md): what a headset's page may send, parsed strictly, and
//! what the server answers. Parsing here never trusts the page: unknown fields, wrong types,
//! oversize text and non-finite numbers are refusals with a reason, never a panic.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// Largest message a page may send; anything longer is refused as `oversize`.
pub const MAX_MESSAGE_BYTES: usize = 4 * 1024;
/// Largest message the socket reads at all; a longer one closes the socket.
pub const MAX_SOCKET_MESSAGE_BYTES: usize = 64 * 1024;

/// Why a message from the page was not taken. Every one is counted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Refusal {
    /// Not JSON, wrong types, unknown fields, a binary frame, or out of the protocol's order.
    Malformed,
    /// Over [`MAX_MESSAGE_BYTES`].
    Oversize,
    /// Parsed, but not a valid `VrControllerState` (non-unit quaternion, trigger out of range…).
    Invalid,
    /// A frame time or page seq not after the previous sample's.
    OutOfOrder,
    /// Past the sample rate any headset has.
    Flood,
    /// Too old on arrival by the measured clock (a backlog after a stall).
    Stale,
}

impl Refusal {
    /// The counter's name, as in web/XR.md.
    pub fn name(self) -> &'static str {
        match self {
            Self::Malformed => "malformed",
            Self::Oversize => "oversize",
            Self::Invalid => "invalid",
            Self::OutOfOrder => "out_of_order",
            Self::Flood => "flood",
            Self::Stale => "stale",
        }
    }
}

/// A refusal with what the page should be told.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Refused {
    pub reason: Refusal,
    pub detail: String,
}

impl Refused {
    pub fn new(reason: Refusal, detail: impl Into<String>) -> Self {
        Self {
            reason,
            detail: detail.into(),
        }
    }
}

/// How the page is showing the session.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
pub enum XrMode {
    #[serde(rename = "immersive-ar")]
    ImmersiveAr,
    #[serde(rename = "immersive-vr")]
    ImmersiveVr,
    #[serde(rename = "inline")]
    Inline,
}

/// Which controller the page streams.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Hand {
    Left,
    Right,
}

/// The page's first message.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Hello {
    #[serde(default)]
    pub takeover: bool,
    pub hand: Hand,
    pub mode: XrMode,
    /// The browser and headset, for the status (the page's user agent).
    #[serde(default)]
    pub agent: String,
}

/// One XR frame's controller sample, as the page sends it.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SampleMsg {
    /// The page's counter, +1 per frame.
    pub seq: u64,
    /// The XR frame's time on the page's `performance.now()` clock, ms.
    pub t_ms: f64,
    /// `gripSpace` position in `local-floor`, metres, y up.
    pub p: [f64; 3],
    /// `gripSpace` orientation, (x, y, z, w).
    pub q: [f64; 4],
    pub valid: bool,
    pub grip: bool,
    pub trigger: f64,
    pub menu: bool,
    pub stick: [f64; 2],
    pub stick_pressed: bool,
}

/// Everything a page may send.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ClientMsg {
    Hello(Hello),
    Sample(SampleMsg),
    Pong {
        id: u64,
        /// The page's `performance.now()` when answering, ms.
        t_ms: f64,
    },
    Bye,
}

/// Parses one text message from the page.
pub fn parse(text: &str) -> Result<ClientMsg, Refused> {
    if text.len() > MAX_MESSAGE_BYTES {
        return Err(Refused::new(
            Refusal::Oversize,
            format!(
                "{} bytes; a message may have at most {MAX_MESSAGE_BYTES}",
                text.len()
            ),
        ));
    }
    serde_json::from_str(text).map_err(|e| Refused::new(Refusal::Malformed, e.to_string()))
}

/// The teleop part of a status.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TeleopHud {
    pub state: taco_proto::TeleopState,
    pub message: Option<String>,
    pub recording: bool,
    pub input_age_ms: Option<f64>,
    pub age_s: f64,
}

/// The newest safety intervention.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InterventionHud {
    pub kind: &'static str,
    pub age_s: f64,
}

/// The link's figures, for the HUD and `GET /api/xr`.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct LinkFigures {
    /// Round trip of the ping the clock offset came from, ms.
    pub rtt_ms: Option<f64>,
    /// Host clock minus the page's clock, ms.
    pub offset_ms: Option<f64>,
    pub clock_measured: bool,
    /// Accepted samples per second over the last second.
    pub sample_hz: f64,
    pub accepted: u64,
    pub published: u64,
    /// Missing page seqs (frames the page skipped or lost).
    pub page_gaps: u64,
    pub refused: BTreeMap<&'static str, u64>,
}

/// Everything the server sends.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerMsg {
    Welcome {
        robot: String,
        session: u64,
        max_rate_hz: f64,
        took_over: bool,
    },
    Busy {
        robot: String,
        agent: String,
        since_s: f64,
    },
    TakenOver {
        by: String,
    },
    Ping {
        id: u64,
    },
    Status {
        teleop: Option<TeleopHud>,
        episode_s: Option<f64>,
        last_intervention: Option<InterventionHud>,
        link: LinkFigures,
    },
    Refused {
        reason: Refusal,
        detail: String,
    },
}

impl ServerMsg {
    pub fn to_json(&self) -> String {
        // Serializing these plain structs cannot fail; an empty object keeps the socket valid.
        serde_json::to_string(self).unwrap_or_else(|_| "{}".into())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    const SAMPLE: &str = r#"{"type":"sample","seq":1,"t_ms":1000.5,"p":[0.1,1.2,-0.3],"q":[0,0,0,1],"valid":true,"grip":false,"trigger":0.2,"menu":false,"stick":[0,0],"stick_pressed":false}"#;

    #[test]
    fn parses_each_message() {
        let ClientMsg::Sample(s) = parse(SAMPLE).unwrap() else {
            panic!()
        };
        assert_eq!((s.seq, s.p, s.trigger), (1, [0.1, 1.2, -0.3], 0.2));
        let h = parse(r#"{"type":"hello","hand":"left","mode":"immersive-ar","agent":"q3"}"#);
        assert!(matches!(
            h.unwrap(),
            ClientMsg::Hello(Hello {
                takeover: false,
                hand: Hand::Left,
                mode: XrMode::ImmersiveAr,
                ..
            })
        ));
        assert_eq!(
            parse(r#"{"type":"pong","id":3,"t_ms":5.5}"#).unwrap(),
            ClientMsg::Pong { id: 3, t_ms: 5.5 }
        );
        assert_eq!(parse(r#"{"type":"bye"}"#).unwrap(), ClientMsg::Bye);
    }

    #[test]
    fn refuses_what_is_not_the_protocol() {
        let bad = [
            "not json",
            r#"{"type":"sample","seq":1,"t_ms":NaN,"p":[0,0,0],"q":[0,0,0,1],"valid":true,"grip":false,"trigger":0,"menu":false,"stick":[0,0],"stick_pressed":false}"#,
            r#"{"type":"sample","seq":"1","t_ms":1,"p":[0,0,0],"q":[0,0,0,1],"valid":true,"grip":false,"trigger":0,"menu":false,"stick":[0,0],"stick_pressed":false}"#,
            r#"{"type":"sample","seq":1,"t_ms":1,"p":[0,0],"q":[0,0,0,1],"valid":true,"grip":false,"trigger":0,"menu":false,"stick":[0,0],"stick_pressed":false}"#,
            r#"{"type":"sample","seq":1,"t_ms":1e999,"p":[0,0,0],"q":[0,0,0,1],"valid":true,"grip":false,"trigger":0,"menu":false,"stick":[0,0],"stick_pressed":false}"#,
            r#"{"type":"sample","seq":1,"t_ms":1,"p":[0,0,0],"q":[0,0,0,1],"valid":true,"grip":false,"trigger":0,"menu":false,"stick":[0,0],"stick_pressed":false,"extra":1}"#,
            r#"{"type":"launch"}"#,
            r#"{"type":"hello","hand":"middle","mode":"immersive-ar"}"#,
            "[]",
        ];
        for b in bad {
            assert_eq!(parse(b).unwrap_err().reason, Refusal::Malformed, "{b}");
        }
        let big = format!("{{\"type\":\"bye\",\"x\":\"{}\"}}", "a".repeat(5000));
        assert_eq!(parse(&big).unwrap_err().reason, Refusal::Oversize);
    }

    #[test]
    fn server_messages_are_tagged() {
        let m = ServerMsg::Ping { id: 7 }.to_json();
        assert_eq!(m, r#"{"type":"ping","id":7}"#);
        let r = ServerMsg::Refused {
            reason: Refusal::OutOfOrder,
            detail: "x".into(),
        };
        assert!(r.to_json().contains(r#""reason":"out_of_order""#));
    }
}
