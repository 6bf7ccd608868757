"""The guided rollout policy: obs → gate → instruction → ψ_η → g_t → `policy.act(obs, guidance=g)`.

Implements the rollout protocol of `guides_pl.evaluation` (docs/architecture.md, "Rollout
policies": `reset()`, `__call__(obs) -> (A,)`, `episode_stats()`, `cameras`, `image_size`)
without importing it (guidance sits below evaluation). Workers build it with
`PolicySpec(entry="guided", checkpoint=<guidance .ckpt>, options={...})` → :func:`from_spec`.

Per planning step (every step for BC, every `n_action_steps` for Diffusion Policy):
1. the similarity gate compares this frame with the previous planning frame (CLIP features of the
   gate camera, or φ features of the observation history);
2. when s_t ≤ τ_sim (or on the first step) the instruction source is queried, else the previous
   instruction is reused;
3. g_t = ψ_η(task, instruction), cached per instruction; the control arm (no ψ) passes g = None.
Time spent in the source is reported as `instructor_time_s`, so the runner books it apart.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from guides_pl.data import schema
from guides_pl.guidance.gate import DEFAULT_TAU_SIM, SimilarityGate, build_gate
from guides_pl.guidance.instructions import (
    FixedSource,
    InstructionSource,
    InstructorSource,
    OracleSource,
    RandomSource,
    load_instructor,
    read_label_vocabulary,
)
from guides_pl.policies.rollout import GuidablePolicyRollout

SOURCES = ("instructor", "oracle", "random", "fixed", "none")


class GuidedRolloutPolicy:
    """A `GuidanceFinetune` module as a rollout policy.

    Args:
        module: the trained `GuidanceFinetune` (GUIDES or control arm).
        source: where instructions come from (None for the control arm).
        task: the task description T_str given to ψ_η (default: the checkpoint's first one).
        gate: the similarity gate (default: φ features, τ_sim = 0.95).
        n_action_steps: actions executed per planning step (None: the whole chunk `act` returns).
        extra_cameras: cameras the env must render for the source or the gate (beyond the policy's).
        image_size: camera resolution when the policy itself reads no images.
        device: torch device.
    """

    def __init__(
        self,
        module: Any,
        source: InstructionSource | None,
        task: str | None = None,
        gate: SimilarityGate | None = None,
        gate_camera: str | None = None,
        n_action_steps: int | None = None,
        extra_cameras: Sequence[str] = (),
        image_size: int = 84,
        device: str = "cpu",
    ) -> None:
        self.device = torch.device(device)
        self.module = module.to(self.device).eval()
        self.policy = module.policy
        if module.aem is not None and source is None:
            raise ValueError("a GUIDES checkpoint needs an instruction source (instructor, oracle, random or fixed)")
        self.source = source if module.aem is not None else None
        meta_tasks = list(getattr(module.base, "metadata", {}).get("task_descriptions") or [])
        self.task = task or (meta_tasks[0] if meta_tasks else "")
        self.gate = gate or build_gate(DEFAULT_TAU_SIM, backend="phi", policy=self.policy)
        self.gate_camera = gate_camera
        shape_meta = module.base.metadata.get("shape_meta") or {}
        self.obs_shapes = {k: tuple(int(d) for d in v) for k, v in (shape_meta.get("obs") or {}).items()}
        if not self.obs_shapes:
            raise ValueError("the checkpoint has no observation keys (checkpoint['guides_pl']['shape_meta']['obs'])")
        # observation history + action chunks; ψ_η's guidance is computed at each planning step
        self.stepper = GuidablePolicyRollout(self.policy, self.obs_shapes, n_action_steps=n_action_steps,
                                             device=str(self.device), guidance_fn=self._guidance)
        self.cameras: tuple[str, ...] = tuple(dict.fromkeys([*self.stepper.cameras, *extra_cameras]))
        self.image_size: int = self.stepper.image_size if self.stepper.cameras else image_size
        self._g_cache: dict[str, Tensor] = {}
        self.instruction: str | None = None
        self.instructions: list[str] = []
        self._time_source = 0.0

    # ------------------------------------------------------------------ protocol
    def reset(self) -> None:
        self.stepper.reset()
        self.gate.reset()
        self.gate.reset_counts()
        if self.source is not None:
            self.source.reset()
        self.instruction = None
        self.instructions = []
        self._time_source = 0.0

    def _guidance(self, obs: Mapping[str, np.ndarray], history: dict[str, Tensor]) -> Tensor | None:
        if self.source is None:
            return None
        if self.gate.backend == "clip":
            key = f"{self.gate_camera}{schema.IMAGE_SUFFIX}"
            if key not in obs:
                raise KeyError(f"the CLIP gate reads {key!r}; the env gives {sorted(obs)}")
            features = self.gate.features(np.asarray(obs[key]))
        else:
            features = self.gate.features(history)
        if self.gate.step(features) or self.instruction is None:
            t0 = time.perf_counter()
            self.instruction = self.source(obs, self.task)
            self._time_source += time.perf_counter() - t0
            self.instructions.append(self.instruction)
        g = self._g_cache.get(self.instruction)
        if g is None:
            with torch.no_grad():
                g = self.module.guidance_for([self.task], [self.instruction])
            self._g_cache[self.instruction] = g
        return g

    def __call__(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        return self.stepper(dict(obs))

    def start_episode(self, index: int, seed: int) -> None:
        """Lets a source seed itself per episode (e.g. `guidance.corrupt`); the env resets as usual."""
        hook = getattr(self.source, "start_episode", None)
        if hook is not None:
            hook(index, seed)

    def episode_stats(self) -> dict[str, float]:
        """Read by the runner after each episode."""
        stats = {"instructor_time_s": self._time_source, "planning_steps": float(self.stepper.n_plans)}
        if self.source is not None:
            g = self.gate.stats()
            stats.update({
                "instructor_queries": g["gate/n_queries"], "query_rate": g["gate/query_rate"],
                "mean_similarity": g["gate/mean_similarity"],
                "distinct_instructions": float(len(set(self.instructions))),
            })
            stats.update(getattr(self.source, "episode_stats", dict)() or {})  # a source's own counts
        return stats


def build_source(
    kind: str, module: Any, field: str, instructor: Mapping[str, Any] | None, dataset: str | Sequence[str] | None,
    fixed_text: str | None, seed: int, device: str,
) -> tuple[InstructionSource | None, tuple[str, ...]]:
    """(source, cameras it needs) for `kind` in SOURCES."""
    datasets = [dataset] if isinstance(dataset, str) else list(dataset or [])
    if kind == "none" or module.aem is None:
        return None, ()
    if kind == "instructor":
        opts = dict(instructor or {})
        camera = opts.get("camera", "agentview")
        return InstructorSource(load_instructor(opts, device=device), camera=camera, field=field), ((camera,) if camera else ())
    if kind == "oracle":
        if not datasets:
            raise ValueError("source 'oracle' needs options['dataset']: the labeled expert demos of the task")
        env_name = (module.base.metadata.get("env_args") or {}).get("env_name", "")
        obj = slice(3, 6) if env_name == "Door" else slice(0, 3)
        return OracleSource(datasets, field=field, object_slice=obj), ()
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
    corrupt_p: float = 0.0,
) -> GuidedRolloutPolicy:
    """Builder for `PolicySpec(entry="guided", checkpoint=..., options={...})`.

    Args:
        checkpoint: a `GuidanceFinetune` checkpoint (GUIDES or control arm).
        source: "instructor", "oracle", "random", "fixed" or "none" (see `guides_pl.guidance.instructions`).
        instructor: Instructor options ({"checkpoint": ..., "camera": "agentview"} or {"zero_shot": true}).
        dataset: labeled HDF5(s): the oracle's expert demos / the random source's vocabulary.
        instruction: the fixed source's text.
        corrupt_p: replace each instruction by a wrong label with this probability
            (`guides_pl.guidance.corrupt`, the instruction-accuracy sweep).
        tau_sim, gate, clip_model, gate_camera, gate_reference: the similarity gate (see
            `guides_pl.guidance.gate.build_gate`).
    """
    if checkpoint is None:
        raise ValueError("PolicySpec(entry='guided') needs the guidance checkpoint path")
    from guides_pl.guidance.loading import load_guidance_module

    module = load_guidance_module(checkpoint, map_location=device)
    field = module.hparams["instruction_field"]
    src, cams = build_source(source, module, field, instructor, dataset, instruction, seed, device)
    if corrupt_p:
        from guides_pl.guidance.corrupt import corrupt_source

        src = corrupt_source(src, corrupt_p, dataset, seed)
    g = build_gate(tau_sim, backend=gate, clip_model=clip_model, policy=module.policy, device=device,
                   reference=gate_reference)
    if g.backend == "clip":
        cams = (*cams, gate_camera)
    return GuidedRolloutPolicy(module, src, task=task, gate=g, gate_camera=gate_camera, n_action_steps=n_action_steps,
                               extra_cameras=cams, image_size=image_size, device=device)
