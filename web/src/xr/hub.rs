//! Who drives which robot: one XR session per robot at a time (a second is refused unless it
//! takes over, and the first is told), the bridge's `seq` per robot across sessions, and the
//! figures of every robot ever driven, for `GET /api/xr`.

use std::collections::BTreeMap;
use std::sync::{Mutex, PoisonError};

use serde::Serialize;
use tokio::sync::oneshot;

use super::link::{Counters, figures};
use super::wire::{Hand, LinkFigures, XrMode};

/// The session driving a robot now.
#[derive(Debug)]
struct Owner {
    session: u64,
    agent: String,
    hand: Hand,
    mode: XrMode,
    since_ns: u64,
    /// Fired when another session takes over; carries the newcomer's agent.
    kick: Option<oneshot::Sender<String>>,
    /// The live session's figures, refreshed by its socket loop.
    live: Counters,
    clock: Option<(u64, i64)>,
    sample_hz: f64,
    last_sample_ns: Option<u64>,
}

#[derive(Debug, Default)]
struct RobotEntry {
    owner: Option<Owner>,
    /// Finished sessions' counters, summed.
    finished: Counters,
    sessions: u64,
    takeovers: u64,
    refused_sessions: u64,
    /// The next published `seq`.
    next_seq: u64,
}

/// A refused `hello`: someone else drives the robot.
#[derive(Debug, Clone, PartialEq)]
pub struct Busy {
    pub agent: String,
    pub since_s: f64,
}

/// A granted session.
#[derive(Debug)]
pub struct Grant {
    pub session: u64,
    pub took_over: bool,
    /// Fires when another session takes over.
    pub kicked: oneshot::Receiver<String>,
}

/// One robot's entry in `GET /api/xr`.
#[derive(Debug, Clone, Serialize)]
pub struct RobotXr {
    pub robot: String,
    pub session: Option<SessionXr>,
    pub sessions: u64,
    pub takeovers: u64,
    pub refused_sessions: u64,
    /// Every session's figures, the live one included.
    pub totals: LinkFigures,
}

/// The session driving a robot, in `GET /api/xr`.
#[derive(Debug, Clone, Serialize)]
pub struct SessionXr {
    pub session: u64,
    pub agent: String,
    pub hand: Hand,
    pub mode: XrMode,
    pub since_s: f64,
    /// No sample for a second while the socket is open.
    pub silent: bool,
    pub link: LinkFigures,
}

/// The bridge's shared state.
#[derive(Debug, Default)]
pub struct XrHub {
    robots: Mutex<BTreeMap<String, RobotEntry>>,
    next_session: Mutex<u64>,
}

/// A socket silent this long is reported as `silent`.
const SILENT_NS: u64 = 1_000_000_000;

impl XrHub {
    fn lock(&self) -> std::sync::MutexGuard<'_, BTreeMap<String, RobotEntry>> {
        self.robots.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// A session for `robot`, or who holds it. With `takeover`, the holder is kicked.
    pub fn claim(
        &self,
        robot: &str,
        agent: &str,
        hand: Hand,
        mode: XrMode,
        takeover: bool,
        now_ns: u64,
    ) -> Result<Grant, Busy> {
        let session = {
            let mut n = self
                .next_session
                .lock()
                .unwrap_or_else(PoisonError::into_inner);
            *n += 1;
            *n
        };
        let mut robots = self.lock();
        let entry = robots.entry(robot.to_owned()).or_default();
        let mut took_over = false;
        if let Some(owner) = &mut entry.owner {
            if !takeover {
                entry.refused_sessions += 1;
                return Err(Busy {
                    agent: owner.agent.clone(),
                    since_s: now_ns.saturating_sub(owner.since_ns) as f64 / 1e9,
                });
            }
            if let Some(k) = owner.kick.take() {
                let _ = k.send(agent.to_owned());
            }
            // Its figures join the totals when its socket loop releases it.
            entry.takeovers += 1;
            took_over = true;
        }
        let (kick, kicked) = oneshot::channel();
        entry.owner = Some(Owner {
            session,
            agent: agent.to_owned(),
            hand,
            mode,
            since_ns: now_ns,
            kick: Some(kick),
            live: Counters::default(),
            clock: None,
            sample_hz: 0.0,
            last_sample_ns: None,
        });
        entry.sessions += 1;
        Ok(Grant {
            session,
            took_over,
            kicked,
        })
    }

    /// The next `seq` for a sample of `robot`'s session `session`, or `None` when that session
    /// no longer drives the robot (taken over): its samples must not be published.
    pub fn next_seq(&self, robot: &str, session: u64, now_ns: u64) -> Option<u64> {
        let mut robots = self.lock();
        let entry = robots.get_mut(robot)?;
        let owner = entry.owner.as_mut().filter(|o| o.session == session)?;
        owner.last_sample_ns = Some(now_ns);
        entry.next_seq += 1;
        Some(entry.next_seq)
    }

    /// The live session's figures, as its socket loop last saw them.
    pub fn update(
        &self,
        robot: &str,
        session: u64,
        counters: &Counters,
        clock: Option<(u64, i64)>,
        sample_hz: f64,
    ) {
        let mut robots = self.lock();
        if let Some(o) = robots
            .get_mut(robot)
            .and_then(|e| e.owner.as_mut())
            .filter(|o| o.session == session)
        {
            o.live.clone_from(counters);
            o.clock = clock;
            o.sample_hz = sample_hz;
        }
    }

    /// Ends session `session` of `robot` (its socket closed), keeping its figures; the robot
    /// is free again unless another session took it over.
    pub fn release(&self, robot: &str, session: u64, counters: &Counters) {
        let mut robots = self.lock();
        let entry = robots.entry(robot.to_owned()).or_default();
        if entry.owner.as_ref().is_some_and(|o| o.session == session) {
            entry.owner = None;
        }
        entry.finished.add(counters);
    }

    /// Counts what a socket that never got a session (no hello, or busy) sent, on a robot
    /// already known (unknown robot ids make no entry).
    pub fn count_unclaimed(&self, robot: &str, counters: &Counters) {
        if let Some(entry) = self.lock().get_mut(robot) {
            entry.finished.add(counters);
        }
    }

    /// Every robot ever driven, as of `now_ns`.
    pub fn snapshot(&self, now_ns: u64) -> Vec<RobotXr> {
        self.lock()
            .iter()
            .map(|(robot, e)| {
                let mut totals = e.finished.clone();
                let session = e.owner.as_ref().map(|o| {
                    totals.add(&o.live);
                    SessionXr {
                        session: o.session,
                        agent: o.agent.clone(),
                        hand: o.hand,
                        mode: o.mode,
                        since_s: now_ns.saturating_sub(o.since_ns) as f64 / 1e9,
                        silent: now_ns.saturating_sub(o.last_sample_ns.unwrap_or(o.since_ns))
                            > SILENT_NS,
                        link: figures(&o.live, o.clock, o.sample_hz),
                    }
                });
                RobotXr {
                    robot: robot.clone(),
                    session,
                    sessions: e.sessions,
                    takeovers: e.takeovers,
                    refused_sessions: e.refused_sessions,
                    totals: figures(&totals, None, 0.0),
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn one_session_per_robot_unless_taken_over() {
        let hub = XrHub::default();
        let mut a = hub
            .claim("r1", "quest", Hand::Right, XrMode::ImmersiveAr, false, 0)
            .unwrap();
        assert!(!a.took_over);
        let busy = hub
            .claim(
                "r1",
                "pico",
                Hand::Right,
                XrMode::ImmersiveVr,
                false,
                2_000_000_000,
            )
            .unwrap_err();
        assert_eq!(busy.agent, "quest");
        assert!((busy.since_s - 2.0).abs() < 1e-9);
        // Another robot is free.
        let c = hub
            .claim("r2", "pico", Hand::Left, XrMode::ImmersiveVr, false, 0)
            .unwrap();
        assert_eq!(hub.next_seq("r1", a.session, 1), Some(1));
        assert_eq!(hub.next_seq("r1", a.session, 2), Some(2));
        let b = hub
            .claim("r1", "pico", Hand::Right, XrMode::ImmersiveVr, true, 3)
            .unwrap();
        assert!(b.took_over);
        assert_eq!(a.kicked.try_recv().unwrap(), "pico");
        assert_eq!(
            hub.next_seq("r1", a.session, 4),
            None,
            "the old session is out"
        );
        assert_eq!(hub.next_seq("r1", b.session, 5), Some(3), "seq continues");
        let counted = Counters {
            published: 1,
            ..Counters::default()
        };
        hub.release("r1", b.session, &counted);
        hub.release("r1", a.session, &Counters::default());
        let snap = hub.snapshot(10);
        let r1 = snap.iter().find(|r| r.robot == "r1").unwrap();
        assert!(r1.session.is_none());
        assert_eq!((r1.sessions, r1.takeovers, r1.refused_sessions), (2, 1, 1));
        assert_eq!(r1.totals.published, 1);
        let r2 = snap.iter().find(|r| r.robot == "r2").unwrap();
        assert_eq!(r2.session.as_ref().unwrap().session, c.session);
        // A free robot can be claimed again.
        assert!(
            hub.claim("r1", "quest", Hand::Right, XrMode::ImmersiveAr, false, 11)
                .is_ok()
        );
    }
}
