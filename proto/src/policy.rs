//! Policy side of the wire: starting and stopping a closed-loop policy on a robot, the
//! serving handshake, the request/reply of `taco/policies/<name>/act`, error replies, and
//! checkpoint announcements.
//!
//! `ActRequest`/`ActReply` carry raw image bytes, so they are CBOR (RFC 8949): a Python client
//! speaks them with `cbor2` and no code of ours. Field names are the CBOR map keys; byte
//! fields are CBOR byte strings.

use std::borrow::Cow;

use schemars::{JsonSchema, SchemaGenerator, json_schema};
use serde::{Deserialize, Serialize};

use crate::camera::bytes_per_pixel;
use crate::error::Invalid;
use crate::scene::SceneState;
use crate::validate::{Validate, finite_f32, in_range, short_text};
use crate::wire::serde_message;

/// Raw bytes, serialized as a CBOR byte string (not an array of integers).
#[derive(Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Blob(#[serde(with = "serde_bytes")] pub Vec<u8>);

impl std::fmt::Debug for Blob {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Blob({} bytes)", self.0.len())
    }
}

impl JsonSchema for Blob {
    fn schema_name() -> Cow<'static, str> {
        "Blob".into()
    }

    fn json_schema(_: &mut SchemaGenerator) -> schemars::Schema {
        json_schema!({
            "type": "string",
            "contentEncoding": "binary",
            "description": "Raw bytes; a CBOR byte string (major type 2)."
        })
    }
}

/// What the policy should reach.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Goal {
    /// A frame of a recorded episode; its camera images are the goal.
    EpisodeFrame {
        dataset: String,
        episode_id: String,
        frame_index: u64,
    },
    /// A simulator state. Enough for a state-only model (robot_obs and scene_obs are
    /// computed from it); a model with cameras needs [`Goal::Observation`].
    Scene { scene: Box<SceneState> },
    /// The goal as the model sees it: images (and robot_obs / scene_obs) rendered or
    /// recorded by the sender (`taco eval` renders the end state of a goal in the simulator).
    Observation { observation: Box<Observation> },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "command", rename_all = "snake_case")]
pub enum PolicyCommand {
    Start {
        /// Served policy name (`taco/policies/<name>`).
        policy: String,
        goal: Goal,
        /// Stop by itself after this long.
        timeout_s: Option<f64>,
    },
    Stop,
}

/// `taco/<robot>/policy/control`: on event.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PolicyControl {
    pub stamp_ns: u64,
    pub seq: u64,
    #[serde(flatten)]
    pub command: PolicyCommand,
}

impl Validate for PolicyControl {
    fn validate(&self) -> Result<(), Invalid> {
        match &self.command {
            PolicyCommand::Start {
                policy,
                goal,
                timeout_s,
            } => {
                short_text("policy", policy, 256)?;
                if let Some(t) = timeout_s {
                    in_range("timeout_s", *t, 0.0, 1e7)?;
                }
                match goal {
                    Goal::Scene { scene } => scene.validate().map_err(|e| e.within("goal.scene")),
                    Goal::Observation { observation } => observation
                        .validate()
                        .map_err(|e| e.within("goal.observation")),
                    Goal::EpisodeFrame { .. } => Ok(()),
                }
            }
            PolicyCommand::Stop => Ok(()),
        }
    }
}
serde_message!(PolicyControl, "taco.PolicyControl", Json, Reliable, 2 << 20);

/// One camera stream a policy consumes.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct CameraSpec {
    /// `static` or `gripper`.
    pub camera: String,
    /// `rgb8` or `16UC1`.
    pub encoding: String,
    pub width: u32,
    pub height: u32,
}

/// The action a policy returns.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ActionSpec {
    /// 7: six relative pose dimensions in [-1, 1], then the gripper ±1.
    pub dim: u32,
    /// `world` or `tcp` (DESIGN.md §5).
    pub frame: String,
    /// Metres of TCP motion for an action of 1.0 at the policy rate.
    pub pos_scale_m: f64,
    /// Radians of TCP rotation for an action of 1.0 at the policy rate.
    pub rot_scale_rad: f64,
}

/// Reply of `taco/policies/<name>/info`: the serving handshake.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PolicyInfo {
    pub name: String,
    /// `lmp`, `tacorl` or `cql_her`.
    pub model: String,
    pub checkpoint_id: String,
    pub cameras: Vec<CameraSpec>,
    /// Length of `robot_obs` (15 in the CALVIN layout).
    pub robot_obs_dim: u32,
    /// Length of `scene_obs` the model reads; 0 when it reads none.
    #[serde(default)]
    pub scene_obs_dim: u32,
    pub action: ActionSpec,
    pub rate_hz: f64,
    /// Steps between re-plans of the latent plan.
    pub plan_duration_steps: u32,
}

impl Validate for PolicyInfo {
    fn validate(&self) -> Result<(), Invalid> {
        short_text("name", &self.name, 256)?;
        short_text("checkpoint_id", &self.checkpoint_id, 256)?;
        in_range("rate_hz", self.rate_hz, 0.0, 10_000.0)?;
        in_range("action.pos_scale_m", self.action.pos_scale_m, 0.0, 10.0)?;
        in_range("action.rot_scale_rad", self.action.rot_scale_rad, 0.0, 10.0)
    }
}
serde_message!(PolicyInfo, "taco.PolicyInfo", Json, Reliable, 64 * 1024);

/// One camera image inside a request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ImageFrame {
    pub camera: String,
    /// Raw: `rgb8` or `16UC1` (row-major, no padding). Compressed: `jpeg` or `png`.
    pub encoding: String,
    pub width: u32,
    pub height: u32,
    pub data: Blob,
}

impl Validate for ImageFrame {
    fn validate(&self) -> Result<(), Invalid> {
        short_text("camera", &self.camera, 128)?;
        if self.width == 0 || self.height == 0 {
            return Err(Invalid::new("width", "image sides must be positive"));
        }
        match self.encoding.as_str() {
            "jpeg" | "png" => Ok(()),
            raw => {
                let bpp = bytes_per_pixel(raw).ok_or_else(|| {
                    Invalid::new(
                        "encoding",
                        format!("{raw:?} is not rgb8, 16UC1, jpeg or png"),
                    )
                })?;
                let expected = u64::from(self.width) * u64::from(self.height) * u64::from(bpp);
                if self.data.0.len() as u64 != expected {
                    return Err(Invalid::new(
                        "data",
                        format!(
                            "has {} bytes; {}×{} {raw} needs {expected}",
                            self.data.0.len(),
                            self.width,
                            self.height
                        ),
                    ));
                }
                Ok(())
            }
        }
    }
}

/// What the robot sees at one step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Observation {
    /// `robot_obs` in the CALVIN layout (DESIGN.md §5).
    pub robot_obs: Vec<f32>,
    /// `scene_obs` (joints, lights, object poses; [`crate::conventions::scene_obs`]); only
    /// state models use it, and only the simulator knows it. Empty when absent.
    #[serde(default)]
    pub scene_obs: Vec<f32>,
    pub images: Vec<ImageFrame>,
}

impl Validate for Observation {
    fn validate(&self) -> Result<(), Invalid> {
        finite_f32("robot_obs", &self.robot_obs)?;
        finite_f32("scene_obs", &self.scene_obs)?;
        for (i, img) in self.images.iter().enumerate() {
            img.validate()
                .map_err(|e| e.within(&format!("images[{i}]")))?;
        }
        Ok(())
    }
}

/// Query payload of `taco/policies/<name>/act`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ActRequest {
    /// Keeps the plan and the RNN state between calls.
    pub session_id: String,
    /// Client clock; echoed in the reply so the client measures latency on its own clock.
    pub stamp_ns: u64,
    pub seq: u64,
    pub observation: Observation,
    /// A new goal resets the session's plan and RNN state.
    pub goal: Option<Observation>,
}

impl Validate for ActRequest {
    fn validate(&self) -> Result<(), Invalid> {
        short_text("session_id", &self.session_id, 256)?;
        self.observation
            .validate()
            .map_err(|e| e.within("observation"))?;
        if let Some(g) = &self.goal {
            g.validate().map_err(|e| e.within("goal"))?;
        }
        Ok(())
    }
}
serde_message!(ActRequest, "taco.ActRequest", Cbor, Reliable, 64 << 20);

/// Where the server spent its time on one request, ns.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct ServerTiming {
    pub queue_ns: u64,
    pub preprocess_ns: u64,
    pub inference_ns: u64,
}

/// Reply of `taco/policies/<name>/act`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ActReply {
    pub session_id: String,
    /// `stamp_ns` of the request, echoed.
    pub request_stamp_ns: u64,
    pub request_seq: u64,
    /// Relative action (DESIGN.md §5): six values in [-1, 1], then the gripper ±1.
    pub action: [f32; 7],
    /// Changes whenever the latent plan is re-planned.
    pub plan_id: u64,
    pub checkpoint_id: String,
    pub timing: ServerTiming,
}

impl Validate for ActReply {
    fn validate(&self) -> Result<(), Invalid> {
        short_text("session_id", &self.session_id, 256)?;
        finite_f32("action", &self.action)
    }
}
serde_message!(ActReply, "taco.ActReply", Cbor, Reliable, 64 * 1024);

/// `taco/policies/<name>/status`: once a second while the server runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PolicyStatus {
    pub stamp_ns: u64,
    pub seq: u64,
    pub name: String,
    pub model: String,
    pub checkpoint_id: String,
    /// `cpu` or `cuda:N`.
    pub device: String,
    /// Request/reply sessions seen in the last minute.
    pub sessions: u32,
    /// Robots driven in closed loop right now.
    pub closed_loop_robots: Vec<String>,
    /// Act requests answered since start (errors included).
    pub requests: u64,
    pub errors: u64,
    /// Checkpoints swapped in since start.
    pub swaps: u64,
    /// Server-side latency (receipt to reply) over the last 1024 requests, ms.
    pub latency_p50_ms: f64,
    pub latency_p99_ms: f64,
    /// Mean rows per forward pass over the same window.
    pub mean_batch: f64,
}

impl Validate for PolicyStatus {
    fn validate(&self) -> Result<(), Invalid> {
        short_text("name", &self.name, 256)?;
        short_text("checkpoint_id", &self.checkpoint_id, 256)?;
        in_range("latency_p50_ms", self.latency_p50_ms, 0.0, 1e9)?;
        in_range("latency_p99_ms", self.latency_p99_ms, 0.0, 1e9)?;
        in_range("mean_batch", self.mean_batch, 0.0, 1e6)
    }
}
serde_message!(PolicyStatus, "taco.PolicyStatus", Json, State, 64 * 1024);

/// Why a query failed; the payload of every error reply of a taco queryable.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    /// The request did not decode.
    BadRequest,
    /// It decoded but does not fit the model (image size, obs length…).
    WrongShape,
    NotFound,
    /// The service is up but cannot answer yet (no checkpoint loaded…).
    NotReady,
    Internal,
}

impl ErrorCode {
    /// The code as it is spelled on the wire (`bad_request`, …), for replies that are text.
    pub fn name(self) -> &'static str {
        match self {
            Self::BadRequest => "bad_request",
            Self::WrongShape => "wrong_shape",
            Self::NotFound => "not_found",
            Self::NotReady => "not_ready",
            Self::Internal => "internal",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ErrorReply {
    pub code: ErrorCode,
    pub message: String,
}

impl Validate for ErrorReply {
    fn validate(&self) -> Result<(), Invalid> {
        short_text("message", &self.message, 16 * 1024)
    }
}
serde_message!(ErrorReply, "taco.ErrorReply", Json, Reliable, 64 * 1024);

/// Put on `taco/models/<name>/checkpoint` when a trainer writes a new checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CheckpointAnnouncement {
    pub stamp_ns: u64,
    pub seq: u64,
    pub name: String,
    pub model: String,
    pub checkpoint_id: String,
    pub size_bytes: u64,
    /// Hex SHA-256 of the safetensors file, to verify a fetched copy.
    pub sha256: String,
}

impl Validate for CheckpointAnnouncement {
    fn validate(&self) -> Result<(), Invalid> {
        short_text("name", &self.name, 256)?;
        short_text("checkpoint_id", &self.checkpoint_id, 256)?;
        if self.sha256.len() != 64 || !self.sha256.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(Invalid::new("sha256", "must be 64 hex digits"));
        }
        Ok(())
    }
}
serde_message!(
    CheckpointAnnouncement,
    "taco.CheckpointAnnouncement",
    Json,
    Reliable,
    64 * 1024
);
