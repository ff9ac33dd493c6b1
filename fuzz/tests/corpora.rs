//! Every committed input of every fuzz target (its seeds and the inputs that once failed)
//! replayed on stable, so that the targets build and a fixed crash stays fixed.

use std::path::Path;

#[test]
fn every_corpus_input_runs_clean() {
    let corpus = Path::new(env!("CARGO_MANIFEST_DIR")).join("corpus");
    for &(target, run) in taco_fuzz::TARGETS {
        let dir = corpus.join(target);
        let mut inputs: Vec<_> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{dir:?}: {e}"))
            .flatten()
            .map(|e| e.path())
            .collect();
        inputs.sort();
        assert!(!inputs.is_empty(), "{target} has no seeds in {dir:?}");
        for input in inputs {
            let data = std::fs::read(&input).unwrap_or_else(|e| panic!("{input:?}: {e}"));
            run(&data);
        }
    }
}

#[test]
fn every_target_has_an_entry_point() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz_targets");
    for &(target, _) in taco_fuzz::TARGETS {
        let path = dir.join(format!("{target}.rs"));
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path:?}: {e}"));
        assert!(
            text.contains(&format!("taco_fuzz::{target}::run")),
            "{path:?} does not call its target"
        );
    }
}
