//! `taco soak` for a minute, as a newcomer would run it for an hour: every service a process
//! of its own, episodes started and stopped by the scripted operator, derive runs, closed
//! loops, dashboard polls; then its report. The test checks that the soak measured what it
//! says (each service sampled from /proc, episodes recorded, derived and read by Python,
//! closed loops driven, the dashboard answering), not the goals: a 2-core machine under a
//! test suite may flag a cadence, which the soak must report, not hide.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

mod common;

#[test]
fn a_short_soak_measures_every_service_and_reads_every_episode() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("soak");
    let stdout = common::ok(
        common::taco()
            .args([
                "soak",
                "--minutes",
                "1",
                "--sample-s",
                "2",
                "--warmup-s",
                "20",
            ])
            .args([
                "--episode-s",
                "10",
                "15",
                "--derive-every-s",
                "25",
                "--json",
            ])
            .arg("--out")
            .arg(&out)
            .arg("--python")
            .arg(common::python())
            .output()
            .unwrap(),
    );
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let r = &v["report"];
    assert_eq!(
        r,
        &serde_json::from_slice::<serde_json::Value>(
            &std::fs::read(out.join("report.json")).unwrap()
        )
        .unwrap()["report"]
    );
    assert!(
        std::fs::read_to_string(out.join("report.md"))
            .unwrap()
            .contains("## Goals")
    );

    let services = r["services"].as_array().unwrap();
    let names: Vec<&str> = services
        .iter()
        .map(|s| s["name"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        ["teleop", "sim-r1", "collector", "sim-r2", "policy", "web"]
    );
    for s in services {
        let name = &s["name"];
        // Sampled the whole minute, every 2 s, from /proc.
        assert!(
            s["samples"].as_u64().unwrap() >= 20,
            "{name}: {}",
            s["samples"]
        );
        assert!(s["rss_end_mib"].as_f64().unwrap() > 1.0, "{name}");
        assert!(s["open_files_end"].as_u64().unwrap() > 2, "{name}");
        assert!(s["rss_growth_pct"].is_number(), "{name}");
        assert!(s["cpu_s"].as_f64().unwrap() > 0.0, "{name}");
        // Ran to the end and stopped on SIGINT by itself.
        assert_eq!(s["ending"]["how"], "clean", "{name}: {}", s["ending"]);
        assert_eq!(s["ending"]["early"], false, "{name}");
        assert_eq!(s["log"]["errors"], 0, "{name}: {}", s["log"]);
        // A later node on the host joins without trying (and warning about) the held port.
        let log = std::fs::read_to_string(out.join(format!("logs/{}.log", name.as_str().unwrap())))
            .unwrap();
        assert!(!log.contains("Unable to open listener"), "{name}: {log}");
    }
    // The bus said something of each service: its status stream was heard.
    let bus = |name: &str| services.iter().find(|s| s["name"] == name).unwrap()["bus"].clone();
    for (name, field) in [
        ("teleop", "status"),
        ("sim-r1", "state"),
        ("sim-r2", "state"),
        ("collector", "status"),
        ("policy", "status"),
    ] {
        let heard = bus(name)[field]["stream"]["messages"].as_u64().unwrap_or(0);
        assert!(heard > 10, "{name}: {}", bus(name));
    }
    // Episodes: recorded by the operator's menu presses, derived, read by Python's mcap.
    let e = &r["episodes"];
    let recorded = e["recorded"].as_u64().unwrap();
    assert!(recorded >= 2, "{e}");
    assert_eq!(e["derived"], e["recorded"], "{e}");
    let read = &e["independent_read"];
    assert!(read["not_run"].is_null(), "{read}");
    assert_eq!(read["read"], e["recorded"], "{read}");
    assert_eq!(read["messages"], e["messages"], "{read}");
    assert!(
        read["derived_steps"].as_u64().unwrap() > 15 * recorded,
        "{read}"
    );
    // Derive ran during the soak and at its end, each time successfully.
    let derives = r["derive_runs"].as_array().unwrap();
    assert!(derives.len() >= 3, "{derives:?}");
    assert!(derives.iter().all(|d| d["ok"] == true), "{derives:?}");
    // Closed loops on r2: asked for, driven (the server said so), the robot took commands.
    assert!(r["closed_loops_started"].as_u64().unwrap() >= 2, "{r}");
    assert!(r["policy_statuses_in_loop"].as_u64().unwrap() >= 2, "{r}");
    let accepted = bus("sim-r2")["last"]["commands"]["accepted"]
        .as_u64()
        .unwrap();
    assert!(accepted > 30, "{}", bus("sim-r2"));
    // The dashboard answered every poll.
    let web = &r["web"];
    assert!(web["requests"].as_u64().unwrap() >= 20, "{web}");
    assert_eq!(web["failures"], 0, "{web}");
    // The goals are evaluated from these figures, one line each.
    let goals = r["goals"].as_array().unwrap();
    assert_eq!(goals.len(), 5, "{goals:?}");
    assert_eq!(r["all_goals_met"], goals.iter().all(|g| g["met"] == true));
}
