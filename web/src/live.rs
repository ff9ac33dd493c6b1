//! The live view's state: the newest teleop and collector status of every robot, the newest
//! frame of every camera (only the newest: a slow browser never sees a backlog), and every
//! policy server's status, each with when it arrived — fed by [`crate::node`]'s subscriptions.
//! Also the record buttons' events, the same `TeleopEvent`s the VR menu button sends.

use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex, PoisonError};

use serde::Serialize;
use taco_proto::{
    CollectorStatus, PolicyStatus, SafetyCounters, TeleopEvent, TeleopEventKind, TeleopStatus,
    WireMessage,
};

/// Frames kept per camera to measure its rate (one second at 30 Hz, and some).
const RATE_WINDOW: usize = 45;

/// The newest frame of one camera.
#[derive(Debug, Clone)]
pub struct LatestFrame {
    pub encoding: String,
    pub data: Arc<[u8]>,
    pub received_ns: u64,
    arrivals_ns: VecDeque<u64>,
}

#[derive(Debug, Default)]
struct Inner {
    teleop: BTreeMap<String, (TeleopStatus, u64)>,
    collector: BTreeMap<String, (CollectorStatus, u64)>,
    cameras: BTreeMap<(String, String), LatestFrame>,
    policies: BTreeMap<String, (PolicyStatus, u64)>,
    /// Per robot: the newest safety intervention (the counter that rose) and when.
    interventions: BTreeMap<String, (&'static str, u64)>,
    /// Per robot: when this dashboard saw the running episode start.
    recording_since: BTreeMap<String, u64>,
    event_seq: u64,
}

/// What a headset's HUD shows of its robot, as of a moment.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct HudFacts {
    /// The newest teleop status and its age, seconds.
    pub teleop: Option<(TeleopStatus, f64)>,
    /// How long the running episode has been recording, seconds (from the collector).
    pub episode_s: Option<f64>,
    /// The newest safety intervention: the counter's name and its age, seconds.
    pub last_intervention: Option<(&'static str, f64)>,
}

/// The counter that rose between two teleop statuses, if any (the first in a fixed order).
fn rose(before: &SafetyCounters, after: &SafetyCounters) -> Option<&'static str> {
    [
        (
            "workspace_clamps",
            before.workspace_clamps,
            after.workspace_clamps,
        ),
        ("step_clamps", before.step_clamps, after.step_clamps),
        (
            "tracking_jumps",
            before.tracking_jumps,
            after.tracking_jumps,
        ),
        ("stale_inputs", before.stale_inputs, after.stale_inputs),
        (
            "rejected_inputs",
            before.rejected_inputs,
            after.rejected_inputs,
        ),
        (
            "refused_engages",
            before.refused_engages,
            after.refused_engages,
        ),
    ]
    .into_iter()
    .find_map(|(name, b, a)| (a > b).then_some(name))
}

/// What the live page polls.
#[derive(Debug, Clone, Serialize)]
pub struct LiveSnapshot {
    pub robots: Vec<RobotLive>,
    pub policies: Vec<PolicyLive>,
}

#[derive(Debug, Clone, Serialize)]
pub struct RobotLive {
    pub robot: String,
    pub teleop: Option<TeleopStatus>,
    pub teleop_age_s: Option<f64>,
    pub collector: Option<CollectorStatus>,
    pub collector_age_s: Option<f64>,
    pub cameras: Vec<CameraLive>,
}

#[derive(Debug, Clone, Serialize)]
pub struct CameraLive {
    pub stream: String,
    pub age_s: f64,
    pub hz: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct PolicyLive {
    pub name: String,
    pub age_s: f64,
    pub status: PolicyStatus,
}

/// The live state, shared by the subscriptions and the handlers.
#[derive(Debug, Default)]
pub struct Live {
    inner: Mutex<Inner>,
}

fn age_s(now_ns: u64, at_ns: u64) -> f64 {
    now_ns.saturating_sub(at_ns) as f64 / 1e9
}

/// The segments of a key after the namespace: `taco/r1/camera/static/rgb` → `[r1, camera, …]`.
fn segments<'a>(key: &'a str, namespace: &str) -> Option<Vec<&'a str>> {
    Some(
        key.strip_prefix(namespace)?
            .strip_prefix('/')?
            .split('/')
            .collect(),
    )
}

/// Decodes a status message and keeps it as the newest of `key`; `false` when malformed.
fn keep<M: WireMessage>(
    map: &mut BTreeMap<String, (M, u64)>,
    key: &str,
    encoding: &str,
    payload: &[u8],
    at_ns: u64,
) -> bool {
    match taco_proto::decode::<M>(encoding, payload) {
        Ok(m) => {
            map.insert(key.to_owned(), (m, at_ns));
            true
        }
        Err(_) => false,
    }
}

impl Live {
    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Takes one sample of the subscribed keys; anything malformed or unknown is ignored
    /// (and reported as `false`).
    pub fn observe(
        &self,
        namespace: &str,
        key: &str,
        encoding: &str,
        payload: &[u8],
        at_ns: u64,
    ) -> bool {
        let Some(seg) = segments(key, namespace) else {
            return false;
        };
        let mut inner = self.lock();
        match seg.as_slice() {
            [robot, "teleop", "status"] => {
                let before = inner.teleop.get(*robot).map(|(s, _)| s.counters.clone());
                let kept = keep(&mut inner.teleop, robot, encoding, payload, at_ns);
                let after = inner.teleop.get(*robot).map(|(s, _)| &s.counters);
                if kept
                    && let (Some(b), Some(a)) = (before, after)
                    && let Some(kind) = rose(&b, a)
                {
                    inner
                        .interventions
                        .insert((*robot).to_owned(), (kind, at_ns));
                }
                kept
            }
            [robot, "collector", "status"] => {
                let was = inner
                    .collector
                    .get(*robot)
                    .map(|(s, _)| s.episode_id.clone());
                let kept = keep(&mut inner.collector, robot, encoding, payload, at_ns);
                let now = inner
                    .collector
                    .get(*robot)
                    .map(|(s, _)| (s.recording, s.episode_id.clone()));
                match now {
                    Some((true, id)) if kept && was.as_ref() != Some(&id) => {
                        inner.recording_since.insert((*robot).to_owned(), at_ns);
                    }
                    Some((false, _)) => {
                        inner.recording_since.remove(*robot);
                    }
                    _ => {}
                }
                kept
            }
            ["policies", name, "status"] => {
                keep(&mut inner.policies, name, encoding, payload, at_ns)
            }
            [robot, "camera", name, kind @ ("rgb" | "depth")] => {
                let k = ((*robot).to_owned(), format!("{name}/{kind}"));
                let frame = inner.cameras.entry(k).or_insert_with(|| LatestFrame {
                    encoding: String::new(),
                    data: Arc::from(Vec::new()),
                    received_ns: 0,
                    arrivals_ns: VecDeque::new(),
                });
                encoding.clone_into(&mut frame.encoding);
                frame.data = Arc::from(payload);
                frame.received_ns = at_ns;
                frame.arrivals_ns.push_back(at_ns);
                while frame.arrivals_ns.len() > RATE_WINDOW {
                    frame.arrivals_ns.pop_front();
                }
                true
            }
            _ => false,
        }
    }

    /// The newest frame of a robot's camera stream.
    pub fn frame(&self, robot: &str, stream: &str) -> Option<LatestFrame> {
        self.lock()
            .cameras
            .get(&(robot.to_owned(), stream.to_owned()))
            .cloned()
    }

    /// What a headset's HUD shows of `robot`, as of `now_ns`.
    pub fn hud(&self, robot: &str, now_ns: u64) -> HudFacts {
        let inner = self.lock();
        HudFacts {
            teleop: inner
                .teleop
                .get(robot)
                .map(|(s, at)| (s.clone(), age_s(now_ns, *at))),
            episode_s: inner
                .recording_since
                .get(robot)
                .map(|at| age_s(now_ns, *at)),
            last_intervention: inner
                .interventions
                .get(robot)
                .map(|(kind, at)| (*kind, age_s(now_ns, *at))),
        }
    }

    /// Everything, with ages as of `now_ns`.
    pub fn snapshot(&self, now_ns: u64) -> LiveSnapshot {
        let inner = self.lock();
        let mut robots: BTreeMap<String, RobotLive> = BTreeMap::new();
        let entry = |robots: &mut BTreeMap<String, RobotLive>, r: &str| {
            robots.entry(r.to_owned()).or_insert_with(|| RobotLive {
                robot: r.to_owned(),
                teleop: None,
                teleop_age_s: None,
                collector: None,
                collector_age_s: None,
                cameras: Vec::new(),
            });
        };
        for (r, (s, at)) in &inner.teleop {
            entry(&mut robots, r);
            if let Some(e) = robots.get_mut(r) {
                e.teleop = Some(s.clone());
                e.teleop_age_s = Some(age_s(now_ns, *at));
            }
        }
        for (r, (s, at)) in &inner.collector {
            entry(&mut robots, r);
            if let Some(e) = robots.get_mut(r) {
                e.collector = Some(s.clone());
                e.collector_age_s = Some(age_s(now_ns, *at));
            }
        }
        for ((r, stream), f) in &inner.cameras {
            entry(&mut robots, r);
            let hz = match (f.arrivals_ns.front(), f.arrivals_ns.back()) {
                (Some(a), Some(b)) if b > a && f.arrivals_ns.len() > 2 => {
                    Some((f.arrivals_ns.len() - 1) as f64 / ((b - a) as f64 / 1e9))
                }
                _ => None,
            };
            if let Some(e) = robots.get_mut(r) {
                e.cameras.push(CameraLive {
                    stream: stream.clone(),
                    age_s: age_s(now_ns, f.received_ns),
                    hz,
                });
            }
        }
        LiveSnapshot {
            robots: robots.into_values().collect(),
            policies: inner
                .policies
                .iter()
                .map(|(name, (s, at))| PolicyLive {
                    name: name.clone(),
                    age_s: age_s(now_ns, *at),
                    status: s.clone(),
                })
                .collect(),
        }
    }

    /// The event a record button sends: `record_start` or `record_stop` from `web`. A start
    /// needs the robot's teleop calibrated, as the VR menu does, and carries the calibration
    /// id the episode is recorded in; a stop is always sent.
    pub fn record_event(
        &self,
        robot: &str,
        start: bool,
        now_ns: u64,
    ) -> Result<TeleopEvent, crate::ApiError> {
        let mut inner = self.lock();
        let mut detail = BTreeMap::new();
        if start {
            let status = inner.teleop.get(robot).map(|(s, _)| s).ok_or_else(|| {
                crate::ApiError::Conflict(format!(
                    "no teleop status from {robot}: is `taco teleop` running on the bus?"
                ))
            })?;
            let cal = status.calibration_id.clone().ok_or_else(|| {
                crate::ApiError::Conflict(format!(
                    "{robot}'s teleop is not calibrated: calibrate with the controller first \
                     (the menu button refuses too)"
                ))
            })?;
            detail.insert("calibration_id".to_owned(), cal);
        }
        inner.event_seq += 1;
        Ok(TeleopEvent {
            stamp_ns: now_ns,
            seq: inner.event_seq,
            kind: if start {
                TeleopEventKind::RecordStart
            } else {
                TeleopEventKind::RecordStop
            },
            origin: "web".into(),
            detail,
        })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn keeps_the_newest_of_each_and_ignores_the_rest() {
        let live = Live::default();
        let s = taco_proto::examples::teleop_status();
        let bytes = s.encode().unwrap();
        assert!(live.observe(
            "taco",
            "taco/r1/teleop/status",
            TeleopStatus::ENCODING,
            &bytes,
            1_000_000_000
        ));
        assert!(!live.observe(
            "taco",
            "taco/r1/teleop/status",
            TeleopStatus::ENCODING,
            b"{",
            1
        ));
        assert!(!live.observe(
            "taco",
            "other/r1/teleop/status",
            TeleopStatus::ENCODING,
            &bytes,
            1
        ));
        for i in 0..40u64 {
            let at = 1_000_000_000 + i * 33_333_333;
            assert!(live.observe(
                "taco",
                "taco/r1/camera/static/rgb",
                "x",
                &i.to_le_bytes(),
                at
            ));
        }
        assert!(!live.observe("taco", "taco/r1/camera/static/calibration", "x", b"", 1));
        let f = live.frame("r1", "static/rgb").unwrap();
        assert_eq!(&*f.data, &39u64.to_le_bytes());
        let snap = live.snapshot(2_400_000_000);
        assert_eq!(snap.robots.len(), 1);
        let r = &snap.robots[0];
        assert_eq!(r.teleop.as_ref().unwrap(), &s);
        assert!((r.teleop_age_s.unwrap() - 1.4).abs() < 1e-9);
        let hz = r.cameras[0].hz.unwrap();
        assert!((hz - 30.0).abs() < 0.1, "{hz}");
        assert!(live.record_event("r2", true, 5).is_err(), "no teleop seen");
        let e1 = live.record_event("r1", true, 5).unwrap();
        let e2 = live.record_event("r2", false, 6).unwrap();
        assert_eq!(
            e1.detail["calibration_id"],
            *s.calibration_id.as_ref().unwrap()
        );
        assert_eq!(
            (e1.kind, e2.kind),
            (TeleopEventKind::RecordStart, TeleopEventKind::RecordStop)
        );
        assert!(e2.seq > e1.seq && e1.origin == "web");
    }
}
