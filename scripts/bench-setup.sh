#!/usr/bin/env bash
# `make bench-setup`: the Python side of `taco bench train` — the full torch 2.13.0 wheel
# (4.7 GB with its CUDA libraries; `import torch` needs them even on a CPU) in .venv-bench/,
# apart from the minimal libtorch of .venv/ that taco itself links. Benchmarks only; not needed
# by `make test` or `make demo`. Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=.venv-bench
pkgs=(torch==2.13.0 numpy)
stamp="$venv/.taco-bench-stamp"
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "${pkgs[*]}" ] && "$venv/bin/python" -c "import torch" 2>/dev/null; then
  exit 0
fi
echo "bench-setup: installing ${pkgs[*]} into $venv (about 4.7 GB)"
python3 -m venv "$venv"
"$venv/bin/pip" install --disable-pip-version-check --quiet "${pkgs[@]}"
"$venv/bin/python" -c "import torch; print('bench-setup: torch', torch.__version__)"
echo "${pkgs[*]}" > "$stamp"
