//! openpi's observation dict ↔ taco's observation, goal and reply.
//!
//! A served taco policy reads `robot_obs`, maybe `scene_obs`, and its cameras' images, and is
//! goal-conditioned: the goal is an observation of the same kind. In an openpi dict:
//!
//! | key | value |
//! |---|---|
//! | `observation/state` (or `state`) | `robot_obs`, float array of `robot_obs_dim` |
//! | `observation/scene_obs` (or `scene_obs`) | `scene_obs`, when the model reads it |
//! | `observation/images/<camera>` (or `images/<camera>`) | uint8 H×W×3 (`rgb8`) or uint16 H×W (`16UC1`, mm) |
//! | `goal/state`, `goal/scene_obs`, `goal/images/<camera>` | the goal, the same way; needed on the first call, and a new one resets the plan |
//! | `session_id` (optional) | keeps the plan between calls; default: one session per connection |
//! | `prompt` | ignored: taco's policies take goals, not text |
//!
//! The reply: `actions` float32 of shape (1, 7) (a chunk of one step: taco's policies act at
//! the policy rate, re-planning their latent plan every `plan_duration_steps`), `plan_id`,
//! `checkpoint_id`, and `server_timing` in milliseconds as openpi's own server sends it.

use std::collections::BTreeMap;

use rmpv::Value;
use taco_proto::{ActReply, Blob, ImageFrame, Observation, PolicyInfo};

use super::codec::{self, Item, NdArray};

/// What one openpi message asks for.
#[derive(Debug, Clone, PartialEq)]
pub struct Asked {
    pub observation: Observation,
    pub goal: Option<Observation>,
    pub session_id: Option<String>,
}

/// Why a dict is not an observation of this policy (a `wrong_shape` or `bad_request`).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MappingError {
    #[error("missing {0}")]
    Missing(String),
    #[error("{key}: {reason}")]
    Wrong { key: String, reason: String },
}

fn wrong(key: &str, reason: impl Into<String>) -> MappingError {
    MappingError::Wrong {
        key: key.to_owned(),
        reason: reason.into(),
    }
}

/// The first of `names` present.
fn find<'a>(dict: &'a BTreeMap<String, Item>, names: &[String]) -> Option<(&'a str, &'a Item)> {
    names
        .iter()
        .find_map(|n| dict.get_key_value(n).map(|(k, v)| (k.as_str(), v)))
}

fn floats(key: &str, a: &NdArray) -> Result<Vec<f32>, MappingError> {
    let chunks = |n: usize| a.data.chunks_exact(n);
    let values: Vec<f32> = match a.dtype.as_str() {
        "<f4" => chunks(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
        // f64 → f32 is the precision the model has.
        #[allow(clippy::cast_possible_truncation)]
        "<f8" => chunks(8)
            .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f32)
            .collect(),
        other => {
            return Err(wrong(
                key,
                format!("dtype {other} is not float32 or float64"),
            ));
        }
    };
    if let Some(bad) = values.iter().find(|v| !v.is_finite()) {
        return Err(wrong(key, format!("has a non-finite value ({bad})")));
    }
    Ok(values)
}

/// A state vector (any shape whose element count is `len`).
fn vector(
    dict: &BTreeMap<String, Item>,
    names: &[String],
    len: usize,
) -> Result<Option<Vec<f32>>, MappingError> {
    let Some((key, item)) = find(dict, names) else {
        return Ok(None);
    };
    let Item::Array(a) = item else {
        return Err(wrong(key, "must be a NumPy array"));
    };
    let values = floats(key, a)?;
    if values.len() != len {
        return Err(wrong(
            key,
            format!("has {} values; the policy reads {len}", values.len()),
        ));
    }
    Ok(Some(values))
}

fn image(key: &str, item: &Item, camera: &str, encoding: &str) -> Result<ImageFrame, MappingError> {
    let Item::Array(a) = item else {
        return Err(wrong(key, "must be a NumPy array"));
    };
    let (dtype, channels) = if encoding == "16UC1" {
        ("<u2", 1)
    } else {
        ("|u1", 3)
    };
    if a.dtype != dtype && !(dtype == "|u1" && a.dtype == "u1") {
        return Err(wrong(
            key,
            format!("dtype {} is not {dtype} ({encoding})", a.dtype),
        ));
    }
    let (h, w) = match a.shape.as_slice() {
        [h, w, c] if *c == channels => (*h, *w),
        [h, w] if channels == 1 => (*h, *w),
        s => {
            let want = if channels == 1 { "H×W" } else { "H×W×3" };
            return Err(wrong(key, format!("shape {s:?} is not {want}")));
        }
    };
    let side = |v: usize| u32::try_from(v).map_err(|_| wrong(key, "image side too large"));
    Ok(ImageFrame {
        camera: camera.to_owned(),
        encoding: encoding.to_owned(),
        width: side(w)?,
        height: side(h)?,
        data: Blob(a.data.clone()),
    })
}

/// The observation under `prefix` (`observation` or `goal`); `None` when none of its keys is
/// there.
fn observation(
    dict: &BTreeMap<String, Item>,
    info: &PolicyInfo,
    prefix: &str,
    bare: bool,
) -> Result<Option<Observation>, MappingError> {
    let names = |rest: &str| {
        let mut v = vec![format!("{prefix}/{rest}")];
        if bare {
            v.push(rest.to_owned());
        }
        v
    };
    let state = vector(dict, &names("state"), info.robot_obs_dim as usize)?;
    let scene = vector(dict, &names("scene_obs"), info.scene_obs_dim as usize)?;
    let mut images = Vec::new();
    for c in &info.cameras {
        if let Some((key, item)) = find(dict, &names(&format!("images/{}", c.camera))) {
            images.push(image(key, item, &c.camera, &c.encoding)?);
        }
    }
    if state.is_none() && scene.is_none() && images.is_empty() {
        return Ok(None);
    }
    let robot_obs = state.ok_or_else(|| MappingError::Missing(format!("{prefix}/state")))?;
    if info.scene_obs_dim > 0 && scene.is_none() {
        return Err(MappingError::Missing(format!("{prefix}/scene_obs")));
    }
    if images.len() != info.cameras.len() {
        let missing: Vec<String> = info
            .cameras
            .iter()
            .filter(|c| !images.iter().any(|i| i.camera == c.camera))
            .map(|c| format!("{prefix}/images/{}", c.camera))
            .collect();
        return Err(MappingError::Missing(missing.join(", ")));
    }
    Ok(Some(Observation {
        robot_obs,
        scene_obs: scene.unwrap_or_default(),
        images,
    }))
}

/// Reads an openpi observation dict for the policy `info` describes.
pub fn asked(dict: &BTreeMap<String, Item>, info: &PolicyInfo) -> Result<Asked, MappingError> {
    let current = observation(dict, info, "observation", true)?
        .ok_or_else(|| MappingError::Missing("observation/state".into()))?;
    let goal = observation(dict, info, "goal", false)?;
    let session_id = match dict.get("session_id") {
        None => None,
        Some(Item::Text(s)) if !s.is_empty() && s.len() <= 200 => Some(s.clone()),
        Some(_) => return Err(wrong("session_id", "must be a string of 1 to 200 bytes")),
    };
    Ok(Asked {
        observation: current,
        goal,
        session_id,
    })
}

fn put_observation(prefix: &str, o: &Observation, out: &mut Vec<(String, Value)>) {
    let n = o.robot_obs.len();
    out.push((
        format!("{prefix}/state"),
        codec::f32_array(&o.robot_obs, &[n]),
    ));
    if !o.scene_obs.is_empty() {
        let m = o.scene_obs.len();
        out.push((
            format!("{prefix}/scene_obs"),
            codec::f32_array(&o.scene_obs, &[m]),
        ));
    }
    for i in &o.images {
        let (h, w) = (i.height as usize, i.width as usize);
        let (dtype, shape) = if i.encoding == "16UC1" {
            ("<u2", vec![h, w])
        } else {
            ("|u1", vec![h, w, 3])
        };
        out.push((
            format!("{prefix}/images/{}", i.camera),
            codec::array_value(dtype, &shape, i.data.0.clone()),
        ));
    }
}

/// An observation (and goal) as an openpi client sends it: the inverse of [`asked`], for Rust
/// clients and the benchmark.
pub fn observation_dict(
    observation: &Observation,
    goal: Option<&Observation>,
    session_id: Option<&str>,
) -> Value {
    let mut out = Vec::new();
    put_observation("observation", observation, &mut out);
    if let Some(g) = goal {
        put_observation("goal", g, &mut out);
    }
    if let Some(s) = session_id {
        out.push(("session_id".into(), Value::from(s)));
    }
    Value::Map(out.into_iter().map(|(k, v)| (Value::from(k), v)).collect())
}

/// The metadata sent on connect: the policy's handshake, and how to talk to it.
pub fn metadata(info: &PolicyInfo) -> Value {
    let cameras = info
        .cameras
        .iter()
        .map(|c| {
            codec::dict(vec![
                ("camera", Value::from(c.camera.as_str())),
                ("encoding", Value::from(c.encoding.as_str())),
                ("width", Value::from(c.width)),
                ("height", Value::from(c.height)),
                (
                    "key",
                    Value::from(format!("observation/images/{}", c.camera)),
                ),
            ])
        })
        .collect();
    codec::dict(vec![
        (
            "server",
            Value::from("taco policy server (openpi websocket protocol)"),
        ),
        ("policy", Value::from(info.name.as_str())),
        ("model", Value::from(info.model.as_str())),
        ("checkpoint_id", Value::from(info.checkpoint_id.as_str())),
        ("robot_obs_dim", Value::from(info.robot_obs_dim)),
        ("scene_obs_dim", Value::from(info.scene_obs_dim)),
        ("cameras", Value::Array(cameras)),
        (
            "action",
            codec::dict(vec![
                ("dim", Value::from(info.action.dim)),
                ("frame", Value::from(info.action.frame.as_str())),
                ("pos_scale_m", Value::from(info.action.pos_scale_m)),
                ("rot_scale_rad", Value::from(info.action.rot_scale_rad)),
            ]),
        ),
        ("action_horizon", Value::from(1)),
        ("rate_hz", Value::from(info.rate_hz)),
        ("plan_duration_steps", Value::from(info.plan_duration_steps)),
        ("goal_conditioned", Value::from(true)),
        ("prompt", Value::from("ignored")),
    ])
}

/// The reply to one observation.
pub fn reply(r: &ActReply) -> Value {
    let ms = |ns: u64| Value::from(ns as f64 / 1e6);
    let t = r.timing;
    codec::dict(vec![
        ("actions", codec::f32_array(&r.action, &[1, r.action.len()])),
        ("plan_id", Value::from(r.plan_id)),
        ("checkpoint_id", Value::from(r.checkpoint_id.as_str())),
        ("session_id", Value::from(r.session_id.as_str())),
        (
            "server_timing",
            codec::dict(vec![
                (
                    "infer_ms",
                    ms(t.queue_ns + t.preprocess_ns + t.inference_ns),
                ),
                ("queue_ms", ms(t.queue_ns)),
                ("preprocess_ms", ms(t.preprocess_ns)),
                ("inference_ms", ms(t.inference_ns)),
            ]),
        ),
    ])
}

#[cfg(test)]
mod tests {
    use super::*;
    use codec::{dict, encode, f32_array};

    fn u8_image(h: usize, w: usize) -> Value {
        Value::Map(vec![
            (Value::Binary(b"__ndarray__".to_vec()), Value::Boolean(true)),
            (
                Value::Binary(b"data".to_vec()),
                Value::Binary(vec![9; h * w * 3]),
            ),
            (Value::Binary(b"dtype".to_vec()), Value::from("|u1")),
            (
                Value::Binary(b"shape".to_vec()),
                Value::Array(vec![
                    Value::from(h as u64),
                    Value::from(w as u64),
                    Value::from(3),
                ]),
            ),
        ])
    }

    fn info() -> PolicyInfo {
        let mut i = taco_proto::examples::policy_info();
        i.cameras.truncate(1);
        i.scene_obs_dim = 0;
        i
    }

    #[test]
    fn an_openpi_dict_becomes_an_observation_and_a_goal() {
        let info = info();
        let n = info.robot_obs_dim as usize;
        let cam = &info.cameras[0];
        let (h, w) = (cam.height as usize, cam.width as usize);
        let key = format!("images/{}", cam.camera);
        let msg = dict(vec![
            ("observation/state", f32_array(&vec![0.5; n], &[n])),
            ("observation", dict(vec![(key.as_str(), u8_image(h, w))])),
            ("goal/state", f32_array(&vec![0.1; n], &[1, n])),
            (format!("goal/{key}").as_str(), u8_image(h, w)),
            ("prompt", Value::from("ignored")),
            ("session_id", Value::from("ep-1")),
        ]);
        let d = codec::decode(&encode(&msg)).unwrap();
        let a = asked(&d, &info).unwrap();
        // And back: what a Rust client sends reads as the same request.
        let again = observation_dict(&a.observation, a.goal.as_ref(), Some("ep-1"));
        assert_eq!(
            asked(&codec::decode(&encode(&again)).unwrap(), &info).unwrap(),
            a
        );
        assert_eq!(a.observation.robot_obs, vec![0.5; n]);
        assert_eq!(a.observation.images[0].width as usize, w);
        assert_eq!(a.goal.unwrap().robot_obs, vec![0.1; n]);
        assert_eq!(a.session_id.as_deref(), Some("ep-1"));
    }

    #[test]
    fn a_wrong_dict_says_which_key_is_wrong() {
        let info = info();
        let n = info.robot_obs_dim as usize;
        let d = |m: Value| codec::decode(&encode(&m)).unwrap();
        let e = asked(&d(dict(vec![("prompt", Value::from("x"))])), &info).unwrap_err();
        assert_eq!(e, MappingError::Missing("observation/state".into()));
        let short = dict(vec![("state", f32_array(&[1.0; 3], &[3]))]);
        assert!(
            asked(&d(short), &info)
                .unwrap_err()
                .to_string()
                .contains("policy reads")
        );
        let no_image = dict(vec![("state", f32_array(&vec![0.0; n], &[n]))]);
        let e = asked(&d(no_image), &info).unwrap_err().to_string();
        assert!(e.contains("observation/images/"), "{e}");
        let nan = dict(vec![("state", f32_array(&vec![f32::NAN; n], &[n]))]);
        assert!(
            asked(&d(nan), &info)
                .unwrap_err()
                .to_string()
                .contains("non-finite")
        );
    }
}
