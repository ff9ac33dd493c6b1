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
        "sim",
        "robot",
        "teleop",
        "collect",
        "derive",
        "train",
        "serve",
        "eval",
        "experiment",
        "web",
        "router",
        "foxglove",
        "demo",
        "bench",
    ] {
        assert!(
            text.lines().any(|l| l.trim_start().starts_with(sub)),
            "--help lacks {sub}:\n{text}"
        );
    }
}

#[test]
fn web_refuses_unsafe_or_impossible_flags() {
    for (args, says) in [
        (&["web", "--listen", "0.0.0.0:0"][..], "--token"),
        (
            &["web", "--listen", "0.0.0.0:0", "--token", "short"][..],
            "at least 8",
        ),
        (&["web", "--remote"][..], "--dataset"),
        (&["web", "--remote", "--dataset", "../x"][..], "dataset"),
        (&["foxglove", "--listen", "0.0.0.0:0"][..], "--token"),
        (
            &["foxglove", "--listen", "0.0.0.0:0", "--token", "short"][..],
            "at least 8",
        ),
    ] {
        let out = taco().args(args).env("RUST_LOG", "error").output().unwrap();
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8(out.stderr).unwrap();
        assert!(err.contains(says), "{args:?}: {err}");
    }
}

#[test]
fn web_serves_the_dashboard_until_its_duration_ends() {
    use std::io::{Read as _, Write as _};
    let root = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(root.path().join("play/raw")).unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mut child = taco()
        .args([
            "web",
            "--duration-s",
            "20",
            "--listen",
            &format!("127.0.0.1:{port}"),
            "--root",
        ])
        .arg(root.path())
        .env("RUST_LOG", "error")
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let get = |path: &str| -> Option<String> {
        let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).ok()?;
        write!(
            s,
            "GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n"
        )
        .ok()?;
        let mut out = String::new();
        s.read_to_string(&mut out).ok()?;
        Some(out)
    };
    let mut answer = None;
    for _ in 0..200 {
        answer = get("/api/info");
        if answer.is_some() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let info = answer.expect("the dashboard answers");
    assert!(
        info.starts_with("HTTP/1.1 200") && info.contains("\"datasets\":[\"play\"]"),
        "{info}"
    );
    let page = get("/").unwrap();
    assert!(
        page.contains("<html") || page.contains("<!doctype"),
        "{page}"
    );
    child.kill().unwrap();
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains(&format!("http://127.0.0.1:{port}/")),
        "{stdout}"
    );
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
    // The dashboard served the demo's episodes, both runs and the evaluation, then stopped.
    assert!(stdout.contains("  web       "), "{stdout}");
    assert!(stdout.contains(" 2 runs, 1 evaluation tables"), "{stdout}");
    assert!(!stdout.contains("Ctrl-C"), "--exit does not wait: {stdout}");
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
    let v = bench_json("web", "0.005");
    assert_eq!(v["results"].as_array().unwrap().len(), 3);
    assert!(v["config"]["plot_points"].as_u64().unwrap() > 100);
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
