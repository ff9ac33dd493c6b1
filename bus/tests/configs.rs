//! The example Zenoh configurations in `configs/zenoh/` are accepted by Zenoh and keep taco's
//! defaults (multicast off).

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::path::PathBuf;

use taco_bus::BusArgs;

fn configs() -> Vec<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/zenoh");
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "json5"))
        .collect();
    files.sort();
    files
}

#[test]
fn example_configs_parse() {
    let files = configs();
    assert_eq!(files.len(), 3, "{files:?}");
    for file in files {
        let args = BusArgs {
            config_file: Some(file.clone()),
            ..BusArgs::default()
        };
        let config = args
            .zenoh_config()
            .unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        let text = format!("{config}");
        assert!(text.contains("7447"), "{}: {text}", file.display());
        // The mode comes from the file, multicast stays off.
        let mode = if text.contains(r#""mode":"router""#) {
            "router"
        } else {
            "client"
        };
        assert!(
            file.to_string_lossy().contains(mode),
            "{}: mode {mode}",
            file.display()
        );
        assert!(!args.multicast);
        // The send queue for camera frames as taco sizes it without a file.
        let queue = config
            .get_json("transport/link/tx/queue/size/data_high")
            .unwrap();
        assert_eq!(
            queue,
            taco_bus::TX_QUEUE_DATA_HIGH_BATCHES.to_string(),
            "{}",
            file.display()
        );
    }
    let flagless = BusArgs::default().zenoh_config().unwrap();
    assert_eq!(
        flagless
            .get_json("transport/link/tx/queue/size/data_high")
            .unwrap(),
        "16"
    );
}
