#!/usr/bin/env bash
# cargo-fuzz (libFuzzer for Rust), for the fuzz targets of fuzz/ (`make fuzz`; `make test` only
# lints their entry points and replays their corpora on stable, so CI does not install it). It
# needs the nightly toolchain this kind of machine carries beside stable (rustup cannot fetch
# another one here). Idempotent: installs only when the pinned version is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

version=0.13.2
if ! cargo +nightly --version >/dev/null 2>&1; then
  echo "setup-fuzz: no nightly toolchain (rustup toolchain list): the fuzz targets cannot be built here" >&2
  exit 1
fi
have=$(cargo fuzz --version 2>/dev/null | awk '{print $2}' || true)
if [ "$have" != "$version" ]; then
  echo "setup-fuzz: installing cargo-fuzz $version from crates.io (~1 min)"
  cargo install --quiet --locked --version "$version" cargo-fuzz
fi
echo "setup-fuzz: done"
