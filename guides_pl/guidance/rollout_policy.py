"""The guided rollout policy: obs → gate → instruction → ψ_η → g_t → `policy.act(obs, guidance=g)`.

Implements the rollout protocol of `guides_pl.evaluation` (docs/architecture.md, "Rollout
policies": `reset()`, `__call__(obs) -> (A,)`, `episode_stats()`, `cameras`, `image_size`)
without importing it (guidance sits below evaluation). Workers build it with
`PolicySpec(entry="guided", checkpoint=<guidance .ckpt>, options={...})` → :func:`from_spec`,
which loads the checkpoint without Lightning (`guides_pl.guidance.guided_model`).

:meth:`GuidedRolloutPolicy.act` is the whole method, in order. Per planning step (every step for
BC, every `n_action_steps` for Diffusion Policy):
1. the similarity gate compares this frame with the previous planning frame (CLIP features of the
   gate camera, or φ features of the observation history);
2. when s_t ≤ τ_sim (or on the first step) the instruction source is queried, else the previous
   instruction is reused;
3. g_t = ψ_η(text encoder(task, instruction)), cached per (task, instruction) while ψ_η's
   parameters are unchanged (their `_version` counters, as `policies.frame_cache` guards φ); the
   control arm (no ψ) passes g = None;
4. the policy plans with `guidance=g_t` (`GuidablePolicyRollout.plan`: φ(x) + g → D).
Time spent in the source is reported as `instructor_time_s`, so the runner books it apart.

The φ gate's `encode` runs the GPT and `act` reads that pass from the window cache; the planning
step runs in `WindowCache.pinned` (nothing in it updates the policy), so the parameter versions
are summed once. The task's text embeddings (ψ_η's keys) are computed when the policy is built.

Cameras: `cameras` are rendered by the env at every step (the policy's own, and the CLIP gate's);
`lazy_cameras` (the Instructor's, when the gate decides from φ) are rendered on demand through the
env the runner hands over with `bind_env(env)`, only on the steps the gate queries the source:
`RobosuiteEnv.render` gives the same pixels as the env's camera observation (flipped alike;
tests/test_guided_act.py checks it bitwise). Lazy render time is reported as `lazy_render_time_s`.

The source's own hooks, each optional and forwarded by wrappers (`instructions.WrappedSource`):
`bind_env(env)` (the expert oracle looks ahead in the live env), `observe(obs)` before and
`end_step()` after every control step (the expert oracle's history; a wrapper's per-step
records), `start_episode(index, seed)`, `episode_stats()` and `episode_steps()` (per-step records
the runner stores in `EpisodeResult.steps`). Experiment diagnostics (oracle-agreement recording,
corrupted or rewritten instructions) are such wrappers, in `guides_pl.experiments.diagnostics`;
they reach a built policy through :meth:`GuidedRolloutPolicy.wrap_source`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence
from contextlib import nullcontext
from typing import Any

import numpy as np
import torch
from torch import Tensor

from guides_pl.data import schema
from guides_pl.guidance.gate import DEFAULT_TAU_SIM, SimilarityGate, build_gate
from guides_pl.guidance.guided_model import GuidedModel, load_guided_model
from guides_pl.guidance.instructions import (
    FixedSource,
    InstructionSource,
    InstructorSource,
    OracleSource,
    RandomSource,
    load_instructor,
    read_label_vocabulary,
)
from guides_pl.guidance.oracle import build_expert_oracle
from guides_pl.instructor.labelers import object_spec
from guides_pl.policies.rollout import GuidablePolicyRollout

log = logging.getLogger(__name__)

SOURCES = ("instructor", "demo_oracle", "expert_oracle", "random", "fixed", "none")
#: old source names still accepted (one deprecation line each time one is built)
SOURCE_ALIASES = {"oracle": "demo_oracle"}


def source_name(kind: str) -> str:
    """The current name of source `kind` (an alias logs one line saying what to write instead)."""
    if kind in SOURCE_ALIASES:
        new = SOURCE_ALIASES[kind]
        log.warning("instruction source %r is deprecated: write %r (the demo-label oracle; 'expert_oracle' is the "
                    "look-ahead one)", kind, new)
        return new
    return kind


class GuidedRolloutPolicy:
    """A trained GUIDES model (or control arm) as a rollout policy.

    Args:
        model: a :class:`GuidedModel` (or an in-memory `GuidanceFinetune`, whose parts are used).
        source: where instructions come from (None for the control arm).
        task: the task description T_str given to ψ_η (default: the checkpoint's first one).
        gate: the similarity gate (default: φ features, τ_sim = 0.95).
        gate_camera: the CLIP gate's camera.
        n_action_steps: actions executed per planning step (None: the whole chunk `act` returns).
        extra_cameras: cameras the env must render at every step (beyond the policy's): the CLIP gate's.
        lazy_cameras: cameras only the source reads, rendered through the bound env on query steps.
        image_size: camera resolution when the policy itself reads no images.
        device: torch device.
    """

    def __init__(
        self,
        model: GuidedModel | Any,
        source: InstructionSource | None,
        task: str | None = None,
        gate: SimilarityGate | None = None,
        gate_camera: str | None = None,
        n_action_steps: int | None = None,
        extra_cameras: Sequence[str] = (),
        lazy_cameras: Sequence[str] = (),
        image_size: int = 84,
        device: str = "cpu",
    ) -> None:
        self.device = torch.device(device)
        model = model if isinstance(model, GuidedModel) else GuidedModel.from_module(model)
        self.model = model.to(self.device).eval()
        self.policy = model.policy
        if model.aem is not None and source is None:
            raise ValueError("a GUIDES checkpoint needs an instruction source (instructor, demo_oracle, "
                             "expert_oracle, random or fixed)")
        self.source = source if model.aem is not None else None
        meta_tasks = list(model.metadata.get("task_descriptions") or [])
        self.task = task or (meta_tasks[0] if meta_tasks else "")
        self.gate = gate or build_gate(DEFAULT_TAU_SIM, backend="phi", policy=self.policy)
        self.gate_camera = gate_camera
        shape_meta = model.metadata.get("shape_meta") or {}
        self.obs_shapes = {k: tuple(int(d) for d in v) for k, v in (shape_meta.get("obs") or {}).items()}
        if not self.obs_shapes:
            raise ValueError("the checkpoint has no observation keys (checkpoint['guides_pl']['shape_meta']['obs'])")
        # observation history + action chunks (the policies/ stepping code, guidance given per plan)
        self.stepper = GuidablePolicyRollout(self.policy, self.obs_shapes, n_action_steps=n_action_steps,
                                             device=str(self.device))
        self.cameras: tuple[str, ...] = tuple(dict.fromkeys([*self.stepper.cameras, *extra_cameras]))
        self.lazy_cameras: tuple[str, ...] = tuple(c for c in dict.fromkeys(lazy_cameras) if c not in self.cameras)
        self.image_size: int = self.stepper.image_size if self.stepper.cameras else image_size
        self._env: Any = None
        self._g_cache: dict[tuple[str, str], Tensor] = {}
        self._g_version: tuple[int, int] | None = None  # (id(ψ), sum of its parameters' versions)
        if self.source is not None and model.aem is not None:
            model.aem.precompute_task(model.text_encoder, self.task)
        self.instruction: str | None = None
        self.instructions: list[str] = []
        self._time_source = 0.0
        self._time_render = 0.0

    def wrap_source(self, wrap: Callable[[InstructionSource], InstructionSource]) -> None:
        """Replace the source by `wrap(source)` before the first episode (an upper layer's wrappers);
        the control arm, which has no source, is left as it is."""
        if self.source is not None:
            self.source = wrap(self.source)

    def _hook(self, name: str, *args: Any) -> Any:
        """The source's optional hook `name` called with `args` (None when it has none)."""
        fn = getattr(self.source, name, None) if self.source is not None else None
        return fn(*args) if fn is not None else None

    # ------------------------------------------------------------------ protocol
    def bind_env(self, env: Any) -> None:
        """Called by the rollout runner with its env: lazy cameras render through it, the source
        (the expert oracle) looks ahead in it."""
        self._env = env
        self._hook("bind_env", env)

    def episode_steps(self) -> dict[str, list] | None:
        """The source's per-step records of the last episode (e.g. the oracle agreement), or None."""
        return self._hook("episode_steps")

    def reset(self) -> None:
        self.stepper.reset()
        self.gate.reset()
        self.gate.reset_counts()
        self._hook("reset")
        self.instruction = None
        self.instructions = []
        self._time_source = 0.0
        self._time_render = 0.0

    # ------------------------------------------------------------------ one control step
    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """The action (A,) for `obs`: gate → instruction source → text encoder + ψ_η → policy."""
        self._hook("observe", obs)
        window = self.stepper.observe(obs)  # {key: (1, T_o, ...)} when a plan is due, else None
        if window is not None:
            cache = getattr(self.policy, "window_cache", None)
            # The gate's φ and act's φ of this window: one parameter-version walk (see the docstring).
            with torch.no_grad(), (cache.pinned() if cache is not None else nullcontext()):
                instruction = self._instruction(obs, window)
                g = self._guidance(instruction)  # None, or (1, D)
                self.stepper.plan(window, guidance=g)
        action = self.stepper.next_action()
        self._hook("end_step")
        return action

    def __call__(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        return self.act(obs)

    def _instruction(self, obs: Mapping[str, np.ndarray], window: dict[str, Tensor]) -> str | None:
        """The gate decides whether the source is asked again; None for the control arm."""
        if self.source is None:
            return None
        if self.gate.backend == "clip":
            key = f"{self.gate_camera}{schema.IMAGE_SUFFIX}"
            if key not in obs:
                raise KeyError(f"the CLIP gate reads {key!r}; the env gives {sorted(obs)}")
            features = self.gate.features(np.asarray(obs[key]))
        else:
            features = self.gate.features(window)
        opened = self.gate.step(features)
        if opened or self.instruction is None or getattr(self.source, "every_step", False):
            seen = self._render_lazy(obs)
            t0 = time.perf_counter()
            self.instruction = self.source(seen, self.task)
            self._time_source += time.perf_counter() - t0
            self.instructions.append(self.instruction)
        return self.instruction

    def _guidance(self, instruction: str | None) -> Tensor | None:
        """g (1, D) = ψ_η(text encoder(task, instruction)), cached per (task, instruction) and
        dropped when ψ_η (the module or any parameter's `_version`) changes."""
        aem = self.model.aem
        if instruction is None or aem is None:
            return None
        version = (id(aem), sum(p._version for p in aem.parameters()))
        if version != self._g_version:
            self._g_cache.clear()
            self._g_version = version
        key = (self.task, instruction)
        g = self._g_cache.get(key)
        if g is None:
            g = aem.embed_texts(self.model.text_encoder, [self.task], [instruction])
            self._g_cache[key] = g
        return g

    def _render_lazy(self, obs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        """`obs` with the lazy cameras' images (H, W, 3) uint8 added, rendered now through the bound env."""
        missing = [c for c in self.lazy_cameras if f"{c}{schema.IMAGE_SUFFIX}" not in obs]
        if not missing:
            return obs
        if self._env is None:
            raise RuntimeError(
                f"the instruction source reads camera(s) {missing}, rendered on demand through the env: call "
                "bind_env(env) first, or build the env with cameras=policy.cameras + policy.lazy_cameras"
            )
        t0 = time.perf_counter()
        out = dict(obs)
        for cam in missing:
            out[f"{cam}{schema.IMAGE_SUFFIX}"] = self._env.render(cam, self.image_size, self.image_size)
        self._time_render += time.perf_counter() - t0
        return out

    def start_episode(self, index: int, seed: int) -> None:
        """Lets the source seed itself per episode (a corrupted one, the expert oracle's style);
        the env resets as usual."""
        self._hook("start_episode", index, seed)

    def episode_stats(self) -> dict[str, float]:
        """Read by the runner after each episode."""
        stats = {"instructor_time_s": self._time_source, "planning_steps": float(self.stepper.n_plans)}
        if self.lazy_cameras:
            stats["lazy_render_time_s"] = self._time_render
        if self.source is not None:
            g = self.gate.stats()
            stats.update({
                "instructor_queries": g["gate/n_queries"], "query_rate": g["gate/query_rate"],
                "mean_similarity": g["gate/mean_similarity"],
                "distinct_instructions": float(len(set(self.instructions))),
                "source_calls": float(len(self.instructions)),  # > queries when the source answers every step
            })
            stats.update(self._hook("episode_stats") or {})  # a source's own counts
        return stats


def build_source(
    kind: str, model: GuidedModel, field: str, instructor: Mapping[str, Any] | None, dataset: str | Sequence[str] | None,
    fixed_text: str | None, seed: int, device: str, oracle: Mapping[str, Any] | None = None,
) -> tuple[InstructionSource | None, tuple[str, ...]]:
    """(source, cameras it needs) for `kind` in SOURCES (or an alias); `oracle` holds the expert
    oracle's options ({"horizon": k, "window": labeler window, "check_restore": bool})."""
    kind = source_name(kind)
    datasets = [dataset] if isinstance(dataset, str) else list(dataset or [])
    if kind == "none" or model.aem is None:
        return None, ()
    if kind == "instructor":
        opts = dict(instructor or {})
        camera = opts.get("camera", "agentview")
        return InstructorSource(load_instructor(opts, device=device), camera=camera, field=field), ((camera,) if camera else ())
    if kind == "demo_oracle":
        if not datasets:
            raise ValueError("source 'demo_oracle' needs options['dataset']: the labeled expert demos of the task")
        # where the object's position sits in `object` comes from the task's metadata
        env_name = (model.metadata.get("env_args") or {}).get("env_name", "")
        return OracleSource(datasets, field=field, object_slice=slice(*object_spec(env_name).pos_slice)), ()
    if kind == "expert_oracle":
        return build_expert_oracle(oracle, field, dataset), ()
    if kind == "random":
        if not datasets:
            raise ValueError("source 'random' needs options['dataset'] (its labels are the vocabulary)")
        return RandomSource(read_label_vocabulary(datasets, field), seed=seed, field=field), ()
    if kind == "fixed":
        if not fixed_text:
            raise ValueError("source 'fixed' needs options['instruction']")
        return FixedSource(fixed_text, field=field), ()
    raise ValueError(f"unknown instruction source {kind!r}; choose from {SOURCES}")


def from_spec(
    checkpoint: str | None,
    source: str = "instructor",
    instructor: Mapping[str, Any] | None = None,
    dataset: str | Sequence[str] | None = None,
    instruction: str | None = None,
    task: str | None = None,
    tau_sim: float = DEFAULT_TAU_SIM,
    gate: str = "auto",
    clip_model: str | None = None,
    gate_camera: str = "agentview",
    gate_reference: str = "previous",
    n_action_steps: int | None = None,
    image_size: int = 84,
    seed: int = 0,
    device: str = "cpu",
    oracle: Mapping[str, Any] | None = None,
) -> GuidedRolloutPolicy:
    """Builder for `PolicySpec(entry="guided", checkpoint=..., options={...})`: the method's knobs only
    (an experiment's diagnostics wrap the source of the policy this returns:
    `guides_pl.experiments.diagnostics`).

    Args:
        checkpoint: a `GuidanceFinetune` checkpoint (GUIDES or control arm).
        source: one of SOURCES (see `guides_pl.guidance.instructions`; "oracle" is the old name of
            "demo_oracle").
        instructor: Instructor options ({"checkpoint": ..., "camera": "agentview"} or {"zero_shot": true}).
        dataset: labeled HDF5(s): the demo oracle's expert demos / the random source's vocabulary /
            the expert oracle's recorded labeler and style.
        instruction: the fixed source's text.
        tau_sim, gate, clip_model, gate_camera, gate_reference: the similarity gate (see
            `guides_pl.guidance.gate.build_gate`).
        oracle: the expert oracle's options (see `build_expert_oracle`).
    """
    if checkpoint is None:
        raise ValueError("PolicySpec(entry='guided') needs the guidance checkpoint path")
    model = load_guided_model(checkpoint, map_location=device)  # no Lightning in a rollout worker
    src, lazy = build_source(source, model, model.instruction_field, instructor, dataset, instruction, seed, device,
                             oracle=oracle)
    g = build_gate(tau_sim, backend=gate, clip_model=clip_model, policy=model.policy, device=device,
                   reference=gate_reference)
    # The CLIP gate reads its camera at every planning step: rendered eagerly. The source's cameras
    # are read only on the steps the gate queries: rendered lazily.
    eager = (gate_camera,) if g.backend == "clip" else ()
    return GuidedRolloutPolicy(model, src, task=task, gate=g, gate_camera=gate_camera, n_action_steps=n_action_steps,
                               extra_cameras=eager, lazy_cameras=lazy, image_size=image_size, device=device)
