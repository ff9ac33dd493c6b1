//! What the simulator publishes after each tick, in one place, so that the live node and the
//! fast generator put the same messages on the same keys.

use taco_proto::{
    CameraCalibration, EncodeError, FrameTransform, KeyError, Keys, RawImage, RobotState,
    SceneState, WireMessage,
};

use crate::cameras::{self, Cameras};
use crate::scene::Scene;

/// One message of a tick. `camera` indexes [`Cameras::rigs`].
#[derive(Debug, Clone, PartialEq)]
pub enum Outgoing {
    State(RobotState),
    Scene(SceneState),
    Rgb {
        camera: usize,
        image: RawImage,
    },
    Depth {
        camera: usize,
        image: RawImage,
    },
    Calibration {
        camera: usize,
        calibration: CameraCalibration,
    },
    Extrinsics {
        camera: usize,
        transform: FrameTransform,
    },
}

impl Outgoing {
    /// The key it is published on.
    pub fn key(&self, keys: &Keys, cams: &Cameras) -> Result<String, KeyError> {
        let name = |i: usize| cams.rigs()[i.min(1)].name;
        match self {
            Outgoing::State(_) => Ok(keys.robot_state()),
            Outgoing::Scene(_) => Ok(keys.sim_scene()),
            Outgoing::Rgb { camera, .. } => keys.camera_rgb(name(*camera)),
            Outgoing::Depth { camera, .. } => keys.camera_depth(name(*camera)),
            Outgoing::Calibration { camera, .. } => keys.camera_calibration(name(*camera)),
            Outgoing::Extrinsics { camera, .. } => keys.camera_extrinsics(name(*camera)),
        }
    }

    pub fn encoding(&self) -> &'static str {
        match self {
            Outgoing::State(_) => RobotState::ENCODING,
            Outgoing::Scene(_) => SceneState::ENCODING,
            Outgoing::Rgb { .. } | Outgoing::Depth { .. } => RawImage::ENCODING,
            Outgoing::Calibration { .. } => CameraCalibration::ENCODING,
            Outgoing::Extrinsics { .. } => FrameTransform::ENCODING,
        }
    }

    pub fn encode(&self) -> Result<Vec<u8>, EncodeError> {
        match self {
            Outgoing::State(m) => m.encode(),
            Outgoing::Scene(m) => m.encode(),
            Outgoing::Rgb { image, .. } | Outgoing::Depth { image, .. } => image.encode(),
            Outgoing::Calibration { calibration, .. } => calibration.encode(),
            Outgoing::Extrinsics { transform, .. } => transform.encode(),
        }
    }
}

/// The messages after a tick stamped `stamp_ns`: robot state, scene snapshot, both cameras'
/// RGB and depth, and with `with_calibration` each camera's calibration and extrinsics.
pub fn tick_outputs(
    scene: &mut Scene,
    cams: &mut Cameras,
    stamp_ns: u64,
    with_calibration: bool,
    out: &mut Vec<Outgoing>,
) {
    out.clear();
    out.push(Outgoing::State(scene.robot_state(stamp_ns)));
    out.push(Outgoing::Scene(scene.snapshot(stamp_ns)));
    cams.prepare(scene);
    for camera in 0..cams.rigs().len() {
        let id = cams.rigs()[camera].frame_id();
        let frame = cams.render_one(camera, scene);
        out.push(Outgoing::Rgb {
            camera,
            image: cameras::rgb_message(frame, &id, stamp_ns),
        });
        out.push(Outgoing::Depth {
            camera,
            image: cameras::depth_message(frame, &id, stamp_ns),
        });
        if with_calibration {
            let rig = &cams.rigs()[camera];
            out.push(Outgoing::Calibration {
                camera,
                calibration: rig.calibration(stamp_ns),
            });
            out.push(Outgoing::Extrinsics {
                camera,
                transform: rig.extrinsics(stamp_ns),
            });
        }
    }
}
