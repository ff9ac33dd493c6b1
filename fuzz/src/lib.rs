//! Fuzz targets: one function per decoder or endpoint that takes bytes from outside the
//! process. Each takes arbitrary bytes, must never panic on them, and checks what has to hold
//! of whatever it accepts (a decoded message encodes again and decodes to itself, a served
//! path stays in its dataset, a salvaged file is a complete MCAP, an accepted headset sample
//! is a valid wire message, an API error is never a 500).
//!
//! `fuzz_targets/` holds libFuzzer's entry points (built by `cargo fuzz` with the `libfuzzer`
//! feature, nightly); `corpus/<target>/` the committed seeds (`cargo run -p taco-fuzz --example
//! seeds` writes them) and every input that once failed, which `tests/corpora.rs` replays on
//! stable in `cargo test`. See docs/fuzzing.md.

pub mod curation;
pub mod dataset_service;
pub mod fixture;
pub mod mcap_index;
pub mod salvage;
pub mod web_api;
pub mod wire;
pub mod xr;

/// A target: it takes one input and panics on a finding.
pub type Target = fn(&[u8]);

/// Every target: its name (a `fuzz_targets/<name>.rs` and a `corpus/<name>/`) and its function.
pub const TARGETS: &[(&str, Target)] = &[
    ("wire", wire::run),
    ("dataset_service", dataset_service::run),
    ("curation", curation::run),
    ("mcap_index", mcap_index::run),
    ("salvage", salvage::run),
    ("web_api", web_api::run),
    ("xr", xr::run),
];

/// Splits `data` at its first `0` byte: (the text before it, the bytes after). Targets that
/// take a name and a payload read both from one input so that libFuzzer mutates them together.
pub fn split_text(data: &[u8]) -> (&str, &[u8]) {
    let (head, rest) = match data.iter().position(|&b| b == 0) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (data, &[][..]),
    };
    (std::str::from_utf8(head).unwrap_or(""), rest)
}
