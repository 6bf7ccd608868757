"""How much a GUIDES checkpoint's action moves when its instruction is swapped (a diagnostic).

On validation windows (all, and those whose label changes within the window) and, with
`--rollouts N`, on the states of N rollouts steered by the expert oracle, prints mean |Δaction|
(translation, rotation, gripper sign flips) when g is swapped from the true instruction to a
shuffled one and to g = 0, next to |a|, plus the validation loss (NLL for the BC-Transformer)
for each. `benchmarks/guidance_use.py` reports the loss alone, with a fixed-label variant too.
The numbers come from `guides_pl.experiments.diagnostics.leverage.guidance_leverage` (the experiment report
calls the same function per GUIDES arm).

    python benchmarks/guidance_leverage.py --ckpt runs/experiments/lift_guides_vs_control/guides/seed_0/final.ckpt \
        --data data/lift.hdf5 [--rollouts 5 --horizon 200] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ckpt", required=True, help="GuidanceFinetune checkpoint (guidance: aem)")
    p.add_argument("--data", required=True, nargs="+", help="labeled HDF5 the arm was trained on")
    p.add_argument("--rollouts", type=int, default=0, help="episodes for the rollout-state numbers (0: none)")
    p.add_argument("--horizon", type=int, default=200)
    p.add_argument("--rollout-seed", type=int, default=1000)
    p.add_argument("--max-windows", type=int, default=2000, help="validation windows (a seeded sample)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="also write the result here")
    args = p.parse_args(argv)

    from guides_pl.experiments.diagnostics.leverage import format_leverage, guidance_leverage

    t0 = time.perf_counter()
    try:
        result = guidance_leverage(args.ckpt, args.data, rollouts=args.rollouts, horizon=args.horizon,
                                   max_windows=args.max_windows, seed=args.seed, rollout_seed=args.rollout_seed)
    except ValueError as err:
        print(f"guidance_leverage: {err}", file=sys.stderr)
        return 2
    print(format_leverage(result))
    print(f"\n({time.perf_counter() - t0:.1f} s)")
    if args.json:
        from guides_pl.atomic import atomic_output

        with atomic_output(args.json, suffix=".json") as tmp:
            with open(tmp, "w") as f:
                json.dump(result, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
