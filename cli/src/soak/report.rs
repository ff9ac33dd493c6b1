//! The soak's report: per service what `/proc`, its log and the bus said of it; the episodes,
//! their sidecars and their read by an independent reader; and the goals (RSS growth
//! under 5 % after warm-up, nothing dropped, no cadence flag, every episode readable) checked
//! against those figures.

use std::fmt::Write as _;

use serde::Serialize;
use serde_json::Value;

use super::procs::{LogCounts, ProcSample};

/// How a service ended.
#[derive(Debug, Clone, Serialize)]
pub struct Ending {
    /// `clean`, `exit code N`, `signal N`, or `still running` (should not be seen).
    pub how: String,
    /// It ended before the soak stopped it.
    pub early: bool,
    /// It did not stop within the grace period after SIGINT.
    pub killed: bool,
}

impl Ending {
    pub fn ok(&self) -> bool {
        self.how == "clean" && !self.early && !self.killed
    }
}

pub fn describe_exit(status: Option<std::process::ExitStatus>) -> String {
    use std::os::unix::process::ExitStatusExt as _;
    match status {
        None => "still running".into(),
        Some(s) if s.success() => "clean".into(),
        Some(s) => match (s.code(), s.signal()) {
            (Some(c), _) => format!("exit code {c}"),
            (None, Some(sig)) => format!("signal {sig}"),
            (None, None) => format!("{s}"),
        },
    }
}

/// One service over the soak.
#[derive(Debug, Clone, Serialize)]
pub struct ServiceFigures {
    pub name: String,
    pub command: String,
    pub samples: usize,
    pub rss_start_mib: f64,
    /// At the first sample after the warm-up; `None` when the soak was shorter.
    pub rss_after_warmup_mib: Option<f64>,
    pub rss_end_mib: f64,
    pub rss_max_mib: f64,
    /// End against after-warm-up, percent.
    pub rss_growth_pct: Option<f64>,
    /// The private part of RSS (see [`ProcSample::anon_kib`]): after the warm-up, at the end,
    /// and its growth, percent (the shared pages of RSS do not grow, so they dilute RSS's).
    pub anon_after_warmup_mib: Option<f64>,
    pub anon_end_mib: f64,
    pub anon_growth_pct: Option<f64>,
    pub open_files_start: u64,
    pub open_files_after_warmup: Option<u64>,
    pub open_files_end: u64,
    pub open_files_max: u64,
    /// CPU time over the service's life and as a share of one core.
    pub cpu_s: f64,
    pub cpu_pct_of_core: f64,
    pub ending: Ending,
    pub log: LogCounts,
    /// What the bus said of it: its status stream at the soak's subscriber and its own
    /// counters.
    pub bus: Value,
    /// Every sample, oldest first.
    pub series: Vec<ProcSample>,
}

pub fn service_figures(
    name: &str,
    command: String,
    samples: &[ProcSample],
    warmup_s: f64,
    ending: Ending,
    log: LogCounts,
    bus: Value,
) -> ServiceFigures {
    let mib = |s: &ProcSample| s.rss_kib as f64 / 1024.0;
    let first = samples.first();
    let last = samples.last();
    let warm = samples.iter().find(|s| s.t_s >= warmup_s);
    let span_s = match (first, last) {
        (Some(a), Some(b)) if b.t_s > a.t_s => b.t_s - a.t_s,
        _ => 0.0,
    };
    let cpu_s = last.map_or(0.0, |s| s.cpu_s);
    let cpu_span = match (first, last) {
        (Some(a), Some(b)) => b.cpu_s - a.cpu_s,
        _ => 0.0,
    };
    ServiceFigures {
        name: name.to_owned(),
        command,
        samples: samples.len(),
        rss_start_mib: first.map_or(0.0, mib),
        rss_after_warmup_mib: warm.map(mib),
        rss_end_mib: last.map_or(0.0, mib),
        rss_max_mib: samples.iter().map(mib).fold(0.0, f64::max),
        rss_growth_pct: match (warm, last) {
            (Some(w), Some(l)) if w.rss_kib > 0 && l.t_s > w.t_s => {
                Some((l.rss_kib as f64 - w.rss_kib as f64) / w.rss_kib as f64 * 100.0)
            }
            _ => None,
        },
        anon_after_warmup_mib: warm.map(|s| s.anon_kib as f64 / 1024.0),
        anon_end_mib: last.map_or(0.0, |s| s.anon_kib as f64 / 1024.0),
        anon_growth_pct: match (warm, last) {
            (Some(w), Some(l)) if w.anon_kib > 0 && l.t_s > w.t_s => {
                Some((l.anon_kib as f64 - w.anon_kib as f64) / w.anon_kib as f64 * 100.0)
            }
            _ => None,
        },
        open_files_start: first.map_or(0, |s| s.open_files),
        open_files_after_warmup: warm.map(|s| s.open_files),
        open_files_end: last.map_or(0, |s| s.open_files),
        open_files_max: samples.iter().map(|s| s.open_files).max().unwrap_or(0),
        cpu_s,
        cpu_pct_of_core: if span_s > 0.0 {
            cpu_span / span_s * 100.0
        } else {
            0.0
        },
        ending,
        log,
        bus,
        series: samples.to_vec(),
    }
}

/// The recorded episodes.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Episodes {
    pub recorded: usize,
    pub incomplete: usize,
    pub salvaged: usize,
    pub total_s: f64,
    pub messages: u64,
    /// Messages the collector dropped (queue full), all episodes.
    pub dropped: u64,
    /// `<episode>: <flag>` for every cadence flag of every episode.
    pub flags: Vec<String>,
    pub derived: usize,
    pub independent_read: Option<IndependentRead>,
    /// Each episode's message count, from its sidecar (held against the independent read).
    #[serde(skip)]
    pub messages_by_id: std::collections::BTreeMap<String, u64>,
}

/// Every episode read by the Python `mcap` package.
#[derive(Debug, Clone, Default, Serialize)]
pub struct IndependentRead {
    pub reader: String,
    pub episodes: usize,
    /// Episodes whose every raw message decoded and whose count equals its sidecar's and its
    /// file summary's, and whose derived file (when there is one) read.
    pub read: usize,
    pub messages: u64,
    pub derived_steps: u64,
    /// What went wrong, per episode.
    pub problems: Vec<String>,
    /// Why the read could not run at all.
    pub not_run: Option<String>,
}

/// A `taco derive` over what was recorded so far.
#[derive(Debug, Clone, Serialize)]
pub struct DeriveRun {
    pub at_s: f64,
    pub duration_s: f64,
    pub ok: bool,
    pub outcome: String,
}

/// The dashboard, as a browser would ask it.
#[derive(Debug, Clone, Default, Serialize)]
pub struct WebFigures {
    pub requests: u64,
    pub failures: u64,
    pub first_failures: Vec<String>,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
}

/// One of the goals.
#[derive(Debug, Clone, Serialize)]
pub struct GoalCheck {
    pub goal: String,
    pub met: bool,
    pub measured: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct SoakReport {
    pub minutes: f64,
    pub warmup_s: f64,
    pub sample_s: f64,
    pub started_unix_s: u64,
    pub wall_s: f64,
    pub version: String,
    pub machine: Value,
    pub checkpoint: String,
    pub services: Vec<ServiceFigures>,
    pub episodes: Episodes,
    pub derive_runs: Vec<DeriveRun>,
    pub web: WebFigures,
    pub closed_loops_started: u64,
    pub policy_statuses_in_loop: u64,
    pub goals: Vec<GoalCheck>,
    pub all_goals_met: bool,
}

/// The goals, from the figures.
pub fn goals(services: &[ServiceFigures], episodes: &Episodes, lost_on_bus: u64) -> Vec<GoalCheck> {
    let mut out = Vec::new();
    let growths: Vec<String> = services
        .iter()
        .map(|s| match s.rss_growth_pct {
            Some(g) => format!("{} {g:+.1} %", s.name),
            None => format!("{} n/a", s.name),
        })
        .collect();
    out.push(GoalCheck {
        goal: "RSS growth < 5 % after warm-up, every service".into(),
        met: services
            .iter()
            .all(|s| s.rss_growth_pct.is_some_and(|g| g < 5.0)),
        measured: growths.join(", "),
    });
    out.push(GoalCheck {
        goal: "zero dropped messages (collector queues; robot states and statuses at the soak's subscriber)".into(),
        met: episodes.dropped == 0 && lost_on_bus == 0,
        measured: format!(
            "collector dropped {}, lost on the bus {lost_on_bus}",
            episodes.dropped
        ),
    });
    out.push(GoalCheck {
        goal: "zero cadence flags".into(),
        met: episodes.flags.is_empty() && episodes.recorded > 0,
        measured: format!(
            "{} flags over {} episodes",
            episodes.flags.len(),
            episodes.recorded
        ),
    });
    let read = episodes.independent_read.as_ref();
    out.push(GoalCheck {
        goal: "every episode readable by an independent reader".into(),
        met: read.is_some_and(|r| {
            r.not_run.is_none() && r.read == episodes.recorded && episodes.recorded > 0
        }),
        measured: match read {
            Some(r) => match &r.not_run {
                Some(why) => format!("not run: {why}"),
                None => format!(
                    "{} of {} episodes read by {} ({} messages, {} derived steps)",
                    r.read, r.episodes, r.reader, r.messages, r.derived_steps
                ),
            },
            None => "not run".into(),
        },
    });
    let errors: u64 = services.iter().map(|s| s.log.errors).sum();
    out.push(GoalCheck {
        goal: "every service ran to the end and stopped cleanly, no error logged".into(),
        met: errors == 0 && services.iter().all(|s| s.ending.ok()),
        measured: services
            .iter()
            .map(|s| format!("{} {} ({} errors)", s.name, s.ending.how, s.log.errors))
            .collect::<Vec<_>>()
            .join(", "),
    });
    out
}

/// The report as Markdown.
pub fn markdown(r: &SoakReport) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# taco soak: {:.1} min (warm-up {:.0} s, samples every {:.0} s)\n",
        r.minutes, r.warmup_s, r.sample_s
    );
    let _ = writeln!(
        s,
        "| service | RSS MiB start → warm → end (max) | growth | private MiB warm → end (growth) | open files start → end (max) | CPU % of a core | log errors / warnings | ended |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
    for f in &r.services {
        let warm = f
            .rss_after_warmup_mib
            .map_or("n/a".into(), |v| format!("{v:.1}"));
        let growth = f
            .rss_growth_pct
            .map_or("n/a".into(), |g| format!("{g:+.1} %"));
        let anon = match (f.anon_after_warmup_mib, f.anon_growth_pct) {
            (Some(w), Some(g)) => format!("{w:.1} → {:.1} ({g:+.1} %)", f.anon_end_mib),
            _ => format!("→ {:.1}", f.anon_end_mib),
        };
        let _ = writeln!(
            s,
            "| {} | {:.1} → {warm} → {:.1} ({:.1}) | {growth} | {anon} | {} → {} ({}) | {:.1} | {} / {} | {}{} |",
            f.name,
            f.rss_start_mib,
            f.rss_end_mib,
            f.rss_max_mib,
            f.open_files_start,
            f.open_files_end,
            f.open_files_max,
            f.cpu_pct_of_core,
            f.log.errors,
            f.log.warnings,
            f.ending.how,
            if f.ending.early {
                ", early"
            } else if f.ending.killed {
                ", killed"
            } else {
                ""
            },
        );
    }
    let e = &r.episodes;
    let _ = writeln!(
        s,
        "\nEpisodes: {} recorded ({:.1} min, {} messages), {} incomplete, {} salvaged, {} dropped, {} cadence flags, {} derived; {} derive runs ({} failed).",
        e.recorded,
        e.total_s / 60.0,
        e.messages,
        e.incomplete,
        e.salvaged,
        e.dropped,
        e.flags.len(),
        e.derived,
        r.derive_runs.len(),
        r.derive_runs.iter().filter(|d| !d.ok).count()
    );
    let _ = writeln!(
        s,
        "Dashboard: {} requests, {} failed, p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms. Closed loops asked for: {}.",
        r.web.requests,
        r.web.failures,
        r.web.p50_ms,
        r.web.p99_ms,
        r.web.max_ms,
        r.closed_loops_started
    );
    let _ = writeln!(s, "\n## Goals\n");
    for g in &r.goals {
        let mark = if g.met { "met" } else { "**not met**" };
        let _ = writeln!(s, "- {}: {mark} — {}", g.goal, g.measured);
    }
    for f in &e.flags {
        let _ = writeln!(s, "  - flag: {f}");
    }
    if let Some(read) = &e.independent_read {
        for p in &read.problems {
            let _ = writeln!(s, "  - read: {p}");
        }
    }
    for f in &r.services {
        for line in &f.log.first_errors {
            let _ = writeln!(s, "  - {} log: {line}", f.name);
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn service(name: &str, rss_kib: [u64; 3]) -> ServiceFigures {
        let samples: Vec<ProcSample> = rss_kib
            .iter()
            .enumerate()
            .map(|(i, &rss_kib)| ProcSample {
                t_s: i as f64 * 100.0,
                rss_kib,
                anon_kib: rss_kib / 2,
                open_files: 40,
                cpu_s: i as f64,
            })
            .collect();
        let ending = Ending {
            how: "clean".into(),
            early: false,
            killed: false,
        };
        service_figures(
            name,
            String::new(),
            &samples,
            50.0,
            ending,
            LogCounts::default(),
            Value::Null,
        )
    }

    fn read(n: usize) -> Option<IndependentRead> {
        Some(IndependentRead {
            episodes: n,
            read: n,
            ..IndependentRead::default()
        })
    }

    #[test]
    fn growth_is_measured_after_the_warm_up() {
        let s = service("web", [100_000, 200_000, 204_000]);
        assert_eq!(s.rss_after_warmup_mib, Some(200_000.0 / 1024.0));
        assert!((s.rss_growth_pct.unwrap() - 2.0).abs() < 1e-9);
        assert!(
            (s.cpu_pct_of_core - 1.0).abs() < 1e-9,
            "{}",
            s.cpu_pct_of_core
        );
    }

    #[test]
    fn each_goal_fails_on_its_own_defect() {
        let episodes = Episodes {
            recorded: 3,
            independent_read: read(3),
            ..Episodes::default()
        };
        let fine = [service("a", [1, 100, 104])];
        assert!(goals(&fine, &episodes, 0).iter().all(|g| g.met));
        let grown = [service("a", [1, 100, 106])];
        assert!(!goals(&grown, &episodes, 0)[0].met);
        assert!(!goals(&fine, &episodes, 1)[1].met);
        let flagged = Episodes {
            flags: vec!["x: gap".into()],
            ..episodes.clone()
        };
        assert!(!goals(&fine, &flagged, 0)[2].met);
        let unread = Episodes {
            independent_read: read(2),
            ..episodes.clone()
        };
        assert!(!goals(&fine, &unread, 0)[3].met);
        let mut killed = service("a", [1, 100, 104]);
        killed.ending.killed = true;
        assert!(!goals(&[killed], &episodes, 0)[4].met);
        // Nothing recorded meets nothing.
        let none = Episodes {
            independent_read: read(0),
            ..Episodes::default()
        };
        assert!(!goals(&fine, &none, 0)[2].met && !goals(&fine, &none, 0)[3].met);
    }
}
