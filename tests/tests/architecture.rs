//! ARCHITECTURE.md's crate table and dependency rules, checked against `cargo metadata`.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

use serde_json::Value;

/// The host target triple (`rustc -vV`): the dependency graph is checked for the platform we
/// build on, which also keeps `cargo metadata --offline` from needing the sources of crates
/// only other platforms use (a fresh checkout has not downloaded them).
fn host_triple() -> String {
    let rustc = std::env::var("RUSTC").unwrap_or_else(|_| "rustc".into());
    let out = Command::new(rustc)
        .arg("-vV")
        .output()
        .expect("running rustc -vV");
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .find_map(|l| l.strip_prefix("host: "))
        .expect("rustc -vV names the host")
        .to_owned()
}

fn metadata() -> Value {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args([
            "metadata",
            "--format-version",
            "1",
            "--offline",
            "--filter-platform",
        ])
        .arg(host_triple())
        .current_dir(taco_tests::workspace_root())
        .output()
        .expect("running cargo metadata");
    assert!(
        out.status.success(),
        "cargo metadata failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// `crate -> (folder, allowed workspace deps)` from the table in ARCHITECTURE.md.
/// Per crate: (folder, crates it may depend on, crates only its tests may depend on — those
/// after `tests:` in the "may depend on" cell).
fn table() -> BTreeMap<String, (String, BTreeSet<String>, BTreeSet<String>)> {
    let text =
        std::fs::read_to_string(taco_tests::workspace_root().join("ARCHITECTURE.md")).unwrap();
    let ticked = |cell: &str| -> Vec<String> {
        cell.split('`')
            .skip(1)
            .step_by(2)
            .map(str::to_owned)
            .collect()
    };
    let mut rows = BTreeMap::new();
    for line in text.lines().filter(|l| l.starts_with("| `")) {
        let cells: Vec<&str> = line.trim_matches('|').split('|').map(str::trim).collect();
        assert_eq!(cells.len(), 4, "malformed table row: {line}");
        let folder = ticked(cells[0]).pop().unwrap();
        let krate = ticked(cells[1]).pop().unwrap();
        let (normal, dev) = cells[3].split_once("tests:").unwrap_or((cells[3], ""));
        let deps = ticked(normal).into_iter().collect();
        let dev_deps = ticked(dev).into_iter().collect();
        assert!(
            rows.insert(krate.clone(), (folder, deps, dev_deps))
                .is_none(),
            "{krate} listed twice"
        );
    }
    rows
}

struct Graph {
    /// Workspace crate names.
    members: BTreeSet<String>,
    /// Package id -> name.
    names: BTreeMap<String, String>,
    /// Package id -> ids of its normal and build dependencies.
    normal: BTreeMap<String, Vec<String>>,
    /// Workspace crate name -> names of its workspace dependencies of any kind.
    workspace_deps: BTreeMap<String, BTreeSet<String>>,
    /// Workspace crate name -> names of its normal and build workspace dependencies.
    workspace_normal_deps: BTreeMap<String, BTreeSet<String>>,
    /// Workspace crate name -> manifest folder relative to the root.
    folders: BTreeMap<String, String>,
    ids: BTreeMap<String, String>,
}

fn graph() -> Graph {
    let m = metadata();
    let root = m["workspace_root"].as_str().unwrap().to_owned();
    let member_ids: BTreeSet<String> = m["workspace_members"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap().to_owned())
        .collect();
    let mut names = BTreeMap::new();
    let mut folders = BTreeMap::new();
    let mut ids = BTreeMap::new();
    for p in m["packages"].as_array().unwrap() {
        let id = p["id"].as_str().unwrap().to_owned();
        let name = p["name"].as_str().unwrap().to_owned();
        if member_ids.contains(&id) {
            let manifest = p["manifest_path"].as_str().unwrap();
            let folder = manifest
                .strip_prefix(&root)
                .unwrap()
                .trim_start_matches('/')
                .trim_end_matches("Cargo.toml")
                .trim_end_matches('/')
                .to_owned();
            folders.insert(name.clone(), folder);
            ids.insert(name.clone(), id.clone());
        }
        names.insert(id, name);
    }
    let members: BTreeSet<String> = member_ids.iter().map(|id| names[id].clone()).collect();
    let mut normal = BTreeMap::new();
    let mut workspace_deps = BTreeMap::new();
    let mut workspace_normal_deps = BTreeMap::new();
    for node in m["resolve"]["nodes"].as_array().unwrap() {
        let id = node["id"].as_str().unwrap().to_owned();
        let mut n = Vec::new();
        let mut ws = BTreeSet::new();
        let mut ws_normal = BTreeSet::new();
        for d in node["deps"].as_array().unwrap() {
            let pkg = d["pkg"].as_str().unwrap().to_owned();
            let kinds = d["dep_kinds"].as_array().unwrap();
            if kinds
                .iter()
                .any(|k| k["kind"].is_null() || k["kind"] == "build")
            {
                n.push(pkg.clone());
                if member_ids.contains(&pkg) {
                    ws_normal.insert(names[&pkg].clone());
                }
            }
            if member_ids.contains(&pkg) {
                ws.insert(names[&pkg].clone());
            }
        }
        if member_ids.contains(&id) {
            workspace_deps.insert(names[&id].clone(), ws);
            workspace_normal_deps.insert(names[&id].clone(), ws_normal);
        }
        normal.insert(id, n);
    }
    Graph {
        members,
        names,
        normal,
        workspace_deps,
        workspace_normal_deps,
        folders,
        ids,
    }
}

impl Graph {
    /// Names of every package reachable from `krate` through normal and build dependencies.
    fn closure(&self, krate: &str) -> BTreeSet<String> {
        let mut seen = BTreeSet::new();
        let mut stack = vec![self.ids[krate].clone()];
        while let Some(id) = stack.pop() {
            for d in self.normal.get(&id).into_iter().flatten() {
                if seen.insert(d.clone()) {
                    stack.push(d.clone());
                }
            }
        }
        seen.into_iter().map(|id| self.names[&id].clone()).collect()
    }
}

#[test]
fn every_crate_is_in_the_table_and_follows_it() {
    let g = graph();
    let t = table();
    let listed: BTreeSet<String> = t.keys().cloned().collect();
    assert_eq!(
        listed, g.members,
        "ARCHITECTURE.md's table and the workspace disagree"
    );
    for (krate, (folder, allowed, tests_only)) in &t {
        assert_eq!(
            &g.folders[krate], folder,
            "{krate} lives in {}, the table says {folder}",
            g.folders[krate]
        );
        let normal = &g.workspace_normal_deps[krate];
        let extra: Vec<_> = normal.difference(allowed).collect();
        assert!(
            extra.is_empty(),
            "{krate} depends on {extra:?}, which ARCHITECTURE.md does not allow"
        );
        let any: BTreeSet<String> = allowed.union(tests_only).cloned().collect();
        let extra: Vec<_> = g.workspace_deps[krate].difference(&any).collect();
        assert!(
            extra.is_empty(),
            "{krate}'s tests depend on {extra:?}, which ARCHITECTURE.md does not allow"
        );
    }
}

#[test]
fn proto_is_pure_data() {
    let g = graph();
    assert!(
        g.workspace_deps["taco-proto"].is_empty(),
        "proto depends on {:?}",
        g.workspace_deps["taco-proto"]
    );
    let closure = g.closure("taco-proto");
    for forbidden in ["zenoh", "tokio", "axum", "hyper", "tch", "torch-sys"] {
        assert!(
            !closure.contains(forbidden),
            "taco-proto pulls in {forbidden}"
        );
    }
}

#[test]
fn libtorch_only_in_trainer_and_policy_server() {
    let g = graph();
    let allowed = ["taco-trainer", "taco-policy-server", "taco", "taco-tests"];
    for krate in &g.members {
        if g.closure(krate).contains("torch-sys") {
            assert!(allowed.contains(&krate.as_str()), "{krate} links libtorch");
        }
    }
    assert!(
        g.closure("taco-trainer").contains("torch-sys"),
        "the rule would be vacuous"
    );
}

#[test]
fn nothing_depends_on_tests_or_the_cli() {
    let g = graph();
    for (krate, deps) in &g.workspace_deps {
        for top in ["taco-tests", "taco"] {
            assert!(!deps.contains(top), "{krate} depends on {top}");
        }
    }
}
