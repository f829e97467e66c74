#!/usr/bin/env bash
# Create .venv and install rostrack with the given extras (default: test). Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."
extras="${1:-test}"
[ -x .venv/bin/python ] || python3 -m venv .venv
. .venv/bin/activate
python -m pip install --quiet --upgrade pip
# torch first and pinned: the CPU build lies on this machine's disk; an open range pulls CUDA.
python -m pip install --quiet torch==2.13.0
python -m pip install --quiet -e ".[${extras}]"
