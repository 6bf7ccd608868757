"""Writes tests/golden/diagnostics_rollouts.json: the actions, instructions, per-step agreement
records and episode statistics of short guided rollouts of the shipped Lift GUIDES policy in a
real Lift env with the experiment diagnostics on (oracle-agreement recording, corruption,
rewriting, a Reflector), computed by the code before those diagnostics moved out of
`guides_pl.guidance.rollout_policy` into `guides_pl.experiments.diagnostics` (they were
`from_spec` keyword arguments of the "guided" entry). The test
`test_diagnostics_rollouts.py::test_diagnostics_arms_act_as_before` checks the experiment entries
give the same actions and records bit for bit.

Run from the repo root: `python tests/golden/make_diagnostics_rollouts.py` (it collects and
labels one Lift demo for the label vocabulary, as the test does). That needs the code before the
move; on today's code, `python tests/golden/make_diagnostics_rollouts.py --recase NAME` rewrites
one case through the experiment entries, for a change of behaviour that is meant:

- `random_shadow`, re-written after 35e5747: `RandomSource` now draws an episode's
  labels from the episode seed (`start_episode`), not from the worker's count of resets, so its
  labels (and so the actions) changed; the other cases still hold the code before the move."""

from __future__ import annotations

import json
import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
FILES = ROOT / "model_zoo" / "files"
GOLDEN = Path(__file__).resolve().parent / "diagnostics_rollouts.json"
STEPS, SEED = 14, 3
INSTRUCTOR = {"checkpoint": str(FILES / "lift-instructor-tiny.tar.gz"), "camera": "agentview"}
REWRITE = [["the cube", "the block"], [r", moving [a-z]+( and [a-z]+)*\.$", ", and."]]
ORACLE = {"every_step": False, "check_restore": False, "recover": True}


def cases(dataset: str, store: str) -> dict[str, tuple[str, dict[str, Any]]]:
    """name -> (the entry before the move: "guided" | "reflective", its options)."""
    return {
        "random_shadow": ("guided", {"source": "random", "dataset": [dataset], "gate": "phi", "tau_sim": 0.95,
                                     "record_oracle_agreement": True, "agreement_every": 2, "oracle": ORACLE}),
        "expert_oracle_corrupt": ("guided", {"source": "expert_oracle", "dataset": [dataset], "gate": "phi",
                                             "oracle": {"every_step": True, "recover": True}, "corrupt_p": 0.5,
                                             "record_oracle_agreement": True}),
        "expert_oracle_rewrite": ("guided", {"source": "expert_oracle", "gate": "phi", "rewrite": REWRITE,
                                             "agreement_every": 3}),
        "hindsight_alone": ("guided", {"source": "expert_oracle", "gate": "phi", "oracle": {"hindsight": True}}),
        "instructor_shadow": ("guided", {"source": "instructor", "instructor": INSTRUCTOR, "gate": "phi",
                                         "tau_sim": 0.999, "image_size": 32, "dataset": [dataset],
                                         "record_oracle_agreement": True, "agreement_every": 4, "oracle": ORACLE}),
        "reflective_shadow": ("reflective", {"source": "instructor", "instructor": INSTRUCTOR, "gate": "phi",
                                             "tau_sim": 0.999, "image_size": 32, "dataset": [dataset],
                                             "record_oracle_agreement": True, "agreement_every": 4, "oracle": ORACLE,
                                             "reflector": {"store": store, "tau": 1.0, "k": 2, "llm": "template",
                                                           "embedder": "hashing"}}),
    }


def labeled_demo(folder: Path) -> Path:
    """One labeled Lift demo (scripted expert, seed 0): the random and corrupted sources' vocabulary."""
    from guides_pl.envs.collect import collect
    from guides_pl.instructor.label_cli import main as label_main

    path = collect(task="Lift", n_episodes=1, out_path=folder / "lift.hdf5", seed=0, workers=1, progress=False)
    assert label_main(["--data", str(path)]) == 0
    return path


def rollout(entry: str, options: dict[str, Any]) -> dict[str, Any]:
    """One episode of STEPS steps as the rollout worker runs it (bind_env, reset, start_episode)."""
    import torch

    from guides_pl.envs.factory import make_env
    from guides_pl.evaluation.specs import PolicySpec, build_policy
    from guides_pl.evaluation.worker import seed_everything

    torch.set_num_threads(1)
    ckpt = str(FILES / "lift-bct-guides.ckpt")
    policy = build_policy(PolicySpec(entry, ckpt, options))
    guided = getattr(policy, "guided", policy)
    env = make_env(guided.model.metadata["env_args"], camera=list(policy.cameras), image_size=policy.image_size)
    try:
        seed_everything(SEED)
        policy.bind_env(env)
        obs = env.reset(seed=SEED)
        policy.reset()
        hook = getattr(policy, "start_episode", None)
        if hook is not None:
            hook(0, SEED)
        actions, instructions = [], []
        for _ in range(STEPS):
            a = np.asarray(policy(obs), dtype=np.float64)
            actions.append(a.tolist())
            instructions.append(guided.instruction)
            obs, *_ = env.step(a)
        stats = {k: float(v) for k, v in policy.episode_stats().items() if not k.endswith("time_s")}
        steps_fn = getattr(policy, "episode_steps", None)
        steps = steps_fn() if steps_fn is not None else None
    finally:
        env.close()
    return {"actions": actions, "instructions": instructions, "stats": stats, "steps": steps}


def run_all(entry_of: Callable[[str], str], only: set[str] | None = None) -> dict[str, Any]:
    """Every case (or those named in `only`), with `entry_of(old entry)` naming the builder."""
    from guides_pl.evaluation.worker import configure_process

    configure_process(os.environ.get("MUJOCO_GL", "egl"))  # torch (and triton) before any EGL context
    with tempfile.TemporaryDirectory() as tmp:
        data = labeled_demo(Path(tmp))
        return {name: rollout(entry_of(entry), opts)
                for name, (entry, opts) in cases(str(data), str(Path(tmp) / "memory.sqlite")).items()
                if only is None or name in only}


def main(argv: list[str]) -> None:
    sys.path.insert(0, str(ROOT))  # either way the cases import guides_pl from this checkout
    from guides_pl.atomic import atomic_write_bytes

    if argv[:1] == ["--recase"] and len(argv) == 2:
        from guides_pl.experiments.diagnostics.entries import experiment_entry

        golden = json.loads(GOLDEN.read_text())
        if argv[1] not in golden:
            raise SystemExit(f"{GOLDEN}: no case {argv[1]!r} (it has {', '.join(golden)})")
        golden.update(run_all(experiment_entry, only={argv[1]}))
        out = golden
    elif not argv:
        out = run_all(lambda entry: entry)
    else:
        raise SystemExit("usage: make_diagnostics_rollouts.py [--recase NAME]")
    atomic_write_bytes(GOLDEN, (json.dumps(out, indent=1) + "\n").encode())  # never a half-written golden file
    print(f"wrote {GOLDEN}: {', '.join(out)}", file=sys.stderr)


if __name__ == "__main__":
    main(sys.argv[1:])
