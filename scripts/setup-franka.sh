#!/usr/bin/env bash
# franka-sim's Python environment (.venv-franka), kept apart from .venv: franka-sim pins
# numpy 1.26.4 and mujoco < 3.3, which clash with .venv's numpy. The Franka driver's tests
# (tests/tests/franka_sim.rs) start its server on loopback. Called by scripts/setup.sh
# (`make setup`); runs alone as well. Idempotent: when the stamp matches, it only checks
# that the server's entry points are there.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD

python=${PYTHON:-python3}
venv=$root/.venv-franka
# Everything pip installs, pinned (the resolution of franka-sim==1.1.7 on 2026-12-17).
pkgs=(franka-sim==1.1.7 mujoco==3.2.7 numpy==1.26.4 absl-py==2.5.1 etils==1.15.0
  fsspec==2026.9.0 gitdb==4.0.12 GitPython==3.2.1 glfw==2.11.1 PyOpenGL==4.0.0
  robot_descriptions==3.3.0 smmap==5.0.3 tqdm==4.70.2 trimesh==5.2.5
  typing_extensions==4.16.0 zipp==4.1.2)
stamp_text="franka: ${pkgs[*]}"
stamp=$venv/.taco-setup-stamp

command -v "$python" >/dev/null 2>&1 || { echo "setup-franka: '$python' is not on PATH; install it first" >&2; exit 1; }
if [ ! -x "$venv/bin/python" ]; then
  echo "setup-franka: creating $venv"
  "$python" -m venv "$venv"
fi
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$stamp_text" ]; then
  echo "setup-franka: .venv-franka is up to date"
else
  echo "setup-franka: installing franka-sim (MuJoCo; ~30 MB download)"
  "$venv/bin/pip" install --disable-pip-version-check "${pkgs[@]}"
  printf '%s' "$stamp_text" > "$stamp"
fi
for c in run-franka-sim-server franka-sim-check; do
  [ -x "$venv/bin/$c" ] || { echo "setup-franka: $venv/bin/$c is missing; delete .venv-franka and re-run" >&2; exit 1; }
done
echo "setup-franka: done"
