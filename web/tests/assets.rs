//! The embedded front end: every ES module under web/assets/ is served as it is on disk, as
//! JavaScript, and every relative import names one of them (a module left out of the server's
//! table would get the page's HTML, and the dashboard would not start).
#![allow(clippy::unwrap_used)]

mod common;

use std::path::{Path, PathBuf};

use axum::http::{StatusCode, header};

fn modules(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            modules(&p, out);
        } else if p.extension().is_some_and(|x| x == "js") {
            out.push(p);
        }
    }
}

/// The relative specifiers of a module's `import … from '…'` lines.
fn imports(text: &str) -> Vec<&str> {
    text.lines()
        .filter(|l| l.starts_with("import "))
        .filter_map(|l| l.rsplit_once(" from '")?.1.split_once('\'').map(|(s, _)| s))
        .filter(|s| s.starts_with('.'))
        .collect()
}

#[tokio::test]
async fn every_module_is_served_and_every_import_resolves() {
    let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets");
    let empty = tempfile::tempdir().unwrap();
    let a = common::api(empty.path(), vec![], vec![]).await;
    let mut files = vec![assets.join("app.js")];
    modules(&assets.join("js"), &mut files);
    assert!(files.len() > 10, "{} modules", files.len());
    let known: Vec<PathBuf> = files.iter().map(|f| f.canonicalize().unwrap()).collect();
    for file in &files {
        let rel = file.strip_prefix(&assets).unwrap().to_str().unwrap();
        let text = std::fs::read_to_string(file).unwrap();
        let got = a.get(&format!("/assets/{rel}")).await;
        assert_eq!(got.status, StatusCode::OK, "{rel}");
        assert_eq!(
            got.headers[header::CONTENT_TYPE],
            "text/javascript",
            "{rel}"
        );
        assert_eq!(got.headers[header::CACHE_CONTROL], "no-cache", "{rel}");
        assert!(
            got.body == text.as_bytes(),
            "{rel} is served, not as on disk"
        );
        for spec in imports(&text) {
            let target = file.parent().unwrap().join(spec).canonicalize();
            assert!(
                target.is_ok_and(|t| known.contains(&t)),
                "{rel} imports {spec}, which is not one of the modules"
            );
        }
    }
    // xr.js is the headset page's own script and stands alone.
    assert!(a.get("/assets/xr.js").await.status.is_success());
}
