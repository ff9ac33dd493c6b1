//! Goals of a closed loop as model inputs: a simulator state (state models), a frame of a
//! recorded episode (its derived step and camera frames), or an observation sent as it is.
//! Camera frames are decoded here and resized by the model's preprocessing, by the one frame
//! pipeline (`taco_dataset::frames`) the training data took.

use std::path::Path;

use taco_proto::conventions::{robot_obs_of_scene, scene_obs};

use crate::model::{frame_pixels, is_depth_frame};
use taco_proto::{Blob, CameraSpec, Goal, ImageFrame, Observation};

/// Why a goal cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("goal: {0}")]
pub struct GoalError(pub String);

/// Why a camera frame does not fit the camera a model reads.
#[derive(Debug, thiserror::Error)]
pub enum FitError {
    #[error(transparent)]
    Frame(#[from] taco_dataset::frames::FrameError),
    #[error("a {found} frame where {expected} was expected")]
    Kind {
        found: &'static str,
        expected: String,
    },
    #[error("no {encoding} image for camera {camera:?}")]
    Missing { encoding: String, camera: String },
    #[error("camera {camera}: {source}")]
    Camera {
        camera: String,
        #[source]
        source: Box<FitError>,
    },
}

/// Decoded pixels as a raw frame of `spec`'s camera, at the size they have: the model's
/// preprocessing resizes them by the training data's own steps (`taco_dataset::frames`),
/// which only it knows (the dataset's size comes from the checkpoint).
fn raw_frame(pixels: taco_dataset::frames::Pixels, spec: &CameraSpec) -> ImageFrame {
    let (width, height) = pixels.size();
    let (encoding, data) = pixels.into_raw();
    ImageFrame {
        camera: spec.camera.clone(),
        encoding: encoding.to_owned(),
        width,
        height,
        data: Blob(data),
    }
}

/// A wire camera message (`foxglove.RawImage` / `foxglove.CompressedImage` bytes) as a raw
/// frame of `spec`'s camera and kind.
pub fn fit_wire_image(
    encoding: &str,
    bytes: &[u8],
    spec: &CameraSpec,
) -> Result<ImageFrame, FitError> {
    let depth = spec.encoding == "16UC1";
    let (pixels, _, _) = taco_dataset::frames::decode_wire(encoding, bytes, depth)?;
    if pixels.is_depth() != depth {
        return Err(FitError::Kind {
            found: if depth { "colour" } else { "depth" },
            expected: spec.encoding.clone(),
        });
    }
    Ok(raw_frame(pixels, spec))
}

/// An image of an observation as a raw frame of `spec`'s camera (compressed ones decoded).
fn fit_frame(img: &ImageFrame, spec: &CameraSpec) -> Result<ImageFrame, FitError> {
    let depth = spec.encoding == "16UC1";
    let pixels = frame_pixels(img, depth)?;
    Ok(raw_frame(pixels, spec))
}

/// `obs` with its images at the model's sizes.
pub fn fit_observation(obs: &Observation, cameras: &[CameraSpec]) -> Result<Observation, FitError> {
    let mut images = Vec::new();
    for spec in cameras {
        let depth = spec.encoding == "16UC1";
        let img = obs
            .images
            .iter()
            .find(|i| i.camera == spec.camera && is_depth_frame(i) == Some(depth))
            .ok_or_else(|| FitError::Missing {
                encoding: spec.encoding.clone(),
                camera: spec.camera.clone(),
            })?;
        images.push(fit_frame(img, spec).map_err(|e| FitError::Camera {
            camera: spec.camera.clone(),
            source: Box::new(e),
        })?);
    }
    Ok(Observation {
        robot_obs: obs.robot_obs.clone(),
        scene_obs: obs.scene_obs.clone(),
        images,
    })
}

/// The goal as an observation the model reads. `datasets` is the dataset root for
/// [`Goal::EpisodeFrame`] goals; `rate_hz` the model's rate (the derived dataset to read).
pub fn resolve(
    goal: &Goal,
    cameras: &[CameraSpec],
    datasets: Option<&Path>,
    rate_hz: u32,
) -> Result<Observation, GoalError> {
    match goal {
        Goal::Observation { observation } => {
            fit_observation(observation, cameras).map_err(|e| GoalError(e.to_string()))
        }
        Goal::Scene { scene } => {
            if !cameras.is_empty() {
                return Err(GoalError(
                    "a simulator state gives no images; this model reads cameras — send the \
                     rendered goal as an observation goal"
                        .into(),
                ));
            }
            Ok(Observation {
                robot_obs: robot_obs_of_scene(scene)
                    .iter()
                    .map(|&v| v as f32)
                    .collect(),
                scene_obs: scene_obs(scene).1.iter().map(|&v| v as f32).collect(),
                images: Vec::new(),
            })
        }
        Goal::EpisodeFrame {
            dataset,
            episode_id,
            frame_index,
        } => {
            let root = datasets.ok_or_else(|| {
                GoalError("episode-frame goals need the server's --datasets root".into())
            })?;
            taco_proto::validate_id("dataset", dataset).map_err(|e| GoalError(e.to_string()))?;
            taco_proto::validate_id("episode", episode_id).map_err(|e| GoalError(e.to_string()))?;
            let path = root
                .join(dataset)
                .join("derived")
                .join(format!("{rate_hz}hz"))
                .join(format!("{episode_id}.mcap"));
            let mut step = None;
            // In the model's camera order, whatever the file's.
            let mut images: Vec<Option<ImageFrame>> = vec![None; cameras.len()];
            taco_dataset::derived::for_each_item(&path, |item| {
                match item {
                    taco_dataset::derived::DerivedItem::Step(s) if s.seq == *frame_index => {
                        step = Some(s);
                    }
                    taco_dataset::derived::DerivedItem::Frame {
                        stream,
                        seq,
                        encoding,
                        data,
                    } if seq == *frame_index => {
                        for (slot, spec) in images.iter_mut().zip(cameras) {
                            let kind = if spec.encoding == "16UC1" {
                                "depth"
                            } else {
                                "rgb"
                            };
                            if stream == format!("{}/{kind}", spec.camera) {
                                *slot = Some(fit_wire_image(encoding, data, spec)?);
                            }
                        }
                    }
                    _ => {}
                }
                Ok(())
            })
            .map_err(|e| GoalError(e.to_string()))?;
            let step = step
                .ok_or_else(|| GoalError(format!("{}: no step {frame_index}", path.display())))?;
            let images = images
                .into_iter()
                .collect::<Option<Vec<_>>>()
                .ok_or_else(|| {
                    GoalError(format!(
                        "{}: step {frame_index} lacks camera frames the model reads",
                        path.display()
                    ))
                })?;
            Ok(Observation {
                robot_obs: step.robot_obs.iter().map(|&v| v as f32).collect(),
                scene_obs: step.scene_obs.iter().map(|&v| v as f32).collect(),
                images,
            })
        }
    }
}
