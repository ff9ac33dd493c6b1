#!/usr/bin/env bash
# The RealSense bridge's Python environment (bridges/realsense/), kept apart from .venv: the
# pyrealsense2 wheel bundles librealsense (Debian ships no librealsense, and realsense-rust
# needs it). Called by scripts/setup.sh (`make setup`); runs alone as well.
# Idempotent: when the stamp matches, it only checks that the packages still import.
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=scripts/debian-package.sh
. scripts/debian-package.sh
root=$PWD

python=${PYTHON:-python3}
venv=$root/.venv-realsense
# Everything pip installs, pinned. Changing this list changes the stamp and re-runs pip.
# eclipse-zenoh, numpy and protobuf are the pins of scripts/setup.sh's .venv;
# foxglove-schemas-protobuf holds the foxglove.* messages taco's Rust side decodes.
rs_pkgs=(pyrealsense2==2.59.1.11053 eclipse-zenoh==1.10.2 numpy==2.4.6 protobuf==7.37.0 foxglove-schemas-protobuf==0.4.0)
stamp_text="realsense: ${rs_pkgs[*]}"
stamp=$venv/.taco-setup-stamp

command -v "$python" >/dev/null 2>&1 || { echo "setup-realsense: '$python' is not on PATH; install it first" >&2; exit 1; }

# The wheel's librealsense links libusb-1.0 (its USB backend), which the wheel does not bundle.
if ! /sbin/ldconfig -p 2>/dev/null | grep -q 'libusb-1\.0\.so\.0'; then
  echo "setup-realsense: installing Debian's libusb-1.0-0 (pyrealsense2 links it)"
  debian_package setup-realsense libusb-1.0-0 || exit 1
fi

if [ ! -x "$venv/bin/python" ]; then
  echo "setup-realsense: creating $venv"
  "$python" -m venv "$venv"
fi

if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$stamp_text" ]; then
  echo "setup-realsense: .venv-realsense is up to date"
else
  echo "setup-realsense: installing pyrealsense2 and the bridge's packages (~40 MB download)"
  "$venv/bin/pip" install --disable-pip-version-check "${rs_pkgs[@]}"
  printf '%s' "$stamp_text" > "$stamp"
fi

"$venv/bin/python" -W error::UserWarning -c '
import pyrealsense2, zenoh, numpy
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
' || { echo "setup-realsense: the RealSense bridge packages do not import; delete .venv-realsense and re-run" >&2; exit 1; }
echo "setup-realsense: done"
