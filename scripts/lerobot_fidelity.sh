#!/usr/bin/env bash
# Fidelity of guides-pl's LeRobot reader against LeRobot's own writer and LeRobotDataset
# (docs/lerobot.md). LeRobot lives in a side venv, never in guides-pl's environment.
#   WORK=/tmp/lerobot_work VENV=/tmp/lerobot_venv bash scripts/lerobot_fidelity.sh
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${WORK:-/tmp/lerobot_work}
VENV=${VENV:-/tmp/lerobot_venv}
mkdir -p "$WORK"
if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c "import lerobot, h5py" 2>/dev/null; then
  python3 -m venv "$VENV"
  nice -n 15 "$VENV/bin/pip" install --quiet lerobot==0.4.4 h5py   # heavy: torch, datasets, av, ...
fi
# 1. three collected Lift demos with a 32x32 camera (guides-pl's environment)
[ -f "$WORK/lift3.hdf5" ] || GUIDES_PL_CACHE="$WORK/cache" guides-pl collect --task Lift --episodes 3 \
  --cameras agentview --image-size 32 --out "$WORK/lift3.hdf5"
# 2. LeRobot writes them (add_frame / save_episode / finalize) and reads every window back
"$VENV/bin/python" benchmarks/lerobot_reference.py --hdf5 "$WORK/lift3.hdf5" \
  --root "$WORK/lerobot_written" --out "$WORK/lerobot_items.pt" --frame-stack 10 --seq-length 1
# 3. guides-pl reads LeRobot's folder through its training path and compares
python benchmarks/lerobot_fidelity.py --root "$WORK/lerobot_written" --items "$WORK/lerobot_items.pt" \
  --hdf5 "$WORK/lift3.hdf5"
