//! What the soak hears on the bus, as any other node would: every service's status stream
//! (its own counters; status messages lost on the way, from their sequence numbers), both
//! robots' state streams (samples lost and late at an independent subscriber), the
//! collector's episode events, and the closed loops it asks the policy server for.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::Serialize;
use taco_bus::{Bus, Delivery};
use taco_proto::{
    CollectorStatus, EpisodeEvent, Goal, PolicyCommand, PolicyControl, PolicyStatus, RobotState,
    RobotStatus, SceneState, TeleopStatus, WireMessage, now_ns,
};
use tokio::task::JoinHandle;

/// One stream at the soak's subscriber.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Stream {
    pub messages: u64,
    /// Sequence numbers skipped: messages that never arrived.
    pub lost: u64,
    /// Arrivals more than the stream's bound after the one before.
    pub late: u64,
    pub late_after_ms: f64,
    pub worst_gap_ms: f64,
    /// Sequence numbers that went back (a publisher that started again).
    pub restarts: u64,
    /// Samples our own queue dropped (the soak's side, not the service's).
    pub overflowed: u64,
    #[serde(skip)]
    last: Option<(u64, Instant)>,
}

impl Stream {
    fn note(&mut self, seq: u64, at: Instant) {
        self.messages += 1;
        if let Some((prev, prev_at)) = self.last {
            if seq > prev + 1 {
                self.lost += seq - prev - 1;
            } else if seq <= prev {
                self.restarts += 1;
            }
            let gap_ms = at.duration_since(prev_at).as_secs_f64() * 1e3;
            self.worst_gap_ms = self.worst_gap_ms.max(gap_ms);
            if gap_ms > self.late_after_ms {
                self.late += 1;
            }
        }
        self.last = Some((seq, at));
    }
}

/// Everything heard so far.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Heard {
    /// Per topic.
    pub streams: BTreeMap<String, Stream>,
    /// The newest status of each robot.
    pub robots: BTreeMap<String, RobotStatus>,
    pub teleop: Option<TeleopStatus>,
    pub policy: Option<PolicyStatus>,
    pub policy_worst_p99_ms: f64,
    /// Policy statuses naming a robot driven in closed loop.
    pub policy_statuses_in_loop: u64,
    pub collector: Option<CollectorStatus>,
    /// Each distinct `last_error` the collector reported.
    pub collector_errors: BTreeSet<String>,
    /// The most the collector's live status counted as dropped in one episode.
    pub collector_worst_live_dropped: u64,
    /// Episode events by kind (`started`, `finalized`, …).
    pub episode_events: BTreeMap<String, u64>,
    pub closed_loops_started: u64,
}

/// The soak's subscriptions; their tasks end when it is dropped.
#[derive(Debug)]
pub struct Watch {
    pub heard: Arc<Mutex<Heard>>,
    tasks: Vec<JoinHandle<()>>,
}

impl Drop for Watch {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}

impl Watch {
    /// Subscribes to `robot`'s services and to each of `loop_robots`' state and status, and
    /// to the policy server `policy`.
    pub async fn start(
        bus: &Bus,
        robot: &str,
        loop_robots: &[&str],
        policy: &str,
    ) -> anyhow::Result<Self> {
        let heard = Arc::new(Mutex::new(Heard::default()));
        let mut w = Self {
            heard,
            tasks: Vec::new(),
        };
        for r in std::iter::once(robot).chain(loop_robots.iter().copied()) {
            let keys = bus.keys().for_robot(r)?;
            // The simulator ticks at 30 Hz; a sample more than 3 ticks after the last is late.
            w.follow::<RobotState>(bus, keys.robot_state(), 100.0, |m| m.seq, |_, _| {})
                .await?;
            let name = r.to_owned();
            w.follow::<RobotStatus>(
                bus,
                keys.robot_status(),
                300.0,
                |m| m.seq,
                move |h, m| {
                    h.robots.insert(name.clone(), m);
                },
            )
            .await?;
        }
        let keys = bus.keys().for_robot(robot)?;
        w.follow::<TeleopStatus>(
            bus,
            keys.teleop_status(),
            300.0,
            |m| m.seq,
            |h, m| {
                h.teleop = Some(m);
            },
        )
        .await?;
        w.follow::<CollectorStatus>(
            bus,
            keys.collector_status(),
            3000.0,
            |m| m.seq,
            |h, m| {
                if let Some(e) = &m.last_error {
                    h.collector_errors.insert(e.clone());
                }
                let dropped: u64 = m.dropped.values().sum();
                h.collector_worst_live_dropped = h.collector_worst_live_dropped.max(dropped);
                h.collector = Some(m);
            },
        )
        .await?;
        w.follow::<EpisodeEvent>(
            bus,
            keys.collector_episode(),
            f64::INFINITY,
            |m| m.seq,
            |h, m| {
                let kind = serde_json::to_value(m.kind)
                    .ok()
                    .and_then(|v| v.as_str().map(str::to_owned))
                    .unwrap_or_else(|| format!("{:?}", m.kind));
                *h.episode_events.entry(kind).or_default() += 1;
            },
        )
        .await?;
        w.follow::<PolicyStatus>(
            bus,
            keys.policy_status(policy)?,
            3000.0,
            |m| m.seq,
            |h, m| {
                h.policy_worst_p99_ms = h.policy_worst_p99_ms.max(m.latency_p99_ms);
                if !m.closed_loop_robots.is_empty() {
                    h.policy_statuses_in_loop += 1;
                }
                h.policy = Some(m);
            },
        )
        .await?;
        Ok(w)
    }

    async fn follow<M: WireMessage + Send + 'static>(
        &mut self,
        bus: &Bus,
        key: String,
        late_after_ms: f64,
        seq: fn(&M) -> u64,
        mut on: impl FnMut(&mut Heard, M) + Send + 'static,
    ) -> anyhow::Result<()> {
        let mut sub = bus.subscriber::<M>(&key, Delivery::Queue(4096)).await?;
        if let Ok(mut h) = self.heard.lock() {
            h.streams.insert(
                key.clone(),
                Stream {
                    late_after_ms,
                    ..Stream::default()
                },
            );
        }
        let heard = Arc::clone(&self.heard);
        self.tasks.push(tokio::spawn(async move {
            while let Ok(r) = sub.recv().await {
                let overflowed = sub.stats().overflowed;
                let Ok(mut h) = heard.lock() else { return };
                if let Some(s) = h.streams.get_mut(&key) {
                    s.note(seq(&r.msg), Instant::now());
                    s.overflowed = overflowed;
                }
                on(&mut h, r.msg);
            }
        }));
        Ok(())
    }

    pub fn snapshot(&self) -> Heard {
        self.heard.lock().map(|h| h.clone()).unwrap_or_default()
    }
}

/// Asks the policy server `policy` for a closed loop on `robot` every `every`, each for
/// `loop_s`, with the scene the robot was in at the previous start as the goal (the soak
/// measures the services, not whether the policy reaches it).
pub async fn drive_closed_loops(
    bus: &Bus,
    robot: &str,
    policy: &str,
    every: Duration,
    loop_s: f64,
    heard: Arc<Mutex<Heard>>,
) -> anyhow::Result<JoinHandle<()>> {
    let bus = bus.for_robot(robot)?;
    let mut scenes = bus
        .subscriber::<SceneState>(&bus.keys().sim_scene(), Delivery::Latest)
        .await?;
    let policy = policy.to_owned();
    Ok(tokio::spawn(async move {
        let mut goal: Option<SceneState> = None;
        let mut seq = 0;
        let mut tick = tokio::time::interval(every);
        loop {
            tick.tick().await;
            let Some(now) = scenes.try_recv().map(|r| r.msg) else {
                continue;
            };
            seq += 1;
            let control = PolicyControl {
                stamp_ns: now_ns(),
                seq,
                command: PolicyCommand::Start {
                    policy: policy.clone(),
                    goal: Goal::Scene {
                        scene: Box::new(goal.take().unwrap_or_else(|| now.clone())),
                    },
                    timeout_s: Some(loop_s),
                },
            };
            goal = Some(now);
            match bus.put(&bus.keys().policy_control(), &control).await {
                Ok(()) => {
                    if let Ok(mut h) = heard.lock() {
                        h.closed_loops_started += 1;
                    }
                }
                Err(e) => tracing::warn!(error = %e, "soak: asking for a closed loop"),
            }
        }
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stream_counts_lost_late_and_restarted_samples() {
        let t0 = Instant::now();
        let ms = |n| t0 + Duration::from_millis(n);
        let mut s = Stream {
            late_after_ms: 100.0,
            ..Stream::default()
        };
        s.note(1, ms(0));
        s.note(2, ms(33));
        s.note(5, ms(66)); // 3 and 4 never came
        s.note(6, ms(300)); // late
        s.note(1, ms(333)); // the publisher started again
        assert_eq!(
            (s.messages, s.lost, s.late, s.restarts),
            (5, 2, 1, 1),
            "{s:?}"
        );
        assert!((s.worst_gap_ms - 234.0).abs() < 1.0, "{s:?}");
    }
}
