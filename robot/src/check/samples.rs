//! What a phase's recorded states say: positions, distances, and a step's progress along
//! its axis, for the judgements in `analysis`.

use nalgebra::{Isometry3, Vector3};
use taco_proto::RobotState;
use taco_proto::na::isometry;

/// A state as recorded: seconds since the phase began, the message.
pub(crate) type Sample = (f64, RobotState);

pub(crate) fn pos(s: &RobotState) -> Vector3<f64> {
    Vector3::from(s.base_from_tcp.pos_m)
}

pub(crate) fn max_distance_mm(samples: &[Sample], from: &Vector3<f64>) -> f64 {
    samples
        .iter()
        .map(|(_, s)| (pos(s) - from).norm() * 1e3)
        .fold(0.0, f64::max)
}

/// Mean of the last few samples' positions (the settled end of a step).
fn end_position(samples: &[Sample]) -> Option<Vector3<f64>> {
    let tail = &samples[samples.len().saturating_sub(5)..];
    if tail.is_empty() {
        return None;
    }
    Some(tail.iter().map(|(_, s)| pos(s)).sum::<Vector3<f64>>() / tail.len() as f64)
}

pub(crate) fn translation_step(
    samples: &[Sample],
    home: &Isometry3<f64>,
    target: &Isometry3<f64>,
) -> Option<(Vec<(f64, f64)>, f64)> {
    let delta = target.translation.vector - home.translation.vector;
    let step = delta.norm();
    if step <= 0.0 {
        return None;
    }
    let dir = delta / step;
    let progress = samples
        .iter()
        .map(|(t, s)| (*t, (pos(s) - home.translation.vector).dot(&dir) / step))
        .collect();
    let end = end_position(samples)?;
    Some((progress, (end - target.translation.vector).norm() * 1e3))
}

pub(crate) fn rotation_step(
    samples: &[Sample],
    home: &Isometry3<f64>,
    axis: &Vector3<f64>,
    step_rad: f64,
    target: &Isometry3<f64>,
) -> Option<(Vec<(f64, f64)>, f64)> {
    let progress = samples
        .iter()
        .map(|(t, s)| {
            let r = isometry(&s.base_from_tcp).rotation * home.rotation.inverse();
            (*t, r.scaled_axis().dot(axis) / step_rad)
        })
        .collect();
    let tail = &samples[samples.len().saturating_sub(5)..];
    let err = tail
        .iter()
        .map(|(_, s)| {
            isometry(&s.base_from_tcp)
                .rotation
                .angle_to(&target.rotation)
        })
        .sum::<f64>()
        / tail.len().max(1) as f64;
    (!tail.is_empty()).then_some((progress, err.to_degrees()))
}

/// When the gripper width stopped changing (within 1 mm of its final value), s.
pub(crate) fn settle_time(samples: &[Sample]) -> Option<f64> {
    let last = samples.last()?.1.gripper_width_m;
    let mut settled_at = None;
    for (t, s) in samples {
        if (s.gripper_width_m - last).abs() < 1e-3 {
            settled_at.get_or_insert(*t);
        } else {
            settled_at = None;
        }
    }
    settled_at
}
