#!/usr/bin/env bash
# Check a DexFruit export with LeRobot's own loader: a tiny store of expert strawberry demos,
# exported with `dexfruit data export-lerobot`, opened by `LeRobotDataset` in an environment
# of its own (LeRobot pins its own torch, so it cannot share .venv) and one DataLoader batch
# compared with the store (scripts/lerobot_check.py). Run by `make lerobot-check`.
#   LEROBOT_PYTHON  interpreter for the LeRobot environment (LeRobot 0.7 needs 3.12+)
#   LEROBOT_VENV    its folder (.venv-lerobot); VENV: DexFruit's (.venv), made by setup.sh
#   OUT             working folder for the store and the export (outputs/lerobot-check)
set -euo pipefail
cd "$(dirname "$0")/.."

lerobot_version=0.7.1 # the newest on PyPI, 2026-12-24; it needs Python >= 3.12
python=${LEROBOT_PYTHON:-python3.12}
lerobot_venv=${LEROBOT_VENV:-.venv-lerobot}
venv=${VENV:-.venv}
out=${OUT:-outputs/lerobot-check}
source scripts/find_python.sh
python=$(find_python "$python")

stamp="$lerobot_venv/.lerobot-$lerobot_version"
if [ ! -e "$stamp" ]; then
  [ -x "$lerobot_venv/bin/python" ] || "$python" -m venv "$lerobot_venv"
  "$lerobot_venv/bin/python" -m pip install -q --upgrade pip
  # the `dataset` extra brings LeRobotDataset's readers (datasets, pandas, pyarrow, PyAV,
  # torchcodec); LeRobot's torch is a CUDA build from PyPI, several GB
  "$lerobot_venv/bin/python" -m pip install -q "lerobot[dataset]==$lerobot_version"
  touch "$stamp"
fi

rm -rf "$out"
mkdir -p "$out"
"$venv/bin/dexfruit" collect --fruit strawberry --episodes 3 --seed 9000 --image-size 32 \
  --tactile-size 32 --out "$out/store.zarr" --no-progress
"$venv/bin/dexfruit" data export-lerobot "$out/store.zarr" "$out/lerobot" --no-progress
"$venv/bin/python" scripts/lerobot_check.py expect "$out/store.zarr" "$out/expected.npz"
HF_HUB_OFFLINE=1 "$lerobot_venv/bin/python" scripts/lerobot_check.py load "$out/lerobot" \
  "$out/expected.npz"
