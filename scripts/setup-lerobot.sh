#!/usr/bin/env bash
# LeRobot's released dataset reader (PyPI lerobot: LeRobotDataset), for the test that opens
# `taco export lerobot`'s output with it (interop/tests/lerobot.rs), and Debian's ffmpeg, which
# the export encodes camera streams with and torchcodec (LeRobot's video decoder) links.
#
# lerobot 0.4.4, not 0.6: 0.5 and later require Python >= 3.12, and Debian 12 (this machine,
# CI) has 3.11 and the registries we may reach have no other interpreter. 0.4.4 reads and
# writes the same dataset format (CODEBASE_VERSION "v3.0", as 0.6.0 does).
#
# Only what `lerobot.datasets.lerobot_dataset` imports, pinned (a subset of pip's resolution
# of lerobot==0.4.4 torchcodec==0.10.0 on 2026-12-21; the teleoperation, training and hub
# extras are left out), and the CUDA libraries torch's own libraries are linked against
# (`import torch` loads them even on a CPU; cusolver, nvrtc and triton are loaded only on use).
# ~3.5 GB download, ~6 GB on disk. Called by scripts/setup.sh (`make setup`); runs alone as
# well. Idempotent: when the stamp matches, it only checks that the reader imports.
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=scripts/debian-package.sh
. scripts/debian-package.sh
root=$PWD

if ! command -v ffmpeg >/dev/null 2>&1; then
  echo "setup-lerobot: installing Debian's ffmpeg"
  debian_package setup-lerobot ffmpeg || exit 1
fi

# shellcheck source=scripts/pinned-venv.sh
. scripts/pinned-venv.sh
lr_pkgs=(
  lerobot==0.4.4 torch==2.10.0 torchvision==0.25.0 torchcodec==0.10.0
  nvidia-cublas-cu12==12.8.4.1 nvidia-cuda-cupti-cu12==12.8.90 nvidia-cuda-runtime-cu12==12.8.90
  nvidia-cudnn-cu12==9.10.2.21 nvidia-cufft-cu12==11.3.3.83 nvidia-cufile-cu12==1.13.1.3
  nvidia-curand-cu12==10.3.9.90 nvidia-cusparse-cu12==12.5.8.93 nvidia-cusparselt-cu12==0.7.1
  nvidia-nccl-cu12==2.27.5 nvidia-nvjitlink-cu12==12.8.93 nvidia-nvshmem-cu12==3.4.5
  typing_extensions==4.16.0 sympy==1.14.0 mpmath==1.3.0 networkx==3.6.1 Jinja2==3.1.6
  MarkupSafe==3.0.4 filelock==4.7.0 fsspec==2026.2.0
  datasets==4.8.5 pyarrow==26.0.1 pandas==3.1.2 numpy==2.2.6 dill==0.4.1 multiprocess==0.70.19
  xxhash==4.1.0 requests==2.34.2 certifi==2026.10.19.post1 charset-normalizer==3.5.3 idna==3.22
  urllib3==2.8.1 tqdm==4.70.2 PyYAML==6.0.5 huggingface-hub==0.35.3 hf-xet==1.8.2 httpx==0.29.0
  httpcore==1.0.9 h11==0.16.0 anyio==4.16.0 python-dateutil==4.0.0 six==1.17.0 tzdata==2026.6
  packaging==25.0 pillow==13.0.0 av==15.1.0 accelerate==1.16.0 psutil==7.2.2 safetensors==0.8.0
  draccus==0.10.0 mergedeep==1.3.4 pyyaml-include==1.4.1 toml==0.10.2 typing-inspect==0.9.0
  mypy_extensions==1.2.0 termcolor==3.4.0 jsonlines==4.0.0 attrs==26.1.0 einops==0.8.2
  importlib_metadata==10.2.0 zipp==4.1.2 platformdirs==4.16.0
)
pinned_venv lerobot "lerobot's dataset reader with torch (~3.5 GB download)" "${lr_pkgs[@]}"
venv=$root/.venv-lerobot

"$venv/bin/python" -c 'from lerobot.datasets.lerobot_dataset import LeRobotDataset' \
  || { echo "setup-lerobot: lerobot does not import; delete .venv-lerobot and re-run" >&2; exit 1; }
echo "setup-lerobot: done"
