//! What the LeRobot tests share: running a script of `tests/python/` with the released
//! `lerobot` package (`.venv-lerobot` from `make setup`), offline.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn lerobot_python() -> PathBuf {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.venv-lerobot/bin/python");
    assert!(p.exists(), "{} is missing: run `make setup`", p.display());
    p
}

/// Runs `tests/python/<script>` with `args`; its last stdout line, as JSON. `scratch` holds
/// the Hugging Face cache it may write (nothing outside the test's own directory).
pub fn run_lerobot_script(script: &str, args: &[&Path], scratch: &Path) -> Value {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/python")
        .join(script);
    let hf_home = scratch.join("hf-home");
    let output = Command::new(lerobot_python())
        .arg(path)
        .args(args)
        .env("HF_HUB_OFFLINE", "1")
        .env("HF_DATASETS_OFFLINE", "1")
        .env("HF_HOME", &hf_home)
        .env("HF_LEROBOT_HOME", hf_home.join("lerobot"))
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{script} failed:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let stdout = String::from_utf8_lossy(&output.stdout);
    let last = stdout.lines().last().unwrap_or_default();
    serde_json::from_str(last).unwrap_or_else(|e| panic!("{e}: {stdout}"))
}
