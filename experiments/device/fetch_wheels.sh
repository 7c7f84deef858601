#!/usr/bin/env bash
# experiments/device/fetch_wheels.sh [NAME==VERSION ...]: download, on the CPU machine, the
# wheels the GPU machine lacks (experiments/device/wheels.txt, plus any named here) for its
# Python 3.12 on x86-64 into .whl/ (WHEEL_DIR), which git ignores. About 31 MB; a GPU call
# carries the folder (64 MiB at most) and setup.sh installs it there.
set -euo pipefail
cd "$(dirname "$0")/../.."
dir=${WHEEL_DIR:-.whl}
mkdir -p "$dir"
plat=(--platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64
      --platform manylinux2014_x86_64 --platform manylinux_2_5_x86_64 --platform manylinux1_x86_64)
python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
  "${plat[@]}" -d "$dir" -r experiments/device/wheels.txt "$@"
du -sh "$dir"
