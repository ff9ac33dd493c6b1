//! Cross-crate end-to-end tests of taco: architecture rules, Zenoh interop with Python, whole
//! pipelines. The tests live in `tests/tests/`; this library holds what they share.

use std::path::PathBuf;

/// The workspace root.
pub fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The Python of `.venv` (made by `make setup`), which has eclipse-zenoh, mcap and numpy.
pub fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("TACO_PYTHON") {
        return p.into();
    }
    if let Some(p) = option_env!("TACO_PYTHON") {
        return p.into();
    }
    workspace_root().join(".venv/bin/python")
}

/// [`python`], failing the test with the fix when `make setup` has not run.
pub fn require_python() -> PathBuf {
    let p = python();
    assert!(p.exists(), "{} is missing: run `make setup`", p.display());
    p
}

/// A TCP port on 127.0.0.1 that was free a moment ago.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or(0)
}
