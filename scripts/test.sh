#!/usr/bin/env bash
# The test command of the README: the default suite, every test but the `slow` end-to-end ones
# (collect, train, rollouts). `bash scripts/test.sh --slow` runs those alone, `--all` both;
# any other arguments go to pytest as they are (`bash scripts/test.sh tests/test_zoo.py -x`).
set -uo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-egl} WANDB_MODE=${WANDB_MODE:-offline} HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1
case "${1:-}" in
  "") exec python3 -m pytest -q -m "not slow" ;;
  --slow) shift; exec python3 -m pytest -q -m slow "$@" ;;
  --all) shift; exec python3 -m pytest -q "$@" ;;
  *) exec python3 -m pytest -q "$@" ;;
esac
