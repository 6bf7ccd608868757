#!/usr/bin/env bash
# Installs guides-pl and its stack into the current Python (a venv if one is active).
# torch and torchvision go first, as a pinned pair: robomimic's networks import torchvision, and
# torch==2.14.1 + torchvision==0.29.1 is the pair that imports together (see README).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
$PY -m pip install --quiet --disable-pip-version-check "torch==2.14.1" "torchvision==0.29.1"
$PY -m pip install --quiet --disable-pip-version-check -e ".[dev]"
