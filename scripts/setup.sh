#!/usr/bin/env bash
# Set up DexFruit on a fresh Debian/Ubuntu machine: the system libraries MuJoCo's
# offscreen renderer needs (EGL + Mesa, OSMesa as a fallback) and Chromium (the test suite
# opens `dexfruit report` pages in it, headless), then a virtual environment at .venv with
# the package and its pinned dependencies. PYTHON picks the interpreter (3.11 or 3.12) and
# VENV the environment's folder, so a second Python gets its own environment beside .venv:
#   PYTHON=python3.12 VENV=.venv-py312 bash scripts/setup.sh
set -euo pipefail
cd "$(dirname "$0")/.."

packages=(libegl1 libgl1-mesa-dri libgles2 libosmesa6 chromium)
missing=()
for p in "${packages[@]}"; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "installing system packages: ${missing[*]}"
  sudo_cmd=""
  [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
  $sudo_cmd apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq "${missing[@]}"
fi

python=${PYTHON:-python3.11}
venv=${VENV:-.venv}
source scripts/find_python.sh
python=$(find_python "$python")
if [ ! -x "$venv/bin/python" ]; then
  "$python" -m venv "$venv"
fi
"$venv/bin/python" -m pip install -q --upgrade pip
# torch 2.14.1 + torchvision 0.29.1 come from pip (not uv/poetry); see docs/install.md.
"$venv/bin/python" -m pip install -q -e ".[dev]"
# ultralytics pulls in opencv-python beside the headless build; both write cv2/, so keep
# only the headless one (no GUI libraries needed on a server).
if "$venv/bin/python" -m pip show -q opencv-python >/dev/null 2>&1; then
  "$venv/bin/python" -m pip uninstall -q -y opencv-python opencv-python-headless
  "$venv/bin/python" -m pip install -q --no-deps opencv-python-headless==5.1.0.95
fi
echo "DexFruit installed in $venv (try: $venv/bin/dexfruit --help)"
