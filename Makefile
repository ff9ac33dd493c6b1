# The front door. `make test` and `make demo` set up what they need first.
SHELL := /bin/bash
CARGO ?= cargo

.PHONY: setup bench-setup test lint fmt demo bench fuzz clean-venv

setup:
	@scripts/setup.sh

# The PyTorch baseline of `taco bench train` (the full torch wheel, .venv-bench/).
bench-setup:
	@scripts/bench-setup.sh

# Everything CI runs: formatting, lints (the fuzz targets' libFuzzer entry points included),
# docs without broken links, the whole test suite (which replays every committed fuzz input;
# the coverage-guided runs are `make fuzz`, docs/fuzzing.md).
test: setup
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets --features taco-fuzz/libfuzzer --quiet -- -D warnings
	RUSTDOCFLAGS="-D warnings" $(CARGO) doc --workspace --no-deps --quiet
	$(CARGO) test --workspace

# Coverage-guided fuzzing (libFuzzer, nightly, cargo-fuzz installed on first use): each target
# for FUZZ_SECONDS, an hour by default; `make fuzz FUZZ_SECONDS=60 FUZZ_TARGETS="wire xr"`.
FUZZ_SECONDS ?= 3600
FUZZ_TARGETS ?=
fuzz: setup
	scripts/setup-fuzz.sh
	scripts/fuzz.sh $(FUZZ_SECONDS) $(FUZZ_TARGETS)

lint: setup
	$(CARGO) clippy --workspace --all-targets -- -D warnings

fmt:
	$(CARGO) fmt --all

# The main job, end to end on this machine. Same profile as the tests: one build serves both.
demo: setup
	$(CARGO) run -p taco -- demo $(DEMO_ARGS)

# Benchmarks are measured in release builds; each reports its baseline from the same run.
bench: setup bench-setup
	$(CARGO) run --release -p taco -- bench proto --json
	$(CARGO) run --release -p taco -- bench bus --json
	$(CARGO) run --release -p taco -- bench sim --json
	$(CARGO) run --release -p taco -- bench teleop --json
	$(CARGO) run --release -p taco -- bench record --json
	$(CARGO) run --release -p taco -- bench derive --json
	$(CARGO) run --release -p taco -- bench robot --json
	$(CARGO) run --release -p taco -- bench train --json
	$(CARGO) run --release -p taco -- bench policy --json
	$(CARGO) run --release -p taco -- bench web --json
	$(CARGO) run --release -p taco -- bench xr --json

clean-venv:
	rm -rf .venv .venv-bench .cargo/config.toml
