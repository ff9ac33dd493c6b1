//! The conformance check's arithmetic: rates and jitter of a stream, step-response figures.
//! Pure functions over recorded samples, so each judgement is testable without a robot.

use serde::Serialize;

/// Rate and inter-arrival figures of a stream.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct RateFigures {
    pub messages: u64,
    pub rate_hz: f64,
    /// Inter-arrival interval percentiles, ms.
    pub interval_p50_ms: f64,
    pub interval_p99_ms: f64,
    pub interval_max_ms: f64,
}

/// The value at quantile `q` (nearest rank) of `sorted`, or 0 when empty.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let rank = (q * (sorted.len() - 1) as f64).round() as usize;
    sorted[rank.min(sorted.len() - 1)]
}

/// Figures of a stream from its arrival times, ns (in order).
pub fn rate_figures(times_ns: &[u64]) -> RateFigures {
    let n = times_ns.len();
    if n < 2 {
        return RateFigures {
            messages: n as u64,
            ..RateFigures::default()
        };
    }
    let mut intervals: Vec<f64> = times_ns
        .windows(2)
        .map(|w| w[1].saturating_sub(w[0]) as f64 * 1e-6)
        .collect();
    intervals.sort_by(f64::total_cmp);
    let span_s = times_ns[n - 1].saturating_sub(times_ns[0]) as f64 * 1e-9;
    RateFigures {
        messages: n as u64,
        rate_hz: if span_s > 0.0 {
            (n - 1) as f64 / span_s
        } else {
            0.0
        },
        interval_p50_ms: quantile(&intervals, 0.5),
        interval_p99_ms: quantile(&intervals, 0.99),
        interval_max_ms: intervals.last().copied().unwrap_or(0.0),
    }
}

/// How a coordinate answered a step of `step` (metres or radians) commanded at t = 0.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct StepFigures {
    /// From 10 % to 90 % of the step, s; `None` when 90 % was never reached.
    pub rise_time_s: Option<f64>,
    /// Largest excursion past the target, as a fraction of the step (0 = none).
    pub overshoot: f64,
    /// Distance from the target at the end (mean of the last samples), in the step's unit.
    pub final_error: f64,
}

/// Step figures from `(t_s, progress)` samples, where progress is the coordinate's travel
/// along the step as a fraction of it (0 at the start, 1 at the target), and `final_error`
/// the measured distance to the target at the end.
pub fn step_figures(progress: &[(f64, f64)], final_error: f64) -> StepFigures {
    let first = |level: f64| progress.iter().find(|(_, p)| *p >= level).map(|(t, _)| *t);
    let rise_time_s = match (first(0.1), first(0.9)) {
        (Some(a), Some(b)) => Some((b - a).max(0.0)),
        _ => None,
    };
    let peak = progress
        .iter()
        .map(|(_, p)| *p)
        .fold(f64::NEG_INFINITY, f64::max);
    StepFigures {
        rise_time_s,
        overshoot: (peak - 1.0).max(0.0),
        final_error,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rate_and_jitter_of_a_stream() {
        // 30 Hz with one late message: p50 stays at the period, max shows the gap.
        let mut t: Vec<u64> = (0..91).map(|i| i * 33_333_333).collect();
        t[50] += 20_000_000;
        let f = rate_figures(&t);
        assert_eq!(f.messages, 91);
        assert!((f.rate_hz - 30.0).abs() < 0.01, "{f:?}");
        assert!((f.interval_p50_ms - 33.33).abs() < 0.01);
        assert!((f.interval_max_ms - 53.33).abs() < 0.01);
        assert_eq!(rate_figures(&[5]).rate_hz, 0.0);
    }

    #[test]
    fn step_figures_of_a_first_order_and_an_overshooting_response() {
        let tau = 0.1;
        let smooth: Vec<(f64, f64)> = (0..60)
            .map(|i| {
                let t = i as f64 / 30.0;
                (t, 1.0 - (-t / tau).exp())
            })
            .collect();
        let f = step_figures(&smooth, 0.0001);
        // 10→90 % of a first-order lag is τ·ln 9 ≈ 0.22 s (sampled at 30 Hz).
        let rise = f.rise_time_s.unwrap();
        assert!((rise - 0.22).abs() < 0.04, "{rise}");
        assert_eq!(f.overshoot, 0.0);
        let ringing: Vec<(f64, f64)> = smooth
            .iter()
            .map(|(t, p)| (*t, p + 0.3 * (-t / 0.3).exp() * (t * 20.0).sin()))
            .collect();
        assert!(step_figures(&ringing, 0.0).overshoot > 0.05);
        let stuck = [(0.0, 0.0), (1.0, 0.5)];
        assert_eq!(step_figures(&stuck, 0.025).rise_time_s, None);
    }
}
