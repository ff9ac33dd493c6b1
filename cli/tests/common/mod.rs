//! What the `taco` command's integration tests share: the binary, its output checked, a port.

#![allow(dead_code)] // each test binary uses its own part of these
#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::process::{Command, Output};

/// The `taco` binary under test, logging warnings only.
pub fn taco() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_taco"));
    c.env("RUST_LOG", "warn");
    c
}

/// The stdout of a command that must have succeeded (its stdout and stderr otherwise).
pub fn ok(out: Output) -> String {
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// A TCP port on 127.0.0.1 that was free a moment ago.
pub fn free_port() -> u16 {
    taco_bus::free_loopback_port().unwrap()
}

/// SIGINT, the Ctrl-C every taco service stops cleanly on.
pub fn interrupt(child: &std::process::Child) {
    if let Some(pid) = rustix::process::Pid::from_raw(child.id() as i32) {
        let _ = rustix::process::kill_process(pid, rustix::process::Signal::INT);
    }
}

/// Waits for `child` to exit successfully within `within` (killed and failing otherwise).
pub fn wait_ok(child: &mut std::process::Child, within: std::time::Duration, what: &str) {
    let deadline = std::time::Instant::now() + within;
    while std::time::Instant::now() < deadline {
        if let Some(status) = child.try_wait().unwrap() {
            assert!(status.success(), "{what}: {status}");
            return;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let _ = child.kill();
    panic!("{what} did not end within {within:?}");
}

/// The Python of `.venv` (made by `make setup`, with mcap and eclipse-zenoh), or
/// `$TACO_PYTHON`.
pub fn python() -> std::path::PathBuf {
    use std::path::PathBuf;
    std::env::var_os("TACO_PYTHON")
        .map(PathBuf::from)
        .or_else(|| option_env!("TACO_PYTHON").map(PathBuf::from))
        .unwrap_or_else(|| {
            PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.venv/bin/python"))
        })
}
