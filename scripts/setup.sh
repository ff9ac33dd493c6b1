#!/usr/bin/env bash
# One-command setup for a fresh machine (`make setup`): the minimal CPU libtorch of
# docs/libtorch.md and the Python packages of the interop tests,
# all inside .venv/ in the repo, then .cargo/config.toml so that plain cargo finds libtorch.
# Idempotent: when the stamp matches, it only checks that the files are still there.
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=scripts/debian-package.sh
. scripts/debian-package.sh
root=$PWD

python=${PYTHON:-python3}
venv=$root/.venv
# Everything pip installs, pinned. Changing this list changes the stamp and re-runs pip.
torch_pkgs=(torch==2.13.0 nvidia-cuda-runtime==13.0.96 nvidia-cuda-cupti==13.0.85)
py_pkgs=(cbor2==6.3.0 eclipse-zenoh==1.10.2 mcap==1.6.0 mcap-protobuf-support==0.6.0 numpy==2.4.6 protobuf==7.37.0)
stamp_text="torch: ${torch_pkgs[*]} | py: ${py_pkgs[*]}"
stamp=$venv/.taco-setup-stamp

have_cmd() { command -v "$1" >/dev/null 2>&1; }
for c in cargo "$python"; do
  have_cmd "$c" || { echo "setup: '$c' is not on PATH; install it first" >&2; exit 1; }
done

if [ ! -x "$venv/bin/python" ]; then
  echo "setup: creating $venv"
  "$python" -m venv "$venv"
fi

site=$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
libtorch=$site/torch

if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$stamp_text" ] && [ -f "$libtorch/lib/libtorch_cpu.so" ]; then
  echo "setup: .venv is up to date"
else
  echo "setup: installing the minimal CPU libtorch (torch wheel without its CUDA dependencies, ~530 MB download)"
  # --no-deps: the wheel's CUDA dependency set is 4.7 GB; libtorch_cpu.so needs only cudart and cupti.
  "$venv/bin/pip" install --disable-pip-version-check --no-deps "${torch_pkgs[@]}"
  echo "setup: installing the Python interop packages"
  "$venv/bin/pip" install --disable-pip-version-check "${py_pkgs[@]}"
  printf '%s' "$stamp_text" > "$stamp"
fi

# `import torch` fails in this minimal install by design: check the libraries instead.
for f in libtorch_cpu.so libc10.so; do
  [ -f "$libtorch/lib/$f" ] || { echo "setup: $libtorch/lib/$f is missing; delete .venv and re-run" >&2; exit 1; }
done
"$venv/bin/python" -c 'import cbor2, zenoh, mcap, mcap_protobuf, numpy' \
  || { echo "setup: the Python interop packages do not import; delete .venv and re-run" >&2; exit 1; }

# Browser tests (web/tests/browser.rs): Debian's chromium, driven by playwright-core from npm
# (never a browser download). Installed only when missing.
if ! have_cmd chromium; then
  echo "setup: installing Debian's chromium for the dashboard's browser tests"
  debian_package setup chromium || exit 1
fi
for c in node npm; do
  have_cmd "$c" || { echo "setup: '$c' is not on PATH; install Node.js (the browser tests need it)" >&2; exit 1; }
done
browser=$root/web/tests/browser
# Each pinned package (playwright-core; iwer, the emulated headset of the XR page's test;
# @foxglove/ws-protocol with ws and protobufjs, Foxglove's own client for the live bridge's
# test, decoding with the schemas the bridge advertises): npm ci
# when any installed version differs from package.json's pin.
stale=""
for pkg in playwright-core iwer @foxglove/ws-protocol ws protobufjs; do
  want=$(sed -n 's|.*"'"$pkg"'": *"\([^"]*\)".*|\1|p' "$browser/package.json")
  have=$(sed -n 's/.*"version": *"\([^"]*\)".*/\1/p' "$browser/node_modules/$pkg/package.json" 2>/dev/null | head -1 || true)
  [ "$want" = "$have" ] || stale="$stale $pkg@$want"
done
if [ -n "$stale" ]; then
  echo "setup: installing$stale (npm, no browser download)"
  (cd "$browser" && PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 npm ci --no-audit --no-fund --loglevel=error)
fi

# Cargo: LIBTORCH for torch-sys, and an rpath so that binaries and tests run without
# LD_LIBRARY_PATH. Written only when it changes, so cargo does not rebuild torch-sys.
mkdir -p .cargo
config=$(cat <<CFG
# Written by scripts/setup.sh for this checkout; not committed (absolute paths).
[env]
LIBTORCH = "$libtorch"
TACO_PYTHON = "$venv/bin/python"

[target.x86_64-unknown-linux-gnu]
rustflags = ["-C", "link-arg=-Wl,-rpath,$libtorch/lib"]
CFG
)
if [ ! -f .cargo/config.toml ] || [ "$(cat .cargo/config.toml)" != "$config" ]; then
  printf '%s\n' "$config" > .cargo/config.toml
  echo "setup: wrote .cargo/config.toml (LIBTORCH=$libtorch)"
fi
# The real-robot tests' peers, each in a venv of its own (their pins clash with .venv's):
# franka-sim (the libfranka protocol's simulator) and pyrealsense2 (the RealSense bridge);
# OGBench (the external benchmark's environments, bridges/ogbench/); rerun-sdk (the viewer
# whose MCAP import the episodes' transforms are checked against); openpi-client (the robot
# runtimes' client the WebSocket endpoint is checked against); lerobot (the dataset reader
# `taco export lerobot` is checked against) with Debian's ffmpeg.
scripts/setup-franka.sh
scripts/setup-realsense.sh
scripts/setup-ogbench.sh
scripts/setup-rerun.sh
scripts/setup-openpi.sh
scripts/setup-lerobot.sh
echo "setup: done"
