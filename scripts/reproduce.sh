#!/usr/bin/env bash
# The main job from a fresh clone: install, then evaluate the shipped policies against the
# baselines with the paper's protocol and write runs/reproduce/report.md.
# Extra arguments go to `rostrack reproduce` (e.g. --retrain, --episodes 20).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh test
export SDL_VIDEODRIVER=dummy SDL_AUDIODRIVER=dummy
.venv/bin/rostrack reproduce "$@"
