//! What every service node shares besides the session: checks of the common flags and the
//! node's lifetime (until Ctrl-C, or for `--duration-s`).

use std::future::Future;
use std::time::Duration;

/// A common flag out of its range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FlagError {
    #[error("--rate-hz {0} must be within 1..=1000")]
    RateHz(f64),
    #[error("--duration-s {0} must be a number of seconds within 0..=1e9")]
    DurationS(f64),
}

/// `--rate-hz` must be a finite rate within 1..=1000 Hz.
pub fn check_rate_hz(rate_hz: f64) -> Result<(), FlagError> {
    if rate_hz.is_finite() && (1.0..=1000.0).contains(&rate_hz) {
        Ok(())
    } else {
        Err(FlagError::RateHz(rate_hz))
    }
}

/// `--duration-s`, when given, must be finite seconds within 0..=1e9.
pub fn check_duration_s(duration_s: Option<f64>) -> Result<(), FlagError> {
    match duration_s {
        Some(d) if !(d.is_finite() && (0.0..=1e9).contains(&d)) => Err(FlagError::DurationS(d)),
        _ => Ok(()),
    }
}

/// Resolves when `shutdown` does or, with `duration_s`, when that much time has passed.
pub async fn until(shutdown: impl Future<Output = ()>, duration_s: Option<f64>) {
    let deadline = duration_s
        .and_then(|s| Duration::try_from_secs_f64(s).ok())
        .and_then(|d| tokio::time::Instant::now().checked_add(d));
    let timer = async {
        match deadline {
            Some(d) => tokio::time::sleep_until(d).await,
            None => std::future::pending().await,
        }
    };
    tokio::select! {
        () = shutdown => {}
        () = timer => {}
    }
}
