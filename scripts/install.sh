#!/usr/bin/env bash
# Install everything dvf-geo needs on Debian 12, idempotently:
#   Debian packages (Open3D's runtime libraries, a compiler for pycut-pursuit),
#   a virtual environment in .venv with the pinned Python dependencies
#   (requirements.lock), pycut-pursuit built from source against numpy 2, and
#   dvf-geo itself (editable). A second run only checks and returns.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
VENV="$ROOT/.venv"
APT_PACKAGES=(libusb-1.0-0 libgl1 libegl1 libgomp1 build-essential python3-venv python3-dev)
PYCUT="pycut-pursuit==0.1.3"

log() { echo "[install] $*" >&2; }

# 1. Debian packages (only the missing ones; needs root or sudo).
bash "$ROOT/scripts/apt-install.sh" "${APT_PACKAGES[@]}"

# 2. The virtual environment (Python 3.11).
PY=${PYTHON:-}
if [ -z "$PY" ]; then
  for c in python3.11 python3; do command -v "$c" >/dev/null && { PY=$(command -v "$c"); break; }; done
fi
if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c "import sys" 2>/dev/null; then
  log "creating $VENV with $PY"
  rm -rf "$VENV"
  "$PY" -m venv "$VENV"
  "$VENV/bin/python" -m pip install -q --upgrade pip setuptools wheel
fi

# 3. Python dependencies, pinned; redone only when the lock or pyproject changes.
STAMP="$VENV/.dvf-geo-installed"
WANT=$(cat requirements.lock pyproject.toml scripts/install.sh | sha256sum | cut -d' ' -f1)
if [ ! -f "$STAMP" ] || [ "$(cat "$STAMP")" != "$WANT" ]; then
  log "installing pinned dependencies (a few minutes the first time)"
  if ! "$VENV/bin/python" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
    # this project's machines carry PyTorch's CPU wheel for Python 3.11 only; PyPI's torch
    # for other versions is the CUDA build (it runs on the CPU, with about 3.5 GB of CUDA
    # libraries): PIP_EXTRA_INDEX_URL=https://download.pytorch.org/whl/cpu avoids them
    log "$("$VENV/bin/python" -V): PyTorch's CUDA build may be installed (about 3.5 GB more);" \
        "see the README for the CPU build"
  fi
  # torch==2.13.0 is the CPU build (a bare 'torch' would pull a multi-GB CUDA build).
  "$VENV/bin/pip" install -q -r requirements.lock
  if ! "$VENV/bin/python" -c "from pycut_pursuit.cp_d0_dist import cp_d0_dist" 2>/dev/null; then
    log "building $PYCUT against numpy 2 (about 2 minutes)"
    "$VENV/bin/pip" install -q --no-build-isolation --no-binary pycut-pursuit "$PYCUT"
  fi
  "$VENV/bin/pip" install -q --no-deps --no-build-isolation -e .
  echo "$WANT" > "$STAMP"
fi
"$VENV/bin/python" -c "import dvf_geo, open3d, laspy, pgeof, faiss, torch; from pycut_pursuit.cp_d0_dist import cp_d0_dist" \
  || { log "the environment in $VENV is broken: remove it and run again"; exit 1; }
log "ready: $VENV (dvfgeo at $VENV/bin/dvfgeo)"
