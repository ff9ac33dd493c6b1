//! Episode ids: `<UTC start, YYYYMMDDTHHMMSSZ>-<robot>-<counter, 4+ digits>`, e.g.
//! `20261213T235959Z-r1-0007`. Stable (never positional), sortable by start time, and safe as
//! a file name and a key-expression segment.

use std::fmt;
use std::str::FromStr;

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid episode id {id:?}: {reason}")]
pub struct EpisodeIdError {
    pub id: String,
    pub reason: &'static str,
}

/// A parsed episode id.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct EpisodeId {
    // Field order gives the sort order: start time, robot, counter.
    start_utc: String,
    robot: String,
    counter: u32,
}

/// Civil date from days since 1970-01-01 (Howard Hinnant's algorithm), so that ids need no
/// date-time dependency.
fn civil_from_days(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y, m, d)
}

impl EpisodeId {
    /// The id of the `counter`-th episode of `robot`, started at `start_unix_ns`.
    pub fn new(start_unix_ns: u64, robot: &str, counter: u32) -> Result<Self, EpisodeIdError> {
        check_robot(robot)?;
        let secs = i64::try_from(start_unix_ns / 1_000_000_000).unwrap_or(i64::MAX);
        let (y, mo, d) = civil_from_days(secs.div_euclid(86_400));
        let sod = secs.rem_euclid(86_400);
        let start_utc = format!(
            "{y:04}{mo:02}{d:02}T{:02}{:02}{:02}Z",
            sod / 3600,
            (sod / 60) % 60,
            sod % 60
        );
        Ok(Self {
            start_utc,
            robot: robot.to_owned(),
            counter,
        })
    }

    pub fn robot(&self) -> &str {
        &self.robot
    }

    pub fn counter(&self) -> u32 {
        self.counter
    }

    /// `YYYYMMDDTHHMMSSZ`.
    pub fn start_utc(&self) -> &str {
        &self.start_utc
    }
}

fn check_robot(robot: &str) -> Result<(), EpisodeIdError> {
    let ok = !robot.is_empty()
        && robot.len() <= 64
        && robot
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_');
    if ok {
        Ok(())
    } else {
        Err(EpisodeIdError {
            id: robot.to_owned(),
            reason: "robot must be 1-64 of [A-Za-z0-9_]",
        })
    }
}

impl fmt::Display for EpisodeId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}-{}-{:04}", self.start_utc, self.robot, self.counter)
    }
}

impl FromStr for EpisodeId {
    type Err = EpisodeIdError;

    fn from_str(id: &str) -> Result<Self, EpisodeIdError> {
        let err = |reason| EpisodeIdError {
            id: id.to_owned(),
            reason,
        };
        let mut parts = id.splitn(3, '-');
        let (Some(start), Some(robot), Some(counter)) = (parts.next(), parts.next(), parts.next())
        else {
            return Err(err("expected <YYYYMMDDTHHMMSSZ>-<robot>-<counter>"));
        };
        let b = start.as_bytes();
        let stamp_ok = b.len() == 16
            && b[8] == b'T'
            && b[15] == b'Z'
            && b[..8].iter().chain(&b[9..15]).all(u8::is_ascii_digit);
        if !stamp_ok {
            return Err(err("start must be YYYYMMDDTHHMMSSZ"));
        }
        check_robot(robot).map_err(|_| err("robot must be 1-64 of [A-Za-z0-9_]"))?;
        if counter.len() < 4 || !counter.bytes().all(|c| c.is_ascii_digit()) {
            return Err(err("counter must be at least 4 digits"));
        }
        let counter: u32 = counter.parse().map_err(|_| err("counter out of range"))?;
        let parsed = Self {
            start_utc: start.to_owned(),
            robot: robot.to_owned(),
            counter,
        };
        // Reject non-canonical spellings (e.g. extra leading zeros) so an id has one form.
        if parsed.to_string() != id {
            return Err(err("not in canonical form"));
        }
        Ok(parsed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_utc_and_round_trips() {
        // 2026-12-13T23:59:59Z
        let id = EpisodeId::new(1_797_206_399_000_000_000, "r1", 7).unwrap();
        assert_eq!(id.to_string(), "20261213T235959Z-r1-0007");
        assert_eq!(id.to_string().parse::<EpisodeId>().unwrap(), id);
        assert_eq!(
            EpisodeId::new(0, "r1", 12345).unwrap().to_string(),
            "19700101T000000Z-r1-12345"
        );
    }

    #[test]
    fn sorts_by_time_then_counter() {
        let a = EpisodeId::new(1_000_000_000_000_000_000, "r1", 9).unwrap();
        let b = EpisodeId::new(1_000_000_001_000_000_000, "r1", 1).unwrap();
        assert!(a < b);
        assert!(a.to_string() < b.to_string());
    }

    #[test]
    fn refuses_bad_ids() {
        for bad in [
            "",
            "20261213T235959Z-r1",
            "20261213X235959Z-r1-0001",
            "20261213T235959Z-r/1-0001",
            "20261213T235959Z-r1-01",
            "20261213T235959Z-r1-00001",
            "../../etc/passwd",
            "20261213T235959Z-r1-0001/..",
        ] {
            assert!(bad.parse::<EpisodeId>().is_err(), "{bad:?} accepted");
        }
        assert!(EpisodeId::new(0, "r 1", 1).is_err());
    }
}
