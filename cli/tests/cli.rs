//! The command line as a user runs it: the real binary, real files.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::process::Command;

fn taco() -> Command {
    Command::new(env!("CARGO_BIN_EXE_taco"))
}

#[test]
fn help_lists_every_subcommand() {
    let out = taco().arg("--help").output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for sub in [
        "sim", "teleop", "collect", "derive", "train", "serve", "eval", "web", "demo", "bench",
    ] {
        assert!(
            text.lines().any(|l| l.trim_start().starts_with(sub)),
            "--help lacks {sub}:\n{text}"
        );
    }
}

#[test]
fn subcommands_not_built_yet_say_so_and_fail() {
    let out = taco().args(["web", "--some-flag", "x"]).output().unwrap();
    assert_eq!(out.status.code(), Some(3), "taco web");
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("not available yet") && err.contains("issue"),
        "taco web: {err}"
    );
    assert!(out.stdout.is_empty(), "taco web printed to stdout");
}

#[test]
fn serve_and_eval_refuse_to_run_without_something_to_do() {
    let out = taco().args(["serve", "--device", "cpu"]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("--checkpoint") && err.contains("--model"),
        "{err}"
    );
    let out = taco().arg("eval").output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("--policy") && err.contains("--oracle"),
        "{err}"
    );
    let out = taco()
        .args(["eval", "--oracle", "--protocols", "sideways"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8(out.stderr).unwrap().contains("sideways"));
}

#[test]
fn derive_refuses_bad_flags_and_reports_an_empty_dataset() {
    let out = taco().args(["derive", "--rate", "60"]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("--rate 60"), "{err}");
    let out = taco()
        .args(["derive", "--resize", "static=0x1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let dir = tempfile::tempdir().unwrap();
    let out = taco()
        .args(["derive", "--root"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("0 derived"), "{text}");
    // Nothing to describe: no stats.json, no folders.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}

#[test]
fn sim_refuses_bad_flags_with_a_clear_error() {
    let out = taco().args(["sim", "--rate-hz", "0"]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("--rate-hz"), "{err}");
    let out = taco()
        .args(["sim", "--operator-commands"])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(2),
        "clap: --operator-commands requires --operator"
    );
}

#[test]
fn collect_refuses_bad_flags_with_a_clear_error() {
    let out = taco()
        .args(["collect", "--flush-ms", "5000", "--duration-s", "1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("--flush-ms"), "{err}");
}

#[test]
fn teleop_refuses_bad_flags_with_a_clear_error() {
    let out = taco()
        .args(["teleop", "--workspace", "sphere"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("--workspace"), "{err}");
}

#[test]
fn demo_runs_to_its_end_and_exits() {
    let dir = tempfile::tempdir().unwrap();
    let out = taco()
        .args(["demo", "--exit", "--messages", "60", "--out"])
        .arg(dir.path())
        .env("RUST_LOG", "error")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "demo failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("60 robot states") || stdout.contains("of 60 robot states"),
        "{stdout}"
    );
    assert!(stdout.contains("3 malformed samples skipped"), "{stdout}");
    assert!(dir.path().join("schemas/taco.RobotState.json").exists());
    assert!(dir.path().join("schemas/foxglove.RawImage.fds").exists());
    // LMP, then TACO-RL from it, trained on the demo's recordings, with their checkpoints.
    for (run, id) in [
        ("demo-lmp", "lmp-00000300"),
        ("demo-tacorl", "tacorl-00000200"),
    ] {
        let dir = dir.path().join("runs").join(run).join("checkpoints");
        let latest = std::fs::read_to_string(dir.join("latest")).unwrap();
        assert_eq!(latest.trim(), id);
        assert!(dir.join(format!("{id}.safetensors")).exists());
    }
    assert!(stdout.contains("lmp     300 steps, loss"), "{stdout}");
    assert!(stdout.contains("tacorl  200 steps, q1_bellman"), "{stdout}");
    // The simulator ran with the operator and left PNG snapshots of both cameras.
    for cam in ["static", "gripper"] {
        for kind in ["rgb", "depth"] {
            let png = std::fs::read(dir.path().join(format!("sim/{cam}_{kind}.png"))).unwrap();
            assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        }
    }
    assert!(stdout.contains("controller samples at 90 Hz"), "{stdout}");
    assert!(
        stdout.contains("calibrated from the operator's gesture (cal-"),
        "{stdout}"
    );
}

/// Runs `taco bench <name> --json`, checks the common shape, returns the object.
fn bench_json(name: &str, scale: &str) -> serde_json::Value {
    let out = taco()
        .args(["bench", name, "--json", "--scale", scale])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["bench"], name);
    assert!(v["machine"]["cores"].as_u64().unwrap() >= 1);
    let results = v["results"].as_array().unwrap();
    assert!(!results.is_empty());
    for r in results {
        assert!(r["taco"].as_f64().unwrap() > 0.0);
        assert!(r["baseline_value"].as_f64().unwrap() > 0.0);
        assert!(r["cost_ratio"].as_f64().unwrap() > 0.0);
    }
    v
}

#[test]
fn bench_prints_one_json_object_with_ratios() {
    bench_json("proto", "0.01");
    let v = bench_json("sim", "0.1");
    assert_eq!(v["results"].as_array().unwrap().len(), 4);
    assert!(v["config"]["faster_than_real_time"].as_f64().unwrap() > 1.0);
    let v = bench_json("teleop", "0.05");
    assert_eq!(v["results"].as_array().unwrap().len(), 6);
    // The far end ran as its own process and answered on every path.
    for path in ["bare_echo", "mapping_in_callback", "node_path"] {
        assert!(
            v["config"]["two_process_us"][path]["p99"].as_f64().unwrap() > 0.0,
            "{path}"
        );
    }
    let bad = taco().args(["bench", "nonexistent"]).output().unwrap();
    assert!(!bad.status.success());
}

#[test]
fn schemas_are_written_and_parse() {
    let dir = tempfile::tempdir().unwrap();
    let out = taco()
        .args(["schemas", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(out.status.success());
    let json: serde_json::Value = serde_json::from_slice(
        &std::fs::read(dir.path().join("taco.VrControllerState.json")).unwrap(),
    )
    .unwrap();
    assert!(json["properties"]["tracking_from_controller"].is_object());
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        taco_proto::all_schemas().len()
    );
}
