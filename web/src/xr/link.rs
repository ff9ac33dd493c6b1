//! One headset's link, without a socket or a clock of its own: the page's samples in, validated
//! `VrControllerState`s out, with the clock offset (pings), the rate limit, the ordering rule
//! and every refusal counted. The socket loop ([`super::socket`]) feeds it; tests drive it
//! directly with chosen receive times.

use std::collections::{BTreeMap, VecDeque};

use taco_proto::validate::Validate as _;
use taco_proto::{Pose, VrControllerState};

use super::wire::{LinkFigures, Refusal, Refused, SampleMsg};

/// Samples per second above which a page is flooding (Quest 3 and Vision Pro top out at
/// 120 Hz).
pub const MAX_RATE_HZ: f64 = 150.0;
/// Samples a page may send back to back before the rate applies (a frame hitch's catch-up).
pub const BURST: f64 = 8.0;
/// A sample older than this on arrival never drives the robot: teleop's own staleness limit.
pub const MAX_AGE_NS: u64 = 100_000_000;
/// The largest page time accepted, ms (a page open for 30 years): keeps the arithmetic exact.
pub const MAX_T_MS: f64 = 1e12;
/// Largest accepted `| |q| − 1 |` (the safety filter's default).
pub const QUAT_NORM_TOLERANCE: f64 = 1e-3;
/// Pings whose round trips the clock offset is chosen from.
const CLOCK_WINDOW: usize = 16;
/// Pings that may wait for their pong.
const PENDING_PINGS: usize = 16;

/// Host clock minus page clock, from pings: the one with the smallest round trip among the
/// last `CLOCK_WINDOW` (16; its midpoint is the least uncertain, ±rtt/2).
#[derive(Debug, Clone, Default)]
pub struct Clock {
    pending: VecDeque<(u64, u64)>,
    measured: VecDeque<(u64, i64)>,
    next_id: u64,
}

impl Clock {
    /// A new ping's id, sent at `sent_ns` (host clock).
    pub fn ping(&mut self, sent_ns: u64) -> u64 {
        self.next_id += 1;
        self.pending.push_back((self.next_id, sent_ns));
        while self.pending.len() > PENDING_PINGS {
            self.pending.pop_front();
        }
        self.next_id
    }

    /// A pong for ping `id`, stamped `t_ms` by the page, received at `recv_ns`; `false` when no
    /// such ping is waiting or the page's time is not a finite, non-negative number.
    pub fn pong(&mut self, id: u64, t_ms: f64, recv_ns: u64) -> bool {
        let Some(i) = self.pending.iter().position(|(p, _)| *p == id) else {
            return false;
        };
        let (_, sent_ns) = self.pending.remove(i).unwrap_or((id, recv_ns));
        if !(0.0..=MAX_T_MS).contains(&t_ms) || recv_ns < sent_ns {
            return false;
        }
        let rtt_ns = recv_ns - sent_ns;
        let mid_ns = i128::from(sent_ns) + i128::from(rtt_ns / 2);
        let page_ns = (t_ms * 1e6).round() as i128;
        let Ok(offset_ns) = i64::try_from(mid_ns - page_ns) else {
            return false;
        };
        self.measured.push_back((rtt_ns, offset_ns));
        while self.measured.len() > CLOCK_WINDOW {
            self.measured.pop_front();
        }
        true
    }

    /// The best estimate: (round trip, offset), ns.
    pub fn best(&self) -> Option<(u64, i64)> {
        self.measured.iter().min_by_key(|(rtt, _)| *rtt).copied()
    }

    /// The page's time `t_ms` on the host clock, or `None` before the first pong.
    pub fn to_host_ns(&self, t_ms: f64) -> Option<u64> {
        let (_, offset_ns) = self.best()?;
        let ns = ((t_ms.clamp(0.0, MAX_T_MS) * 1e6).round() as i128)
            .saturating_add(i128::from(offset_ns));
        u64::try_from(ns).ok()
    }
}

/// The link's counters.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Counters {
    pub accepted: u64,
    pub published: u64,
    pub page_gaps: u64,
    pub refused: BTreeMap<Refusal, u64>,
}

impl Counters {
    pub fn refuse(&mut self, r: Refusal) {
        let n = self.refused.entry(r).or_default();
        *n = n.saturating_add(1);
    }

    pub fn refused_total(&self) -> u64 {
        self.refused.values().fold(0, |a, n| a.saturating_add(*n))
    }

    /// Adds `other` (a finished session) into these totals.
    pub fn add(&mut self, other: &Self) {
        self.accepted = self.accepted.saturating_add(other.accepted);
        self.published = self.published.saturating_add(other.published);
        self.page_gaps = self.page_gaps.saturating_add(other.page_gaps);
        for (r, n) in &other.refused {
            let mine = self.refused.entry(*r).or_default();
            *mine = mine.saturating_add(*n);
        }
    }
}

/// One session's link state.
#[derive(Debug, Clone, Default)]
pub struct Link {
    pub clock: Clock,
    pub counters: Counters,
    tokens: f64,
    last_refill_ns: Option<u64>,
    last_t_ms: Option<f64>,
    last_seq: Option<u64>,
    last_stamp_ns: u64,
    /// Grip and menu pass through only once the page has shown them released: a session that
    /// starts (or takes over) with a button held must not hand teleop a held grip, which it
    /// would take for the old session's, still engaged.
    grip_armed: bool,
    menu_armed: bool,
    /// Receive times of accepted samples in the last second, for the rate.
    recent_ns: VecDeque<u64>,
}

impl Link {
    /// Takes one sample received at `recv_ns`: the `VrControllerState` to publish (its `seq`
    /// is left 0 for the caller's bridge counter), or why not. The refusal is counted.
    pub fn sample(&mut self, s: &SampleMsg, recv_ns: u64) -> Result<VrControllerState, Refused> {
        let out = self.check(s, recv_ns);
        match &out {
            Ok(_) => {
                self.counters.accepted += 1;
                self.recent_ns.push_back(recv_ns);
            }
            Err(r) => self.counters.refuse(r.reason),
        }
        out
    }

    fn check(&mut self, s: &SampleMsg, recv_ns: u64) -> Result<VrControllerState, Refused> {
        // The rate first: a flood costs one comparison per message, not a validation.
        let elapsed_s = self
            .last_refill_ns
            .map_or(0.0, |t| recv_ns.saturating_sub(t) as f64 / 1e9);
        self.tokens = if self.last_refill_ns.is_none() {
            BURST
        } else {
            (self.tokens + elapsed_s * MAX_RATE_HZ).min(BURST)
        };
        self.last_refill_ns = Some(recv_ns);
        if self.tokens < 1.0 {
            return Err(Refused::new(
                Refusal::Flood,
                format!("more than {MAX_RATE_HZ} samples per second"),
            ));
        }
        self.tokens -= 1.0;
        if !(0.0..=MAX_T_MS).contains(&s.t_ms) {
            return Err(Refused::new(
                Refusal::Invalid,
                format!("t_ms {} is outside 0..={MAX_T_MS}", s.t_ms),
            ));
        }
        let state = VrControllerState {
            stamp_ns: recv_ns,
            seq: 0,
            tracking_from_controller: Pose {
                pos_m: s.p,
                quat_xyzw: s.q,
            },
            tracking_valid: s.valid,
            grip: s.grip,
            menu: s.menu,
            trigger: s.trigger,
            trackpad: s.stick,
            trackpad_pressed: s.stick_pressed,
        };
        state
            .validate()
            .map_err(|e| Refused::new(Refusal::Invalid, e.to_string()))?;
        // WebXR orientations are unit quaternions in float32; anything else is not a pose.
        let norm = s.q.iter().map(|v| v * v).sum::<f64>().sqrt();
        if (norm - 1.0).abs() > QUAT_NORM_TOLERANCE {
            return Err(Refused::new(
                Refusal::Invalid,
                format!("orientation is not a unit quaternion (norm {norm:.4})"),
            ));
        }
        if self.last_t_ms.is_some_and(|t| s.t_ms <= t) || self.last_seq.is_some_and(|q| s.seq <= q)
        {
            return Err(Refused::new(
                Refusal::OutOfOrder,
                format!(
                    "frame {} at {} ms does not follow frame {:?} at {:?} ms",
                    s.seq, s.t_ms, self.last_seq, self.last_t_ms
                ),
            ));
        }
        // The offset is known to ±rtt/2: a stamp is never later than the arrival, and never
        // earlier than the previous one (a better ping can move the offset back).
        let stamp_ns = self
            .clock
            .to_host_ns(s.t_ms)
            .map_or(recv_ns, |ns| ns.min(recv_ns))
            .max(self.last_stamp_ns.min(recv_ns));
        let age_ns = recv_ns - stamp_ns;
        if age_ns > MAX_AGE_NS {
            return Err(Refused::new(
                Refusal::Stale,
                format!(
                    "{:.0} ms old on arrival (at most {} ms)",
                    age_ns as f64 / 1e6,
                    MAX_AGE_NS / 1_000_000
                ),
            ));
        }
        if let Some(q) = self.last_seq {
            self.counters.page_gaps = self.counters.page_gaps.saturating_add(s.seq - q - 1);
        }
        self.last_seq = Some(s.seq);
        self.last_t_ms = Some(s.t_ms);
        self.last_stamp_ns = stamp_ns;
        self.grip_armed |= !s.grip;
        self.menu_armed |= !s.menu;
        Ok(VrControllerState {
            stamp_ns,
            grip: s.grip && self.grip_armed,
            menu: s.menu && self.menu_armed,
            ..state
        })
    }

    /// The figures as of `now_ns`.
    pub fn figures(&mut self, now_ns: u64) -> LinkFigures {
        while self
            .recent_ns
            .front()
            .is_some_and(|t| now_ns.saturating_sub(*t) > 1_000_000_000)
        {
            self.recent_ns.pop_front();
        }
        figures(
            &self.counters,
            self.clock.best(),
            self.recent_ns.len() as f64,
        )
    }
}

/// Counters and a clock estimate as the page and `GET /api/xr` read them.
pub fn figures(c: &Counters, clock: Option<(u64, i64)>, sample_hz: f64) -> LinkFigures {
    LinkFigures {
        rtt_ms: clock.map(|(rtt, _)| rtt as f64 / 1e6),
        offset_ms: clock.map(|(_, off)| off as f64 / 1e6),
        clock_measured: clock.is_some(),
        sample_hz,
        accepted: c.accepted,
        published: c.published,
        page_gaps: c.page_gaps,
        refused: c.refused.iter().map(|(r, n)| (r.name(), *n)).collect(),
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    const MS: u64 = 1_000_000;
    /// Host clock at the page's time zero.
    const EPOCH: u64 = 1_700_000_000_000 * MS;

    fn sample(seq: u64, t_ms: f64) -> SampleMsg {
        SampleMsg {
            seq,
            t_ms,
            p: [0.1, 1.0, -0.3],
            q: [0.0, 0.0, 0.0, 1.0],
            valid: true,
            grip: false,
            trigger: 0.0,
            menu: false,
            stick: [0.0, 0.0],
            stick_pressed: false,
        }
    }

    #[test]
    fn the_clock_takes_the_shortest_round_trip() {
        let mut c = Clock::default();
        assert_eq!(c.to_host_ns(5.0), None);
        // Ping 1: 10 ms round trip, the page answered at 1000 ms, 4 ms after the send.
        let a = c.ping(EPOCH + 996 * MS);
        assert!(c.pong(a, 1000.0, EPOCH + 1006 * MS));
        // Ping 2: 2 ms round trip, symmetric.
        let b = c.ping(EPOCH + 1999 * MS);
        assert!(c.pong(b, 2000.0, EPOCH + 2001 * MS));
        assert_eq!(c.best(), Some((2 * MS, EPOCH as i64)));
        assert_eq!(c.to_host_ns(3000.0), Some(EPOCH + 3000 * MS));
        assert!(!c.pong(b, 2000.0, EPOCH + 2002 * MS), "answered twice");
        assert!(!c.pong(99, 1.0, EPOCH), "no such ping");
        let d = c.ping(EPOCH);
        assert!(!c.pong(d, f64::NAN, EPOCH + MS));
    }

    #[test]
    fn samples_are_stamped_on_the_host_clock_and_never_in_the_future() {
        let mut l = Link::default();
        // Before the clock: the receive time.
        let s = l.sample(&sample(1, 10.0), EPOCH + 11 * MS).unwrap();
        assert_eq!(s.stamp_ns, EPOCH + 11 * MS);
        let id = l.clock.ping(EPOCH + 19 * MS);
        assert!(l.clock.pong(id, 20.0, EPOCH + 21 * MS));
        let s = l.sample(&sample(2, 40.0), EPOCH + 45 * MS).unwrap();
        assert_eq!(s.stamp_ns, EPOCH + 40 * MS);
        // A page time ahead of its arrival (the offset's error) is stamped at arrival.
        let s = l.sample(&sample(3, 80.0), EPOCH + 70 * MS).unwrap();
        assert_eq!(s.stamp_ns, EPOCH + 70 * MS);
        // A backlog released after a stall is stale.
        let r = l.sample(&sample(4, 100.0), EPOCH + 201 * MS).unwrap_err();
        assert_eq!(r.reason, Refusal::Stale);
        assert_eq!(l.counters.accepted, 3);
    }

    #[test]
    fn a_button_held_when_the_session_starts_passes_only_after_its_release() {
        let mut l = Link::default();
        let held = |seq: u64, grip: bool, menu: bool| SampleMsg {
            grip,
            menu,
            ..sample(seq, seq as f64)
        };
        let s = l.sample(&held(1, true, true), EPOCH).unwrap();
        assert!(!s.grip && !s.menu, "held since before the session");
        let s = l.sample(&held(2, false, true), EPOCH + MS).unwrap();
        assert!(!s.grip && !s.menu);
        let s = l.sample(&held(3, true, false), EPOCH + 2 * MS).unwrap();
        assert!(s.grip && !s.menu, "a new press passes");
        let s = l.sample(&held(4, true, true), EPOCH + 3 * MS).unwrap();
        assert!(s.grip && s.menu);
        // Absurd numbers are refused, never overflow.
        let mut far = sample(5, 1e300);
        far.seq = u64::MAX;
        assert_eq!(
            l.sample(&far, EPOCH + 4 * MS).unwrap_err().reason,
            Refusal::Invalid
        );
        let mut gap = sample(u64::MAX, 10.0);
        gap.t_ms = 10.0;
        assert!(l.sample(&gap, EPOCH + 5 * MS).is_ok());
        assert_eq!(l.counters.page_gaps, u64::MAX - 5);
    }

    #[test]
    fn order_validity_and_rate_are_enforced_and_counted() {
        let mut l = Link::default();
        let t0 = EPOCH;
        assert!(l.sample(&sample(1, 1.0), t0).is_ok());
        let same = l.sample(&sample(2, 1.0), t0 + MS).unwrap_err();
        assert_eq!(same.reason, Refusal::OutOfOrder);
        let back = l.sample(&sample(1, 2.0), t0 + 2 * MS).unwrap_err();
        assert_eq!(back.reason, Refusal::OutOfOrder);
        let mut q = sample(5, 3.0);
        q.q = [0.0, 0.0, 0.0, 2.0];
        assert_eq!(
            l.sample(&q, t0 + 3 * MS).unwrap_err().reason,
            Refusal::Invalid
        );
        let mut t = sample(5, 3.0);
        t.trigger = 1.5;
        assert_eq!(
            l.sample(&t, t0 + 4 * MS).unwrap_err().reason,
            Refusal::Invalid
        );
        // Seq 5 after 1: three frames the page skipped.
        assert!(l.sample(&sample(5, 3.0), t0 + 14 * MS).is_ok());
        assert_eq!(l.counters.page_gaps, 3);
        // 500 samples at once: the burst passes, the rest is a flood.
        let mut passed = 0;
        for i in 0..500u64 {
            if l.sample(&sample(10 + i, 10.0 + i as f64), t0 + 20 * MS)
                .is_ok()
            {
                passed += 1;
            }
        }
        assert!(passed <= BURST as u64, "{passed}");
        assert!(l.counters.refused[&Refusal::Flood] >= 490);
        // At 120 Hz nothing is refused.
        let mut l = Link::default();
        for i in 0..240u64 {
            let at = t0 + i * 8_333_333;
            l.sample(&sample(i + 1, at.saturating_sub(t0) as f64 / 1e6 + 1.0), at)
                .unwrap();
        }
        let f = l.figures(t0 + 239 * 8_333_333);
        assert!((f.sample_hz - 120.0).abs() <= 1.0, "{f:?}");
        assert!(f.refused.is_empty());
    }
}
