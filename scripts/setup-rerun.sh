#!/usr/bin/env bash
# The Rerun viewer's SDK (rerun-sdk: the `rerun` CLI and its Python reader), for the test that
# converts a recorded episode with `rerun mcap convert` and checks what Rerun makes of it
# (tests/tests/viewer_transforms.rs). Kept apart from .venv: the wheel is ~190 MB and brings
# pyarrow, which nothing else needs. Called by scripts/setup.sh (`make setup`); runs alone as
# well. Idempotent: when the stamp matches, it only checks that the packages still work.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD

# shellcheck source=scripts/pinned-venv.sh
. scripts/pinned-venv.sh
# Everything pip installs, pinned (the resolution of rerun-sdk==0.47.0 on 2026-12-21).
# Changing this list changes the stamp and re-runs pip.
rr_pkgs=(rerun-sdk==0.47.0 attrs==26.1.0 numpy==2.4.6 pillow==13.0.0 psutil==7.2.2 pyarrow==26.0.1 typing_extensions==4.16.0)
pinned_venv rerun "rerun-sdk (~230 MB download)" "${rr_pkgs[@]}"
venv=$root/.venv-rerun

# Never phone home: tests reach nothing beyond 127.0.0.1.
RERUN_ANALYTICS=false "$venv/bin/rerun" --version >/dev/null \
  && RERUN_ANALYTICS=false "$venv/bin/python" -c 'import rerun, rerun.chunk' \
  || { echo "setup-rerun: rerun-sdk does not work; delete .venv-rerun and re-run" >&2; exit 1; }
echo "setup-rerun: done"
