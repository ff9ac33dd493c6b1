//! The soak's services as child processes of this same binary, as a lab runs them: each with
//! its log in a file, sampled from `/proc` (resident memory, open files, CPU time) and stopped
//! with SIGINT, the Ctrl-C every taco service shuts down cleanly on.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use serde::Serialize;

/// One look at a process.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct ProcSample {
    /// Seconds since the soak's services started.
    pub t_s: f64,
    pub rss_kib: u64,
    /// The private (anonymous) part of the resident set: heap, stacks, caches. The rest of
    /// RSS is file-backed pages shared with other processes (the binary, libtorch).
    pub anon_kib: u64,
    pub open_files: u64,
    /// User + system CPU time so far.
    pub cpu_s: f64,
}

/// A running service.
#[derive(Debug)]
pub struct Service {
    pub name: &'static str,
    pub args: Vec<String>,
    pub log: PathBuf,
    pub samples: Vec<ProcSample>,
    /// Why it is no longer running, once it is not.
    pub exit: Option<ExitStatus>,
    child: Child,
}

impl Service {
    /// Starts `exe args…` with stdout and stderr in `<logs>/<name>.log`.
    pub fn start(
        exe: &Path,
        name: &'static str,
        args: Vec<String>,
        logs: &Path,
        env: &[(&str, &str)],
    ) -> anyhow::Result<Self> {
        let log = logs.join(format!("{name}.log"));
        let out = File::create(&log).with_context(|| format!("creating {}", log.display()))?;
        let err = out.try_clone()?;
        let mut cmd = Command::new(exe);
        // A group of its own: a Ctrl-C in the soak's terminal reaches the soak, which stops
        // the services in its own order.
        std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        cmd.args(&args).stdin(Stdio::null()).stdout(out).stderr(err);
        for (k, v) in env {
            cmd.env(k, v);
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("starting {name}: {} {}", exe.display(), args.join(" ")))?;
        Ok(Self {
            name,
            args,
            log,
            samples: Vec::new(),
            exit: None,
            child,
        })
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Samples the process; false once it has exited (its status is kept).
    pub fn sample(&mut self, t_s: f64) -> bool {
        if self.poll_exit() {
            return false;
        }
        match read_proc(self.pid(), t_s) {
            Ok(s) => {
                self.samples.push(s);
                true
            }
            // Exited between the check and the read.
            Err(_) => !self.poll_exit(),
        }
    }

    fn poll_exit(&mut self) -> bool {
        if self.exit.is_none()
            && let Ok(Some(status)) = self.child.try_wait()
        {
            self.exit = Some(status);
        }
        self.exit.is_some()
    }

    /// SIGINT, then up to `grace` for it to finish what it holds (the collector finalizes its
    /// episode), then SIGKILL. Returns how it ended and whether it had to be killed.
    pub fn stop(&mut self, grace: Duration) -> (Option<ExitStatus>, bool) {
        if self.poll_exit() {
            return (self.exit, false);
        }
        if let Some(pid) = rustix::process::Pid::from_raw(self.pid() as i32) {
            let _ = rustix::process::kill_process(pid, rustix::process::Signal::INT);
        }
        let deadline = Instant::now() + grace;
        while Instant::now() < deadline {
            if self.poll_exit() {
                return (self.exit, false);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.child.kill();
        self.exit = self.child.wait().ok();
        (self.exit, true)
    }
}

impl Drop for Service {
    fn drop(&mut self) {
        // A soak that fails half-way must not leave services running.
        if !self.poll_exit() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Resident set, open descriptors and CPU time of `pid`, from `/proc`.
pub fn read_proc(pid: u32, t_s: f64) -> std::io::Result<ProcSample> {
    let dir = PathBuf::from(format!("/proc/{pid}"));
    let status = std::fs::read_to_string(dir.join("status"))?;
    let stat = std::fs::read_to_string(dir.join("stat"))?;
    let open_files = std::fs::read_dir(dir.join("fd"))?.count() as u64;
    Ok(ProcSample {
        t_s,
        rss_kib: status_kib(&status, "VmRSS:").unwrap_or(0),
        anon_kib: status_kib(&status, "RssAnon:").unwrap_or(0),
        open_files,
        cpu_s: cpu_ticks(&stat).unwrap_or(0) as f64
            / rustix::param::clock_ticks_per_second().max(1) as f64,
    })
}

/// A `Name:  1234 kB` line of `/proc/<pid>/status`.
fn status_kib(status: &str, name: &str) -> Option<u64> {
    status
        .lines()
        .find_map(|l| l.strip_prefix(name))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
}

/// utime + stime (fields 14 and 15) of `/proc/<pid>/stat`, counted after the command name,
/// which is in parentheses and may itself hold spaces and parentheses.
fn cpu_ticks(stat: &str) -> Option<u64> {
    let rest = &stat[stat.rfind(')')? + 1..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // `rest` starts at field 3 (the state).
    let utime: u64 = fields.get(11)?.parse().ok()?;
    let stime: u64 = fields.get(12)?.parse().ok()?;
    Some(utime + stime)
}

/// Lines of a service's log at ERROR and at WARN, and the first few errors' texts.
#[derive(Debug, Clone, Default, Serialize)]
pub struct LogCounts {
    pub errors: u64,
    pub warnings: u64,
    pub first_errors: Vec<String>,
}

/// Counts the tracing levels in a log written without colour (`<time>  WARN target: …`).
pub fn log_counts(log: &Path) -> LogCounts {
    let text = std::fs::read(log).unwrap_or_default();
    let mut counts = LogCounts::default();
    for line in String::from_utf8_lossy(&text).lines() {
        match line.split_whitespace().nth(1) {
            Some("ERROR") => {
                counts.errors += 1;
                if counts.first_errors.len() < 5 {
                    counts.first_errors.push(line.chars().take(400).collect());
                }
            }
            Some("WARN") => counts.warnings += 1,
            _ => {}
        }
    }
    counts
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stat_fields_are_counted_after_a_command_name_with_spaces_and_parentheses() {
        let stat = "4242 (taco (x) y) S 1 4242 4242 0 -1 4194304 100 0 0 0 731 129 0 0 20 0 9 0";
        assert_eq!(cpu_ticks(stat), Some(860));
        assert_eq!(cpu_ticks("garbage"), None);
    }

    #[test]
    fn resident_memory_comes_from_vm_rss() {
        let status = "Name:\ttaco\nVmPeak:\t  99 kB\nVmRSS:\t   51200 kB\nRssAnon:\t 2048 kB\n";
        assert_eq!(status_kib(status, "VmRSS:"), Some(51200));
        assert_eq!(status_kib(status, "RssAnon:"), Some(2048));
        assert_eq!(status_kib("Name:\tx\n", "VmRSS:"), None);
    }

    #[test]
    fn this_process_can_be_sampled() {
        let s = read_proc(std::process::id(), 0.0).unwrap();
        assert!(
            s.rss_kib >= s.anon_kib && s.anon_kib > 0 && s.open_files > 0,
            "{s:?}"
        );
    }

    #[test]
    fn log_levels_are_counted() {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("x.log");
        std::fs::write(
            &log,
            "2026-12-21T00:00:00Z  INFO a: fine\n2026-12-21T00:00:01Z  WARN a: odd\n\
             2026-12-21T00:00:02Z ERROR a: broken\nnot a log line\n",
        )
        .unwrap();
        let c = log_counts(&log);
        assert_eq!((c.errors, c.warnings), (1, 1));
        assert!(c.first_errors[0].ends_with("broken"));
    }
}
