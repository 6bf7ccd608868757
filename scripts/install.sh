#!/usr/bin/env bash
# Installs guides-pl and its stack into the current Python (a venv if one is active).
# Exact versions: scripts/constraints.txt, the known-good set the tests pass on (pyproject.toml
# only states ranges). torch and torchvision go first, as a pair: robomimic's networks import
# torchvision, and torch==2.14.1 + torchvision==0.29.1 is the pair that imports together (see README).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
PIP=($PY -m pip install --quiet --disable-pip-version-check -c scripts/constraints.txt)
"${PIP[@]}" torch torchvision
"${PIP[@]}" -e ".[dev]"
