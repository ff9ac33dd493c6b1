//! How an episode's TCP moved, read off an even sample of its robot states: the extent of
//! the TCP and the gripper (behind the `still` flag) and the 99th percentile of the TCP's
//! jerk (behind `jerky`). Cached per file version (the key changes whenever the file does): the
//! list asks for every episode's figures each time it is shown.

use serde::Serialize;
use taco_proto::{RobotState, WireMessage as _};

use super::{Episodes, File};

/// An episode whose TCP stays within this box (each axis) and whose gripper does not move is
/// `still`, metres.
pub const STILL_RANGE_M: f64 = 0.02;
/// An episode whose 99th-percentile TCP jerk exceeds this is `jerky`, m/s³.
pub const JERKY_P99_M_S3: f64 = 400.0;
/// Chunks read to judge motion (evenly spread; all of them for short episodes).
const QUALITY_CHUNKS: usize = 24;

/// How the TCP moved, from the robot states of (a sample of) the episode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Motion {
    /// Largest extent of the TCP positions along one axis, m.
    pub tcp_range_m: f64,
    pub gripper_range_m: f64,
    /// 99th percentile of |jerk| between consecutive states, m/s³.
    pub jerk_p99_m_s3: f64,
    pub states_read: u64,
}

fn percentile(mut xs: Vec<f64>, q: f64) -> f64 {
    if xs.is_empty() {
        return 0.0;
    }
    xs.sort_by(f64::total_cmp);
    let i = ((xs.len() - 1) as f64 * q).round() as usize;
    xs[i.min(xs.len() - 1)]
}

/// Motion figures from consecutive robot states (`runs`: states of one chunk each, in order;
/// jerk is only taken inside a run, never across a skipped stretch).
pub fn motion_of(runs: &[Vec<(u64, [f64; 3], f64)>]) -> Option<Motion> {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    let (mut g_lo, mut g_hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut jerks = Vec::new();
    let mut n = 0u64;
    for run in runs {
        for (_, p, g) in run {
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
            g_lo = g_lo.min(*g);
            g_hi = g_hi.max(*g);
            n += 1;
        }
        for w in run.windows(4) {
            let dt: Vec<f64> = w
                .windows(2)
                .map(|p| (p[1].0 as f64 - p[0].0 as f64) / 1e9)
                .collect();
            if dt.iter().any(|d| *d <= 1e-4 || *d > 0.2) {
                continue;
            }
            let v: Vec<[f64; 3]> = (0..3)
                .map(|i| std::array::from_fn(|a| (w[i + 1].1[a] - w[i].1[a]) / dt[i]))
                .collect();
            let acc: Vec<[f64; 3]> = (0..2)
                .map(|i| {
                    let h = (dt[i] + dt[i + 1]) / 2.0;
                    std::array::from_fn(|a| (v[i + 1][a] - v[i][a]) / h)
                })
                .collect();
            let h = (dt[0] + 2.0 * dt[1] + dt[2]) / 4.0;
            let j: f64 = (0..3)
                .map(|a| ((acc[1][a] - acc[0][a]) / h).powi(2))
                .sum::<f64>()
                .sqrt();
            jerks.push(j);
        }
    }
    (n > 0).then(|| Motion {
        tcp_range_m: (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max),
        gripper_range_m: g_hi - g_lo,
        jerk_p99_m_s3: percentile(jerks, 0.99),
        states_read: n,
    })
}

impl Episodes {
    /// Motion figures of an episode's raw file (cached per file version).
    pub(super) fn motion(&self, file: &File) -> Option<Motion> {
        if let Some(m) = self.motion.get(&file.opened.key) {
            return m;
        }
        let m = (|| {
            let state = Self::channel_ending(&file.index, "/robot/state")?;
            let per_chunk = file.index.channels.get(&state)?.messages as usize
                / file.index.chunk_count().max(1);
            let (runs, _) = self
                .messages(
                    file,
                    &[state],
                    0,
                    u64::MAX,
                    QUALITY_CHUNKS * per_chunk.max(1),
                    QUALITY_CHUNKS,
                )
                .ok()?;
            let runs: Vec<Vec<(u64, [f64; 3], f64)>> = runs
                .iter()
                .map(|run| {
                    run.iter()
                        .filter_map(|m| RobotState::decode(&m.data).ok())
                        .map(|s| (s.stamp_ns, s.base_from_tcp.pos_m, s.gripper_width_m))
                        .filter(|(_, p, g)| p.iter().all(|v| v.is_finite()) && g.is_finite())
                        .collect()
                })
                .collect();
            motion_of(&runs)
        })();
        self.motion.put(file.opened.key.clone(), m);
        m
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn motion_tells_still_smooth_and_jerky_apart() {
        let dt = 33_333_333u64;
        let run = |f: &dyn Fn(f64) -> f64| -> Vec<(u64, [f64; 3], f64)> {
            (0..60)
                .map(|i| {
                    let t = i as f64 * dt as f64 / 1e9;
                    (i * dt, [f(t), 0.0, 0.0], 0.04)
                })
                .collect()
        };
        let still = motion_of(&[run(&|_| 0.3)]).unwrap();
        assert!(still.tcp_range_m < 1e-12 && still.jerk_p99_m_s3 < 1e-6);
        let smooth = motion_of(&[run(&|t| 0.3 + 0.1 * (t * 2.0).sin())]).unwrap();
        assert!(smooth.tcp_range_m > STILL_RANGE_M);
        assert!(smooth.jerk_p99_m_s3 < JERKY_P99_M_S3 / 10.0, "{smooth:?}");
        // A 1 cm tremor every other tick.
        let jerky = motion_of(&[run(&|t| 0.3 + 0.01 * ((t * 30.0).round() % 2.0))]).unwrap();
        assert!(jerky.jerk_p99_m_s3 > JERKY_P99_M_S3, "{jerky:?}");
        assert!(motion_of(&[]).is_none());
    }
}
