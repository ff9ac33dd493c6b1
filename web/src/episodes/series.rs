//! Time series of one view over a window: robot observations, actions and the gripper (raw),
//! plus relative actions (derived), at most `max_points` per group. A window that holds more
//! than a request may read is answered from chunks spread evenly over it while a background
//! scan (`scan.rs`) reads the whole file once; later requests are thinned from the scan.

use std::sync::Arc;

use serde::{Deserialize, Serialize};
use taco_proto::conventions::robot_obs;
use taco_proto::{DerivedStep, EeCommand, RobotState, WireMessage as _};

use super::scan::Scan;
use super::{Episodes, View, secs, to_ns};
use crate::error::ApiError;
use crate::mcap_index::{McapIndex, Msg};

/// Most chunks decompressed for one sampled series answer (~0.3 s on a laptop core).
const SAMPLE_CHUNKS: usize = 64;
/// Most series points asked for in one request.
const MAX_POINTS: usize = 20_000;

/// Labels of `robot_obs` (CALVIN layout).
pub const ROBOT_OBS_LABELS: [&str; 15] = [
    "tcp_x",
    "tcp_y",
    "tcp_z",
    "tcp_rx",
    "tcp_ry",
    "tcp_rz",
    "gripper_width",
    "j1",
    "j2",
    "j3",
    "j4",
    "j5",
    "j6",
    "j7",
    "gripper_action",
];
/// Labels of absolute and relative actions.
pub const ACTION_LABELS: [&str; 7] = ["x", "y", "z", "rx", "ry", "rz", "gripper"];

/// Query of a series request.
#[derive(Debug, Clone, Deserialize)]
pub struct SeriesQuery {
    pub view: Option<String>,
    pub from_s: Option<f64>,
    pub to_s: Option<f64>,
    pub max_points: Option<usize>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SeriesGroup {
    pub name: String,
    pub labels: Vec<String>,
    pub t_s: Vec<f64>,
    /// One column per label.
    pub values: Vec<Vec<Option<f64>>>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Series {
    pub view: String,
    pub from_s: f64,
    pub to_s: f64,
    /// False when the answer is a sample of the window (ask for a narrower one for detail).
    pub complete: bool,
    pub groups: Vec<SeriesGroup>,
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// The samples of `groups` within `[from_s, to_s]`, at most `max_points` per group (every
/// k-th, the last kept).
fn thin(groups: &[SeriesGroup], from_s: f64, to_s: f64, max_points: usize) -> Vec<SeriesGroup> {
    groups
        .iter()
        .map(|g| {
            let lo = g.t_s.partition_point(|t| *t < from_s);
            let hi = g.t_s.partition_point(|t| *t <= to_s);
            let n = hi.saturating_sub(lo);
            let stride = n.div_ceil(max_points.max(1)).max(1);
            let pick: Vec<usize> = (lo..hi)
                .filter(|i| (i - lo) % stride == 0 || *i + 1 == hi)
                .collect();
            SeriesGroup {
                name: g.name.clone(),
                labels: g.labels.clone(),
                t_s: pick.iter().map(|&i| g.t_s[i]).collect(),
                values: g
                    .values
                    .iter()
                    .map(|col| pick.iter().map(|&i| col[i]).collect())
                    .collect(),
            }
        })
        .collect()
}

impl Episodes {
    /// The plot groups of `runs` (messages of a view's series channels), times in seconds
    /// from `origin` on the raw file's clock (`offset_ns` is added to derived stamps).
    pub(super) fn decode_groups(
        view: View,
        index: &McapIndex,
        runs: &[Vec<Msg>],
        origin: u64,
        offset_ns: i64,
    ) -> Vec<SeriesGroup> {
        let group = |name: &str, labels: &[&str]| SeriesGroup {
            name: name.to_owned(),
            labels: labels.iter().map(|l| (*l).to_owned()).collect(),
            t_s: Vec::new(),
            values: vec![Vec::new(); labels.len()],
        };
        let push = |g: &mut SeriesGroup, t: f64, row: &[f64]| {
            g.t_s.push(t);
            for (col, v) in g.values.iter_mut().zip(row) {
                col.push(finite(*v));
            }
        };
        match view {
            View::Raw => {
                let state = Self::channel_ending(index, "/robot/state");
                let mut obs = group("robot_obs", &ROBOT_OBS_LABELS);
                let mut actions = group("actions", &ACTION_LABELS);
                let mut gripper = group("gripper", &["width_m", "action"]);
                for m in runs.iter().flatten() {
                    let t = secs(m.log_time_ns, origin);
                    if Some(m.channel_id) == state {
                        if let Ok(s) = RobotState::decode(&m.data) {
                            push(&mut obs, t, &robot_obs(&s));
                            let g = [s.gripper_width_m, f64::from(s.gripper_action)];
                            push(&mut gripper, t, &g);
                        }
                    } else if let Ok(c) = EeCommand::decode(&m.data) {
                        let e =
                            taco_proto::conventions::euler_xyz_from_quat(c.base_from_tcp.quat_xyzw);
                        let p = c.base_from_tcp.pos_m;
                        let g = f64::from(c.gripper_action);
                        push(&mut actions, t, &[p[0], p[1], p[2], e[0], e[1], e[2], g]);
                    }
                }
                vec![obs, actions, gripper]
            }
            View::Derived(_) => {
                let mut obs = group("robot_obs", &ROBOT_OBS_LABELS);
                let mut actions = group("actions", &ACTION_LABELS);
                let mut world = group("rel_actions_world", &ACTION_LABELS);
                let mut tcp = group("rel_actions_gripper", &ACTION_LABELS);
                let mut gripper = group("gripper", &["width_m", "action"]);
                for m in runs.iter().flatten() {
                    let Ok(s) = DerivedStep::decode(&m.data) else {
                        continue;
                    };
                    let t = secs(m.log_time_ns.saturating_add_signed(offset_ns), origin);
                    push(&mut obs, t, &s.robot_obs);
                    push(&mut actions, t, &s.actions);
                    push(&mut world, t, &s.rel_actions_world);
                    push(&mut tcp, t, &s.rel_actions_gripper);
                    let width = s.robot_obs.get(6).copied().unwrap_or(f64::NAN);
                    let action = s.actions.get(6).copied().unwrap_or(f64::NAN);
                    push(&mut gripper, t, &[width, action]);
                }
                vec![obs, actions, world, tcp, gripper]
            }
        }
    }

    /// The channels a view's plots come from.
    pub(super) fn series_channels(view: View, index: &McapIndex) -> Result<Vec<u16>, ApiError> {
        Ok(match view {
            View::Raw => ["/robot/state", "/robot/cmd"]
                .into_iter()
                .filter_map(|s| Self::channel_ending(index, s))
                .collect(),
            View::Derived(_) => vec![
                index
                    .channel(taco_dataset::derived::STEP_TOPIC)
                    .map(|c| c.id)
                    .ok_or_else(|| ApiError::Broken("the derived file has no steps".into()))?,
            ],
        })
    }

    /// Time series of one view over a window, at most `max_points` per group. Read from every
    /// chunk of the window when that fits the budget; else from chunks spread evenly over it
    /// (`complete: false`, each point still a real sample) while a background scan reads the
    /// whole file once — later requests are answered from it, complete, thinned to
    /// `max_points`.
    pub fn series(
        self: &Arc<Self>,
        dataset: &str,
        id: &str,
        q: &SeriesQuery,
    ) -> Result<Series, ApiError> {
        let listed = self.listed(dataset, id)?;
        let view = Self::view_of(&listed, q.view.as_deref())?;
        let origin = self.origin_ns(&listed)?;
        let offset = self.view_offset_ns(&listed, view)?;
        let file = self.open(dataset, &listed.id, view)?;
        let from_s = q
            .from_s
            .filter(|v| v.is_finite())
            .unwrap_or(f64::NEG_INFINITY);
        let to_s = q.to_s.filter(|v| v.is_finite()).unwrap_or(f64::INFINITY);
        if from_s > to_s {
            return Err(ApiError::BadRequest("from_s is after to_s".into()));
        }
        let max_points = q.max_points.unwrap_or(2000).clamp(10, MAX_POINTS);
        let (first_s, last_s) = (
            secs(file.index.start_ns, origin).min(0.0),
            secs(file.index.end_ns, origin),
        );
        let span = |groups| Series {
            view: view.name(),
            from_s: if from_s.is_finite() { from_s } else { first_s },
            to_s: if to_s.is_finite() { to_s } else { last_s },
            complete: true,
            groups,
        };
        let scan_key = format!("{}#{}", file.opened.key, view.name());
        if let Some(Scan::Done(all)) = self.scans.get(&scan_key) {
            return Ok(span(thin(&all.groups, from_s, to_s, max_points)));
        }
        let channels = Self::series_channels(view, &file.index)?;
        // The window in the view file's own clock.
        let shift = |t_s: f64, dflt: u64| {
            if t_s.is_finite() {
                to_ns(t_s, origin).saturating_add_signed(-offset)
            } else {
                dflt
            }
        };
        let (from_ns, to) = (shift(from_s, 0), shift(to_s, u64::MAX));
        let budget = if view == View::Raw {
            max_points * 2
        } else {
            max_points
        };
        let (runs, complete) =
            self.messages(&file, &channels, from_ns, to, budget, SAMPLE_CHUNKS)?;
        let groups = Self::decode_groups(view, &file.index, &runs, origin, offset);
        if !complete {
            let mut scan_channels = channels;
            if view == View::Raw {
                scan_channels.extend(Self::channel_ending(&file.index, "/teleop/event"));
            }
            self.start_scan(scan_key, file, scan_channels, view, origin, offset);
        }
        Ok(Series {
            complete,
            ..span(groups)
        })
    }
}
