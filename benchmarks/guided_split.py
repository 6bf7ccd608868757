"""Per-step split of a guided rollout vs a base rollout, same steps, one process (for rollouts.py).

Guided: `guidance.rollout_policy.from_spec` on the zoo GUIDES checkpoint (`lift-bct-guides`) with
the zoo Instructor (`lift-instructor-tiny`, camera agentview) and the default φ gate; its env
renders the cameras the guided policy declares (`policy.cameras`), as evaluation workers do.
Base: `evaluation.rollout_policy.from_checkpoint` on the zoo base (`lift-bct-base`), low-dim env.

Both step the same actions (the guided policy's) from the same seed, interleaved step by step, so
load hits both alike. Components, ms per step:

* env physics: `step` of an env without cameras; camera render: `step` of the camera env minus it;
* gate (`gate.features` + `gate.step`), Instructor (the source's calls), AEM (`guidance_for`),
  policy (the guided policy's call minus those three);
* base policy: the base rollout policy's call.

Lazy rendering (render the Instructor's camera only on the steps the gate queries) would save
render × (1 − query rate) per step; printed as a projection, not measured.
"""

from __future__ import annotations

import statistics
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

from result_line import report

ZOO = Path(__file__).resolve().parents[1] / "model_zoo" / "files"


def _timed(obj: Any, name: str, bucket: list[float]) -> None:
    """Wrap `obj.name` so that each call's seconds are appended to `bucket`."""
    fn = getattr(obj, name)

    def wrapper(*a: Any, **kw: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return fn(*a, **kw)
        finally:
            bucket.append(time.perf_counter() - t0)

    setattr(obj, name, wrapper)


def main(steps: int = 120, seed: int = 0) -> int:
    import numpy as np
    import torch

    from guides_pl.envs import make_env
    from guides_pl.evaluation.rollout_policy import from_checkpoint
    from guides_pl.evaluation.specs import env_args_from_checkpoint
    from guides_pl.guidance.rollout_policy import from_spec

    torch.set_num_threads(1)
    base_ckpt, guides_ckpt = ZOO / "lift-bct-base.ckpt", ZOO / "lift-bct-guides.ckpt"
    guided = from_spec(str(guides_ckpt), source="instructor",
                       instructor={"checkpoint": str(ZOO / "lift-instructor-tiny.tar.gz"), "camera": "agentview"})
    base = from_checkpoint(str(base_ckpt))
    t: dict[str, list[float]] = defaultdict(list)
    _timed(guided.gate, "features", t["gate"])
    _timed(guided.gate, "step", t["gate"])
    _timed(guided.module, "guidance_for", t["aem"])
    env_args = env_args_from_checkpoint(str(guides_ckpt))
    env_cam = make_env(env_args, camera=list(guided.cameras), image_size=guided.image_size, seed=seed)
    env_phys = make_env(env_args, camera=[], seed=seed)
    guided.reset()
    base.reset()
    obs_cam, obs_phys = env_cam.reset(seed=seed), env_phys.reset(seed=seed)
    rows: dict[str, list[float]] = defaultdict(list)
    for _ in range(steps):
        n_gate, n_aem, src0 = len(t["gate"]), len(t["aem"]), guided._time_source
        t0 = time.perf_counter()
        action = guided(obs_cam)
        rows["guided policy call"].append(time.perf_counter() - t0)
        rows["gate"].append(sum(t["gate"][n_gate:]))
        rows["aem"].append(sum(t["aem"][n_aem:]))
        rows["instructor"].append(guided._time_source - src0)
        t0 = time.perf_counter()
        base(obs_phys)
        rows["base policy"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        obs_cam, _, _, _ = env_cam.step(action)
        rows["env with camera"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        obs_phys, _, _, _ = env_phys.step(action)
        rows["env physics"].append(time.perf_counter() - t0)
    ms = {k: 1e3 * float(np.mean(v)) for k, v in rows.items()}
    ms["render"] = ms["env with camera"] - ms["env physics"]
    ms["policy"] = ms["guided policy call"] - ms["gate"] - ms["aem"] - ms["instructor"]
    q = guided.episode_stats().get("query_rate", float("nan"))
    guided_step = ms["env with camera"] + ms["guided policy call"]
    base_step = ms["env physics"] + ms["base policy"]
    lazy_step = guided_step - ms["render"] * (1 - q)
    print(f"\nguided vs base rollout step, Lift, {steps} steps, seed {seed}, 1 torch thread; gate query rate {q:.3f}; "
          f"cameras {guided.cameras} at {guided.image_size}px; median base policy "
          f"{1e3 * statistics.median(rows['base policy']):.2f} ms")
    print("| component | guided ms/step | base ms/step |\n|---|---|---|")
    for name, g, b in [("env physics", ms["env physics"], ms["env physics"]), ("camera render", ms["render"], 0.0),
                       ("policy", ms["policy"], ms["base policy"]), ("gate", ms["gate"], 0.0),
                       ("Instructor", ms["instructor"], 0.0), ("AEM", ms["aem"], 0.0),
                       ("**step**", guided_step, base_step)]:
        print(f"| {name} | {g:.2f} | {b:.2f} |")
    print(f"ratio guided/base step: {guided_step / base_step:.2f}x (goal <= 1.3x); with lazy rendering "
          f"(projected): {lazy_step / base_step:.2f}x")
    report("guided vs base rollout step", f"{guided_step:.1f} ms", f"base {base_step:.1f} ms",
           guided_step / base_step, "<= 1.3x")
    return 0
