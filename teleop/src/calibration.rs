//! Calibration: where the robot base's axes are in VR tracking space.
//!
//! The seed paper's gesture: press grip (the start position is recorded), move the controller
//! along the robot's +x, press menu. VR tracking space has y up (gravity), so the only unknown
//! rotation is the yaw about that axis: the horizontal part of the displacement is the robot's
//! +x, tracking +y is the robot's +z, and the robot's +y completes a right-handed frame. Only
//! the rotation matters: the clutch maps displacements, so the origin is never needed.

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Shortest accepted calibration move, metres (horizontal).
pub const MIN_DISPLACEMENT_M: f64 = 0.05;

/// A calibration: the rotation from VR tracking axes to robot base axes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// Stable id, recorded with each episode: `cal-<stamp_ns>`.
    pub id: String,
    pub robot: String,
    /// `base_from_tracking` rotation as a quaternion (x, y, z, w).
    pub base_from_tracking_xyzw: [f64; 4],
    /// Heading of the robot's +x in the tracking x–z plane, `atan2(−dz, dx)` (0 = tracking
    /// +x); for people reading the file, the quaternion is what is used.
    pub yaw_rad: f64,
    /// The horizontal length of the gesture, metres.
    pub displacement_m: f64,
    pub created_ns: u64,
}

/// Why a calibration was refused or could not be stored.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    #[error(
        "calibration refused: the controller moved {displacement_m:.3} m horizontally; move it at least {min:.2} m along the robot's +x",
        min = MIN_DISPLACEMENT_M
    )]
    TooShort { displacement_m: f64 },
    #[error("calibration refused: the gesture contains non-finite positions")]
    NonFinite,
    #[error("{op} {path}: {source}")]
    Io {
        op: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is not a calibration file: {reason}")]
    Corrupt { path: PathBuf, reason: String },
    /// The calibration's JSON did not parse (or, when saving, did not serialize).
    #[error("{path} is not a calibration file: {source}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
}

impl Calibration {
    /// The calibration from the gesture's start and end controller positions (tracking frame).
    pub fn from_gesture(
        robot: &str,
        start: [f64; 3],
        end: [f64; 3],
        created_ns: u64,
    ) -> Result<Self, CalibrationError> {
        if start.iter().chain(&end).any(|v| !v.is_finite()) {
            return Err(CalibrationError::NonFinite);
        }
        // Tracking y is up; the horizontal plane is x–z.
        let d = Vector3::new(end[0] - start[0], 0.0, end[2] - start[2]);
        let displacement_m = d.norm();
        if displacement_m < MIN_DISPLACEMENT_M {
            return Err(CalibrationError::TooShort { displacement_m });
        }
        let x = d / displacement_m;
        let z = Vector3::y();
        let y = z.cross(&x);
        // Columns: the robot's axes in tracking coordinates.
        let tracking_from_base =
            Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
        let q = UnitQuaternion::from_rotation_matrix(&tracking_from_base.inverse());
        Ok(Self {
            id: format!("cal-{created_ns}"),
            robot: robot.to_owned(),
            base_from_tracking_xyzw: [q.i, q.j, q.k, q.w],
            yaw_rad: (-d.z).atan2(d.x),
            displacement_m,
            created_ns,
        })
    }

    /// Rotation from tracking axes to base axes.
    pub fn base_from_tracking(&self) -> UnitQuaternion<f64> {
        let [x, y, z, w] = self.base_from_tracking_xyzw;
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z))
    }

    /// `<dir>/<robot>.json`.
    pub fn path(dir: &Path, robot: &str) -> PathBuf {
        dir.join(format!("{robot}.json"))
    }

    /// Writes the calibration atomically (temp file, sync, rename).
    pub fn save(&self, dir: &Path) -> Result<PathBuf, CalibrationError> {
        let io = |op, path: &Path| {
            let path = path.to_owned();
            move |source| CalibrationError::Io { op, path, source }
        };
        std::fs::create_dir_all(dir).map_err(io("creating", dir))?;
        let path = Self::path(dir, &self.robot);
        let tmp = path.with_extension("json.tmp");
        let json = serde_json::to_vec_pretty(self).map_err(|source| CalibrationError::Json {
            path: path.clone(),
            source,
        })?;
        {
            use std::io::Write as _;
            let mut f = std::fs::File::create(&tmp).map_err(io("creating", &tmp))?;
            f.write_all(&json).map_err(io("writing", &tmp))?;
            f.sync_all().map_err(io("syncing", &tmp))?;
        }
        std::fs::rename(&tmp, &path).map_err(io("renaming", &tmp))?;
        Ok(path)
    }

    /// The saved calibration of `robot`, if there is one.
    pub fn load(dir: &Path, robot: &str) -> Result<Option<Self>, CalibrationError> {
        let path = Self::path(dir, robot);
        let bytes = match std::fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(source) => {
                return Err(CalibrationError::Io {
                    op: "reading",
                    path,
                    source,
                });
            }
        };
        let cal: Self =
            serde_json::from_slice(&bytes).map_err(|source| CalibrationError::Json {
                path: path.clone(),
                source,
            })?;
        let q = cal.base_from_tracking_xyzw;
        let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        if !(q.iter().all(|v| v.is_finite()) && (norm - 1.0).abs() < 1e-6) {
            return Err(CalibrationError::Corrupt {
                path,
                reason: "the rotation is not a unit quaternion".into(),
            });
        }
        if cal.robot != robot {
            return Err(CalibrationError::Corrupt {
                path,
                reason: format!("it is the calibration of robot {:?}", cal.robot),
            });
        }
        // Yaw only: tracking up must be the robot's up.
        let up = cal.base_from_tracking() * Vector3::y();
        if (up - Vector3::z()).norm() > 1e-6 {
            return Err(CalibrationError::Corrupt {
                path,
                reason: "the rotation is not a yaw about the vertical".into(),
            });
        }
        Ok(Some(cal))
    }
}
