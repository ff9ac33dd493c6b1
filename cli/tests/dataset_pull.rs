//! The dataset commands as a user runs them, in separate processes over Zenoh on loopback:
//! `taco sim generate` makes a dataset, `taco derive` derives it, `taco dataset serve` serves
//! it, `taco dataset catalog` lists it and `taco dataset pull` mirrors it byte for byte; then
//! the same through `taco router`, every process a client of it.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

mod common;
use common::{free_port, taco};

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    for sub in ["raw", "meta", "derived/15hz"] {
        let Ok(entries) = std::fs::read_dir(dir.join(sub)) else {
            continue;
        };
        for e in entries {
            let e = e.unwrap();
            if e.file_type().unwrap().is_file() {
                let name = format!("{sub}/{}", e.file_name().into_string().unwrap());
                out.push((name, std::fs::read(e.path()).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn a_served_dataset_is_listed_and_pulled_by_other_processes() {
    let src = tempfile::tempdir().unwrap();
    let ok = |out: std::process::Output| {
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8(out.stdout).unwrap()
    };
    ok(taco()
        .args(["sim", "generate", "--minutes", "0.5", "--seed", "1"])
        .args(["--dataset", "play", "--episode-s", "8", "12", "--out"])
        .arg(src.path())
        .output()
        .unwrap());
    let derived = ok(taco()
        .args(["derive", "--resize", "static=32x24", "--root"])
        .arg(src.path())
        .output()
        .unwrap());
    assert!(derived.contains("0 failed"), "{derived}");

    let port = free_port();
    let mut server = taco()
        .args(["dataset", "serve", "--duration-s", "60", "--root"])
        .arg(src.path())
        .args(["--zenoh-listen", &format!("tcp/127.0.0.1:{port}")])
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    wait_listening(port, "taco dataset serve");
    let connect = format!("tcp/127.0.0.1:{port}");
    let catalog = first_catalog(&["--zenoh-connect", &connect]);
    let episodes = catalog["episodes"].as_array().unwrap();
    assert!(!episodes.is_empty());
    assert_eq!(episodes[0]["derived_rates_hz"], serde_json::json!([15]));

    let dst = tempfile::tempdir().unwrap();
    let pulled = ok(taco()
        .args(["dataset", "pull", "--zenoh-connect", &connect, "--to"])
        .arg(dst.path())
        .output()
        .unwrap());
    assert!(pulled.contains("0 unchanged"), "{pulled}");
    let (a, b) = (
        files(&src.path().join("play")),
        files(&dst.path().join("play")),
    );
    assert!(!a.is_empty());
    assert_eq!(
        a.iter().map(|f| &f.0).collect::<Vec<_>>(),
        b.iter().map(|f| &f.0).collect::<Vec<_>>()
    );
    assert!(a == b, "the mirror differs from the source");
    // Pulled again: everything already there.
    let again = ok(taco()
        .args(["dataset", "pull", "--zenoh-connect", &connect, "--to"])
        .arg(dst.path())
        .output()
        .unwrap());
    assert!(again.contains(" 0 fetched"), "{again}");
    let _ = server.kill();
    let _ = server.wait();

    // Through `taco router`, the server and the asker both clients of it (clients reach each
    // other only through a router): the catalog and the files come the same way.
    let port = free_port();
    let mut router = taco()
        .args(["router", "--zenoh-listen", &format!("tcp/127.0.0.1:{port}")])
        .spawn()
        .unwrap();
    wait_listening(port, "taco router");
    let via = format!("tcp/127.0.0.1:{port}");
    let client = ["--zenoh-mode", "client", "--zenoh-connect", &via];
    let mut server = taco()
        .args(["dataset", "serve", "--duration-s", "60", "--root"])
        .arg(src.path())
        .args(client)
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let listed = first_catalog(&client);
    assert_eq!(listed, catalog);
    let routed = tempfile::tempdir().unwrap();
    ok(taco()
        .args(["dataset", "pull", "--to"])
        .arg(routed.path())
        .args(client)
        .output()
        .unwrap());
    assert!(
        files(&routed.path().join("play")) == a,
        "the routed mirror differs"
    );
    for p in [&mut server, &mut router] {
        let _ = p.kill();
        let _ = p.wait();
    }
}

/// `taco dataset catalog` with `bus` flags, asked again briefly: the queryable is declared just
/// after its process starts.
fn first_catalog(bus: &[&str]) -> serde_json::Value {
    for _ in 0..50 {
        let out = taco()
            .args(["dataset", "catalog", "--timeout-s", "2"])
            .args(bus)
            .output()
            .unwrap();
        if out.status.success() {
            return serde_json::from_slice(&out.stdout).unwrap();
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    panic!("no catalog through {bus:?}");
}

fn wait_listening(port: u16, what: &str) {
    let deadline = Instant::now() + Duration::from_secs(20);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(Instant::now() < deadline, "{what} never listened");
        std::thread::sleep(Duration::from_millis(50));
    }
}
