#!/usr/bin/env bash
# Runs every fuzz target of fuzz/ for SECONDS each (default 60) with libFuzzer (cargo fuzz,
# nightly, AddressSanitizer): `make fuzz` (FUZZ_SECONDS, an hour by default). New inputs go to a scratch
# corpus seeded from the committed fuzz/corpus/<target>/, which is only read. A crash leaves
# its input in fuzz/artifacts/<target>/ and fails the run; each target's figures (runs,
# coverage, corpus) go to target/fuzz/report/<target>.txt and one line each to stdout.
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=${1:-60}
shift || true
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
  mapfile -t targets < <(ls fuzz/fuzz_targets | sed -n 's/\.rs$//p')
fi
if ! cargo +nightly --version >/dev/null 2>&1; then
  echo "fuzz: no nightly toolchain: cannot build the fuzz targets" >&2
  exit 1
fi
build=(cargo +nightly fuzz build -O --features libfuzzer --fuzz-dir fuzz --target-dir target/fuzz)
echo "fuzz: building the targets (nightly, AddressSanitizer, target/fuzz)"
"${build[@]}"
bin=target/fuzz/x86_64-unknown-linux-gnu/release
report=target/fuzz/report
mkdir -p "$report"
failed=0
for t in "${targets[@]}"; do
  scratch=$(mktemp -d)
  mkdir -p "fuzz/artifacts/$t"
  # -rss_limit_mb: a target that needs more than 2 GB for one input is a finding (an
  # allocation taken from a length in the input).
  if "$bin/$t" "$scratch" "fuzz/corpus/$t" -max_total_time="$seconds" -rss_limit_mb=2048 \
      -print_final_stats=1 -artifact_prefix="fuzz/artifacts/$t/" >"$report/$t.txt" 2>&1; then
    status=ok
  else
    status=CRASH
    failed=1
  fi
  runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$report/$t.txt")
  cov=$(grep -o 'cov: [0-9]*' "$report/$t.txt" | tail -1 | awk '{print $2}')
  ft=$(grep -o 'ft: [0-9]*' "$report/$t.txt" | tail -1 | awk '{print $2}')
  corpus=$(find "$scratch" -type f | wc -l)
  echo "fuzz: $t: $status, ${seconds} s, ${runs:-?} runs, coverage ${cov:-?} edges / ${ft:-?} features, +$corpus new inputs"
  [ "$status" = ok ] || tail -40 "$report/$t.txt" >&2
  rm -rf "$scratch"
done
exit $failed
