//! Producer clocks against the recorder's. Every message of an episode carries its producer's
//! stamp (`publish_time`) and the recorder's receive time (`log_time`). Each taco process
//! stamps from its own clock, the wall clock read when it started and advanced monotonically
//! (`taco_proto::now_ns`): so a wall-clock step between two processes' starts (an NTP step, a
//! manual `date`), or two machines whose clocks disagree, leaves their stamps offset from each
//! other by a constant, and a producer started again after a step begins a new offset.
//!
//! Receive time minus stamp is that offset plus the delivery delay. Over a stretch of one
//! producer's stream the smallest value is the offset plus the fastest delivery, which on any
//! working link is far below [`CLOCK_TOLERANCE_NS`]; a stretch ends where the stamps and the
//! arrivals disagree about the time between two messages by more than that (the producer was
//! started again on another clock). Cadence and derivation map stamps onto the recorder's clock
//! with these offsets only where the clocks disagree beyond the tolerance, so recordings whose
//! clocks agree are read exactly as stamped.

/// Clocks closer than this are one clock: more than any delivery delay on a link that works
/// (a stalled link delays messages, it does not move the fastest one), and below the steps
/// NTP makes (ntpd steps from 128 ms).
pub const CLOCK_TOLERANCE_NS: i64 = 100_000_000;

/// Receive-minus-stamp offset of each message of one producer's stream, `(stamp_ns,
/// received_ns)` in arrival order: the smallest of its stretch.
pub fn stream_offsets(msgs: &[(u64, u64)]) -> Vec<i64> {
    let mut out = vec![0; msgs.len()];
    let mut start = 0;
    for i in 1..=msgs.len() {
        if i < msgs.len() && !restarted(msgs[i - 1], msgs[i]) {
            continue;
        }
        let offset = msgs[start..i]
            .iter()
            .map(|&(stamp, received)| signed(received) - signed(stamp))
            .min()
            .unwrap_or(0);
        out[start..i].fill(offset);
        start = i;
    }
    out
}

/// Stamps and arrivals disagree about the time between two messages: another clock.
fn restarted(prev: (u64, u64), cur: (u64, u64)) -> bool {
    let stamp_step = signed(cur.0) - signed(prev.0);
    let arrival_step = signed(cur.1) - signed(prev.1);
    (stamp_step - arrival_step).abs() > CLOCK_TOLERANCE_NS
}

fn signed(ns: u64) -> i64 {
    i64::try_from(ns).unwrap_or(i64::MAX)
}

/// `stamp_ns` on the recorder's clock.
pub fn on_receiver_clock(stamp_ns: u64, offset_ns: i64) -> u64 {
    stamp_ns.saturating_add_signed(offset_ns)
}

/// The distinct offsets of a stream, in order, in ms (for reports).
pub fn offsets_ms(offsets: &[i64]) -> Vec<f64> {
    let mut out: Vec<f64> = Vec::new();
    let mut last = None;
    for &o in offsets {
        if last != Some(o) {
            out.push(o as f64 / 1e6);
            last = Some(o);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;
    const MS: u64 = 1_000_000;

    /// 30 Hz from `t0` on the producer's clock, received `delay(i)` later on a clock `ahead`
    /// of the producer's.
    fn stream(n: u64, t0: u64, ahead: i64, delay: impl Fn(u64) -> u64) -> Vec<(u64, u64)> {
        (0..n)
            .map(|i| {
                let stamp = t0 + i * 33 * MS;
                (stamp, (stamp + delay(i)).saturating_add_signed(ahead))
            })
            .collect()
    }

    #[test]
    fn one_clock_gives_one_offset_the_fastest_delivery() {
        let s = stream(100, 1000 * S, 0, |i| MS + (i % 7) * MS);
        assert!(stream_offsets(&s).iter().all(|&o| o == MS as i64));
    }

    #[test]
    fn a_producer_behind_by_an_hour_is_found_and_mapped() {
        let hour = 3600 * S as i64;
        let s = stream(100, 1000 * S, hour, |_| 2 * MS);
        let offsets = stream_offsets(&s);
        assert!(offsets.iter().all(|&o| o == hour + 2 * MS as i64));
        assert_eq!(on_receiver_clock(s[5].0, offsets[5]), s[5].1);
    }

    #[test]
    fn a_stall_is_not_a_new_clock() {
        // Message 50 arrives 400 ms late, the next ones bunched behind it.
        let s = stream(100, 1000 * S, 0, |i| match i {
            50 => 400 * MS,
            51..=60 => (400 * MS).saturating_sub((i - 50) * 33 * MS).max(MS),
            _ => MS,
        });
        let offsets = stream_offsets(&s);
        // Stretches may split at the stall; each still finds the fastest delivery.
        assert!(
            offsets.iter().all(|&o| o == MS as i64),
            "{:?}",
            offsets_ms(&offsets)
        );
    }

    #[test]
    fn a_producer_started_again_after_a_step_back_gets_its_new_offset() {
        let mut s = stream(50, 10_000 * S, 0, |_| MS);
        // Restarted 2 s later with its clock an hour back.
        let back = stream(
            50,
            10_000 * S + 2 * S + 50 * 33 * MS - 3600 * S,
            3600 * S as i64,
            |_| MS,
        );
        s.extend(back);
        let offsets = stream_offsets(&s);
        assert_eq!(offsets_ms(&offsets), vec![1.0, 3_600_001.0]);
        // On the receiver's clock nothing goes back.
        let mapped: Vec<u64> = s
            .iter()
            .zip(&offsets)
            .map(|(m, o)| on_receiver_clock(m.0, *o))
            .collect();
        assert!(mapped.windows(2).all(|w| w[1] > w[0]));
    }
}
