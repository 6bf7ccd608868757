"""Per-step split of a guided rollout vs a base rollout, same steps, one process (for rollouts.py).

Guided: `guidance.rollout_policy.from_spec` on the zoo GUIDES checkpoint (`lift-bct-guides`) with
the zoo Instructor (`lift-instructor-tiny`, camera agentview) and the default φ gate, as evaluation
workers run it: its env renders only `policy.cameras` at every step (none here: the policy is
low-dim and the φ gate needs no image), and the Instructor's camera (`policy.lazy_cameras`) is
rendered through `bind_env(env)` on the steps the gate queries.
Base: `evaluation.rollout_policy.from_checkpoint` on the zoo base (`lift-bct-base`), low-dim env.

Both step the same actions (the guided policy's) from the same seed, interleaved step by step, so
load hits both alike; which arm goes first alternates from step to step (the second of two
identical `env.step`s runs on warm caches). robosuite's controller loads its numba-compiled
functions at the first `env.step` of a process (~0.1 s, once per worker, not per episode); the
reference env below takes that step before the measured loop, so neither arm is charged it.
Components, ms per step (means over the steps):

* env physics: the guided env's `step`; lazy render: the policy's own renders (`lazy_render_time_s`);
* gate (`gate.features` + `gate.step`), Instructor (the source's calls), AEM (text encoder + ψ_η,
  `_guidance`), policy (the guided policy's call minus those four);
* base: its env's `step` and its rollout policy's call.

For reference, a third env with the Instructor's camera on steps the same actions: its `step`
minus the guided env's is what eager rendering (the worker before lazy cameras) cost per step.
Also printed: the cost of one query (render + Instructor + AEM, mean over the query steps) and the
median guided and base step over the steps without a query.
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
    _timed(guided, "_guidance", t["aem"])
    env_args = env_args_from_checkpoint(str(guides_ckpt))
    env_guided = make_env(env_args, camera=list(guided.cameras), image_size=guided.image_size, seed=seed)
    env_base = make_env(env_args, camera=[], seed=seed)
    env_eager = make_env(env_args, camera=[*guided.cameras, *guided.lazy_cameras], image_size=guided.image_size,
                         seed=seed)
    guided.bind_env(env_guided)
    env_eager.reset(seed=seed)
    env_eager.step(np.zeros(env_eager.action_dim))  # the process's first env.step (see the docstring)
    guided.reset()
    base.reset()
    obs_g, obs_b = env_guided.reset(seed=seed), env_base.reset(seed=seed)
    env_eager.reset(seed=seed)
    torch.manual_seed(seed)  # the policies sample their GMM: the same trajectory (and queries) every run
    rows: dict[str, list[float]] = defaultdict(list)
    for i in range(steps):
        n_gate, n_aem, src0, ren0 = len(t["gate"]), len(t["aem"]), guided._time_source, guided._time_render
        n_q = guided.gate.n_queries
        out: dict[str, Any] = {}
        for arm in (("guided", "base") if i % 2 == 0 else ("base", "guided")):
            t0 = time.perf_counter()
            out[arm] = guided(obs_g) if arm == "guided" else base(obs_b)
            rows[f"{arm} policy"].append(time.perf_counter() - t0)
        action = out["guided"]
        rows["gate"].append(sum(t["gate"][n_gate:]))
        rows["aem"].append(sum(t["aem"][n_aem:]))
        rows["instructor"].append(guided._time_source - src0)
        rows["lazy render"].append(guided._time_render - ren0)
        rows["query"].append(float(guided.gate.n_queries > n_q))
        for arm in (("guided", "base") if i % 2 == 0 else ("base", "guided")):
            t0 = time.perf_counter()
            if arm == "guided":
                obs_g, _, _, _ = env_guided.step(action)
            else:
                obs_b, _, _, _ = env_base.step(action)
            rows[f"{arm} env"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        env_eager.step(action)
        rows["env with camera"].append(time.perf_counter() - t0)
    for env in (env_guided, env_base, env_eager):
        env.close()
    rows["guided policy call"], rows["env physics"] = rows.pop("guided policy"), rows.pop("guided env")
    query = np.asarray(rows.pop("query"), dtype=bool)
    per_query = {k: 1e3 * float(np.sum(rows[k])) / max(1, int(query.sum())) for k in ("lazy render", "instructor", "aem")}
    step_g = 1e3 * (np.asarray(rows["env physics"]) + np.asarray(rows["guided policy call"]))
    step_b = 1e3 * (np.asarray(rows["base env"]) + np.asarray(rows["base policy"]))
    ms = {k: 1e3 * float(np.mean(v)) for k, v in rows.items()}
    ms["policy"] = ms["guided policy call"] - ms["gate"] - ms["aem"] - ms["instructor"] - ms["lazy render"]
    eager_render = ms["env with camera"] - ms["env physics"]
    stats = guided.episode_stats()
    q = stats.get("query_rate", float("nan"))
    guided_step = ms["env physics"] + ms["guided policy call"]
    base_step = ms["base env"] + ms["base policy"]
    eager_step = guided_step - ms["lazy render"] + eager_render
    print(f"\nguided vs base rollout step, Lift, {steps} steps, seed {seed}, 1 torch thread; gate query rate {q:.3f} "
          f"({int(stats.get('instructor_queries', 0))} queries); every-step cameras {guided.cameras}, lazy "
          f"{guided.lazy_cameras} at {guided.image_size}px; median base policy "
          f"{1e3 * statistics.median(rows['base policy']):.2f} ms")
    print("| component | guided ms/step | base ms/step |\n|---|---|---|")
    for name, g, b in [("env physics", ms["env physics"], ms["base env"]),
                       ("camera render (lazy, query steps only)", ms["lazy render"], 0.0),
                       ("policy", ms["policy"], ms["base policy"]), ("gate", ms["gate"], 0.0),
                       ("Instructor", ms["instructor"], 0.0), ("AEM", ms["aem"], 0.0),
                       ("**step**", guided_step, base_step)]:
        print(f"| {name} | {g:.2f} | {b:.2f} |")
    print(f"ratio guided/base step: {guided_step / base_step:.2f}x (goal <= 1.3x); with the Instructor's camera "
          f"rendered at every step instead (measured: {eager_render:.2f} ms/step): {eager_step / base_step:.2f}x")
    print(f"one query ({int(query.sum())}): render {per_query['lazy render']:.1f} + Instructor "
          f"{per_query['instructor']:.1f} + AEM {per_query['aem']:.1f} ms; steps without a query ({int((~query).sum())}), "
          f"median: guided {np.median(step_g[~query]):.2f} ms, base {np.median(step_b[~query]):.2f} ms, "
          f"{np.median(step_g[~query]) / np.median(step_b[~query]):.2f}x")
    report("guided vs base rollout step", f"{guided_step:.1f} ms", f"base {base_step:.1f} ms",
           guided_step / base_step, "<= 1.3x")
    return 0
