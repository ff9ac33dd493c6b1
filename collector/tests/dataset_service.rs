//! The dataset service: which paths it serves, its answers over real Zenoh on loopback
//! (catalog, manifest, sidecars, file ranges by payload or by parameters, typed errors), and
//! `pull` mirroring a dataset with checksums, resuming after an interruption and fetching a
//! corrupted partial again.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::sync::Arc;
use std::time::Duration;

use taco_bus::Bus;
use taco_bus::QueryError;
use taco_collector::dataset_node::{self, ZenohRemote};
use taco_collector::dataset_service::{DatasetFiles, dataset_path};
use taco_collector::derive::{self, DeriveConfig};
use taco_collector::pull::{self, PullError, Remote};
use taco_dataset::episode::EpisodeWriter;
use taco_dataset::{DatasetLayout, EpisodeId, Sidecar};
use taco_proto::{
    DatasetCatalog, DatasetManifest, ErrorCode, FileRange, RobotState, WireMessage, examples,
};

const T0: u64 = 1_797_206_400_000_000_000;

/// A dataset of `n` small episodes (robot states only, 2 s at 30 Hz), with sidecars and a
/// 15 Hz derivation.
fn dataset(root: &std::path::Path, n: u32) -> DatasetLayout {
    let layout = DatasetLayout::new(root, "play").unwrap();
    for counter in 1..=n {
        let base = T0 + u64::from(counter) * 100_000_000_000;
        let id = EpisodeId::new(base, "r1", counter).unwrap();
        let mut w = EpisodeWriter::create(&layout, &id).unwrap();
        for i in 0..60u64 {
            let s = RobotState {
                stamp_ns: base + i * 33_333_333,
                seq: i,
                ..examples::robot_state()
            };
            let t = s.stamp_ns;
            w.write(
                "taco/r1/robot/state",
                RobotState::ENCODING,
                t,
                t,
                i,
                &s.encode().unwrap(),
            )
            .unwrap();
        }
        w.finish(Default::default()).unwrap();
        Sidecar {
            episode_id: id.to_string(),
            duration_s: 2.0,
            excluded: counter == 2,
            ..Sidecar::default()
        }
        .write(&layout.sidecar(&id))
        .unwrap();
    }
    derive::derive_dataset(&layout, &DeriveConfig::default(), |_, _, _| {}).unwrap();
    layout
}

#[test]
fn only_the_files_of_the_layout_are_served() {
    let layout = DatasetLayout::new(std::path::Path::new("/data"), "play").unwrap();
    let id = "20261214T000005Z-r1-0001";
    for ok in [
        format!("raw/{id}.mcap"),
        format!("meta/{id}.json"),
        format!("derived/15hz/{id}.mcap"),
        "derived/15hz/stats.json".to_owned(),
    ] {
        let p = dataset_path(&layout, &ok).unwrap();
        assert!(p.starts_with("/data/play"), "{ok} → {}", p.display());
    }
    for bad in [
        "../secret".to_owned(),
        format!("raw/../../{id}.mcap"),
        format!("raw/{id}.mcap.partial"),
        format!("trash/{id}.mcap"),
        "meta/passwd.json".to_owned(),
        format!("derived/../{id}.mcap"),
        format!("derived/15hz/../../raw/{id}.mcap"),
        "derived/xhz/stats.json".to_owned(),
        String::new(),
    ] {
        assert!(dataset_path(&layout, &bad).is_err(), "{bad} was accepted");
    }
}

/// A remote that fails after `left` ranges, like a network cut mid-pull.
struct Flaky<'a> {
    inner: &'a DatasetFiles,
    left: u32,
    served: u64,
}

impl Remote for Flaky<'_> {
    async fn manifest(&mut self) -> Result<DatasetManifest, PullError> {
        Ok(self.inner.manifest())
    }

    async fn range(&mut self, path: &str, range: FileRange) -> Result<Vec<u8>, PullError> {
        if self.left == 0 {
            return Err(PullError::Remote("connection lost".into()));
        }
        self.left -= 1;
        // Small ranges, so that an interruption falls inside a file.
        let range = FileRange {
            len: range.len.min(4096),
            ..range
        };
        let bytes = self.inner.read_range(path, range).unwrap();
        self.served += bytes.len() as u64;
        Ok(bytes)
    }
}

fn same_tree(a: &DatasetLayout, b: &DatasetLayout) {
    let files = taco_collector::dataset_service::dataset_files(a);
    assert_eq!(files, taco_collector::dataset_service::dataset_files(b));
    for f in &files {
        let (pa, pb) = (dataset_path(a, f).unwrap(), dataset_path(b, f).unwrap());
        assert!(
            std::fs::read(pa).unwrap() == std::fs::read(pb).unwrap(),
            "{f} differs"
        );
    }
}

#[tokio::test]
async fn pull_mirrors_verifies_and_resumes() {
    let src_dir = tempfile::tempdir().unwrap();
    let src = dataset(src_dir.path(), 3);
    let files = DatasetFiles::new(src.clone());
    let manifest = files.manifest();
    // 3 raw, 3 sidecars, 2 derived (one episode is excluded), stats.json.
    assert_eq!(manifest.files.len(), 9, "{:?}", manifest.files);
    let total: u64 = manifest.files.iter().map(|f| f.bytes).sum();

    let dst_dir = tempfile::tempdir().unwrap();
    let dst = DatasetLayout::new(dst_dir.path(), "play").unwrap();
    // Cut after a few ranges: an error, and what was fetched stays for the next pull.
    let mut flaky = Flaky {
        inner: &files,
        left: 3,
        served: 0,
    };
    let err = pull::pull(&mut flaky, &dst, |_| {}).await.unwrap_err();
    assert!(err.to_string().contains("connection lost"), "{err}");
    // A corrupted partial of another file (as if the remote file had changed).
    let last = manifest.files.last().unwrap();
    let raw_path = dataset_path(&dst, &last.path).unwrap();
    let mut partial = raw_path.as_os_str().to_owned();
    partial.push(".pull-partial");
    std::fs::create_dir_all(raw_path.parent().unwrap()).unwrap();
    std::fs::write(&partial, b"not the right bytes").unwrap();

    let mut remote = &files;
    let report = pull::pull(&mut remote, &dst, |_| {}).await.unwrap();
    assert_eq!(report.files, 9);
    assert!(report.bytes_resumed > 0, "{report:?}");
    assert_eq!(report.refetched, 1, "{report:?}");
    // Everything the cut pull fetched was used (a finished file, then a partial one resumed);
    // the corrupted partial was continued, failed its checksum and was fetched whole again.
    let junk = b"not the right bytes".len() as u64;
    let kept: u64 = manifest.files[..report.unchanged as usize]
        .iter()
        .map(|f| f.bytes)
        .sum();
    assert_eq!(report.refetched, 1, "{report:?}");
    assert_eq!(
        kept + report.bytes_resumed,
        flaky.served + junk,
        "{report:?}"
    );
    assert!(report.bytes_resumed > junk, "nothing resumed: {report:?}");
    assert_eq!(
        report.bytes_fetched,
        total - flaky.served + (last.bytes - junk),
        "{report:?}"
    );
    same_tree(&src, &dst);

    // Pulled again: nothing to fetch. A local-only file is kept and counted.
    let extra = EpisodeId::new(T0 + 9_000_000_000_000, "r1", 9).unwrap();
    Sidecar::default().write(&dst.sidecar(&extra)).unwrap();
    let again = pull::pull(&mut remote, &dst, |_| {}).await.unwrap();
    assert_eq!(
        (again.unchanged, again.fetched, again.bytes_fetched),
        (9, 0, 0)
    );
    assert_eq!(again.local_only, 1);
}

#[tokio::test(flavor = "multi_thread")]
async fn the_service_answers_over_zenoh_and_a_pull_goes_through_it() {
    let src_dir = tempfile::tempdir().unwrap();
    let src = dataset(src_dir.path(), 2);
    let (server, client) = Bus::loopback_pair().await.unwrap();
    let files = Arc::new(DatasetFiles::new(src.clone()));
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let service = tokio::spawn(async move {
        let report = dataset_node::serve(&server, files, async {
            let _ = stopped.await;
        })
        .await;
        server.close().await.unwrap();
        report
    });
    let timeout = Duration::from_secs(10);
    let remote = ZenohRemote::new(client.clone(), "play", timeout).unwrap();
    // The queryable may take a moment to be known to the other session.
    let catalog: DatasetCatalog = {
        let mut tries = 0;
        loop {
            match remote.catalog().await {
                Ok(c) => break c,
                Err(_) if tries < 50 => {
                    tries += 1;
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
                Err(e) => panic!("{e}"),
            }
        }
    };
    assert_eq!(catalog.dataset, "play");
    assert_eq!(catalog.episodes.len(), 2);
    assert!(catalog.episodes[1].excluded);
    assert_eq!(catalog.episodes[0].derived_rates_hz, [15]);
    assert!(catalog.episodes[1].derived_rates_hz.is_empty());
    assert_eq!(catalog.episodes[0].duration_s, Some(2.0));

    let key = |item: &str| format!("taco/datasets/play/{item}");
    let raw = &catalog.episodes[0].episode_id;
    let expect = std::fs::read(src.raw(&raw.parse().unwrap())).unwrap();
    // A range by payload, and by selector parameters (for clients without our types).
    let range = FileRange {
        offset: 8,
        len: 100,
    };
    let bytes = client
        .get_bytes(&key(&format!("file/raw/{raw}.mcap")), Some(&range), timeout)
        .await
        .unwrap()
        .unwrap();
    assert_eq!(bytes, expect[8..108]);
    let bytes = client
        .get_bytes::<FileRange>(
            &key(&format!("file/raw/{raw}.mcap?offset=0;len=16")),
            None,
            timeout,
        )
        .await
        .unwrap()
        .unwrap();
    assert_eq!(bytes, expect[..16]);
    // Past the end: empty.
    let past = FileRange {
        offset: expect.len() as u64 + 10,
        len: 10,
    };
    let bytes = client
        .get_bytes(&key(&format!("file/raw/{raw}.mcap")), Some(&past), timeout)
        .await
        .unwrap()
        .unwrap();
    assert!(bytes.is_empty());
    let sidecar = client
        .get_bytes::<FileRange>(&key(&format!("sidecar/{raw}")), None, timeout)
        .await
        .unwrap()
        .unwrap();
    let sidecar: Sidecar = serde_json::from_slice(&sidecar).unwrap();
    assert_eq!(&sidecar.episode_id, raw);

    // Typed errors, and the service goes on.
    let refused = |r: Result<Vec<u8>, QueryError>| match r {
        Err(QueryError::Remote(e)) => e.code,
        other => panic!("{other:?}"),
    };
    let bad = [
        (
            key("file/../../etc/passwd"),
            Some(range),
            ErrorCode::BadRequest,
        ),
        (
            key("file/raw/20261214T000005Z-r1-0099.mcap"),
            Some(range),
            ErrorCode::NotFound,
        ),
        (
            key(&format!("file/raw/{raw}.mcap")),
            None,
            ErrorCode::BadRequest,
        ),
        // Too long a range (our types refuse to encode it: sent as parameters).
        (
            key(&format!("file/raw/{raw}.mcap?offset=0;len=1073741824")),
            None,
            ErrorCode::BadRequest,
        ),
        (key("nonsense"), None, ErrorCode::BadRequest),
        (key("sidecar/not-an-id"), None, ErrorCode::BadRequest),
    ];
    for (k, payload, code) in bad {
        let r = client
            .get_bytes(&k, payload.as_ref(), timeout)
            .await
            .unwrap();
        assert_eq!(refused(r), code, "{k}");
    }
    // A malformed payload is refused by the bus layer.
    let garbage = client
        .session()
        .get(key(&format!("file/raw/{raw}.mcap")))
        .payload(b"{not json".to_vec())
        .encoding(FileRange::ENCODING)
        .timeout(timeout)
        .await
        .unwrap();
    let reply = garbage.recv_async().await.unwrap();
    assert!(reply.result().is_err());

    // A whole pull over Zenoh.
    let dst_dir = tempfile::tempdir().unwrap();
    let dst = DatasetLayout::new(dst_dir.path(), "play").unwrap();
    let mut remote = remote;
    let report = pull::pull(&mut remote, &dst, |_| {}).await.unwrap();
    assert_eq!(report.fetched, report.files);
    same_tree(&src, &dst);

    stop.send(()).unwrap();
    let served = service.await.unwrap().unwrap();
    assert!(served.refused >= 6, "{served:?}");
    assert!(served.bytes_sent > 0);
    client.close().await.unwrap();
}
