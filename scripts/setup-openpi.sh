#!/usr/bin/env bash
# openpi's released client (PyPI openpi-client: WebsocketClientPolicy, msgpack-numpy), for the
# test that drives a served policy through `taco serve --websocket` with it
# (policy-server/tests/openpi.rs). Kept apart from .venv: openpi-client pins numpy < 2.
# Called by scripts/setup.sh (`make setup`); runs alone as well. Idempotent: when the stamp
# matches, it only checks that the client imports.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD

# shellcheck source=scripts/pinned-venv.sh
. scripts/pinned-venv.sh
# Everything pip installs, pinned (the resolution of openpi-client==0.1.2 on 2026-12-21), plus
# typing_extensions, which its websocket client imports but its metadata does not declare.
# Changing this list changes the stamp and re-runs pip.
op_pkgs=(openpi-client==0.1.2 absl-py==2.5.1 attrs==26.1.0 dm-tree==0.1.10 msgpack==1.2.4 numpy==1.26.4 pillow==13.0.0 websockets==17.4 wrapt==2.5.2 typing_extensions==4.16.0)
pinned_venv openpi "openpi-client (~20 MB download)" "${op_pkgs[@]}"
venv=$root/.venv-openpi

"$venv/bin/python" -c 'from openpi_client.websocket_client_policy import WebsocketClientPolicy; from openpi_client import msgpack_numpy' \
  || { echo "setup-openpi: openpi-client does not import; delete .venv-openpi and re-run" >&2; exit 1; }
echo "setup-openpi: done"
