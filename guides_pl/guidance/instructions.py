"""Where a guided rollout's step instructions I_str^t come from.

An instruction source is called only when the similarity gate opens; between queries the
rollout reuses the last instruction. Sources:

* :class:`InstructorSource`: the trained Instructor VLM (the paper's setting), or an Instructor
  without the motion fine-tune (the zero-shot ablation).
* :class:`OracleSource` (source "demo_oracle"): the kinematic labels of the expert demos,
  retrieved for the current true state (the stored label of the nearest expert frame in
  object-relative coordinates: gripper-to-object offset, finger opening, object height).
* `guides_pl.guidance.oracle.ExpertOracle` (source "expert_oracle"): what the task's scripted
  expert would do next from the live state, labelled by the training labels' labeler.
* :class:`RandomSource`: a random instruction from the training label vocabulary at every query
  (the "random guidance at inference" ablation: in-distribution text carrying no information).
* :class:`FixedSource`: one constant instruction.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from guides_pl.data import schema


class InstructionSource(Protocol):
    field: str

    def reset(self) -> None: ...

    def __call__(self, obs: Mapping[str, np.ndarray], task: str) -> str: ...


class WrappedSource:
    """Base of a source that wraps another (an experiment's diagnostics,
    `guides_pl.experiments.diagnostics`): each query asks `inner` and passes its answer through
    `_answer`; `reset`, `start_episode` and the stats are forwarded and merged, any other attribute
    (the rollout policy's optional hooks `bind_env`, `observe`, `end_step`, an Instructor source's
    `last_output`, the expert oracle's `every_step`) is read from `inner`. Subclasses give
    `_answer()` and `_own_stats()`."""

    def __init__(self, inner: InstructionSource) -> None:
        self.inner = inner
        self.queries = 0
        self.last_true: str | None = None  # the wrapped source's answer at the last query

    def __call__(self, obs: Mapping[str, np.ndarray], task: str) -> str:
        text = self.inner(obs, task)
        self.last_true = text
        self.queries += 1
        return self._answer(text, task)

    def _answer(self, text: str, task: str) -> str:
        return text

    def reset(self) -> None:
        self.inner.reset()
        self.queries = 0

    def start_episode(self, index: int, seed: int) -> None:
        hook = getattr(self.inner, "start_episode", None)
        if hook is not None:
            hook(index, seed)

    def _own_stats(self) -> dict[str, float]:
        return {}

    def episode_stats(self) -> dict[str, float]:
        stats = dict(getattr(self.inner, "episode_stats", dict)() or {})
        stats.update(self._own_stats())
        return stats

    def __getattr__(self, name: str) -> Any:
        if name == "inner":  # not set yet (e.g. during unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.inner, name)


def read_label_vocabulary(paths: Sequence[str | Path], field: str = schema.KEY_NEXT_ACTION) -> list[str]:
    """Distinct stored labels (`data/demo_*/instructions/<field>`) of the given HDF5 files, sorted."""
    import h5py

    out: set[str] = set()
    for path in paths:
        with h5py.File(path, "r") as f:
            data = f[schema.DATA_GROUP]
            for demo in data:
                grp = data[demo]
                if schema.INSTRUCTIONS_GROUP not in grp:
                    continue
                for s in grp[schema.INSTRUCTIONS_GROUP][field][()]:
                    out.add(s.decode() if isinstance(s, bytes) else str(s))
    if not out:
        raise ValueError(f"no stored labels 'instructions/{field}' in {[str(p) for p in paths]} (run `guides-pl label`)")
    return sorted(out)


class FixedSource:
    def __init__(self, text: str, field: str = schema.KEY_NEXT_ACTION) -> None:
        self.text, self.field = text, field

    def reset(self) -> None:
        pass

    def __call__(self, obs: Mapping[str, np.ndarray], task: str) -> str:
        return self.text


class RandomSource:
    """Uniformly random labels from `vocabulary`, reproducible from `seed` and the episode seed
    (:meth:`start_episode`), whichever worker runs the episode and after whichever others; a
    caller that never gives the episode seed gets a stream per :meth:`reset`."""

    def __init__(self, vocabulary: Sequence[str], seed: int = 0, field: str = schema.KEY_NEXT_ACTION) -> None:
        if not vocabulary:
            raise ValueError("RandomSource needs a non-empty vocabulary")
        self.vocabulary, self.field, self.seed = list(vocabulary), field, seed
        self._episode = 0
        self._rng = np.random.default_rng(seed)

    def reset(self) -> None:
        self._rng = np.random.default_rng([self.seed, self._episode])
        self._episode += 1

    def start_episode(self, index: int, seed: int) -> None:
        # the rollout worker calls this after reset: the draws then follow the episode seed, not how
        # many episodes this worker's copy had reset before (which depends on the scheduling)
        self._rng = np.random.default_rng([self.seed, int(seed)])

    def __call__(self, obs: Mapping[str, np.ndarray], task: str) -> str:
        return self.vocabulary[int(self._rng.integers(len(self.vocabulary)))]


def _oracle_features(eef: np.ndarray, grip: np.ndarray, obj: np.ndarray) -> np.ndarray:
    """(N, 6): object-minus-EEF offset (3), finger opening (1), object height (1), EEF height (1)."""
    width = np.abs(grip[:, :1] - grip[:, 1:2]) if grip.shape[1] >= 2 else grip[:, :1]
    return np.concatenate([obj[:, :3] - eef, width, obj[:, 2:3], eef[:, 2:3]], axis=1)


class OracleSource:
    """The stored kinematic label of the expert frame nearest to the current state.

    Args:
        paths: labeled HDF5 files (the expert demos of the task).
        field: which label to return ("next_action" or "condition").
        object_slice: where the manipulated object's position sits in the `object` obs (Door:
            slice(3, 6), the handle).
    """

    def __init__(self, paths: Sequence[str | Path], field: str = schema.KEY_NEXT_ACTION,
                 object_slice: slice = slice(0, 3)) -> None:
        import h5py

        self.field, self.object_slice = field, object_slice
        feats, labels = [], []
        for path in paths:
            with h5py.File(path, "r") as f:
                data = f[schema.DATA_GROUP]
                for demo in data:
                    grp = data[demo]
                    if schema.INSTRUCTIONS_GROUP not in grp:
                        raise ValueError(f"{path}: demo {demo} has no 'instructions' (run `guides-pl label`)")
                    obs = grp[schema.KEY_OBS]
                    feats.append(_oracle_features(obs[schema.EEF_POS][()], obs[schema.GRIPPER_QPOS][()],
                                                  obs[schema.OBJECT][()][:, object_slice]))
                    labels += [s.decode() if isinstance(s, bytes) else str(s)
                               for s in grp[schema.INSTRUCTIONS_GROUP][field][()]]
        self._feats = np.concatenate(feats).astype(np.float64)
        self._scale = self._feats.std(0) + 1e-6  # per-feature standardization
        self._feats /= self._scale
        self._labels = labels

    def reset(self) -> None:
        pass

    def __call__(self, obs: Mapping[str, np.ndarray], task: str) -> str:
        x = _oracle_features(np.asarray(obs[schema.EEF_POS])[None], np.asarray(obs[schema.GRIPPER_QPOS])[None],
                             np.asarray(obs[schema.OBJECT])[None, self.object_slice]) / self._scale
        return self._labels[int(np.argmin(((self._feats - x) ** 2).sum(1)))]


class InstructorSource:
    """The Instructor VLM, queried with the current camera image and robot state.

    Args:
        instructor: a `guides_pl.instructor.inference.Instructor`.
        camera: the camera whose image the Instructor sees ("agentview" → obs["agentview_image"]).
        field: which part of the answer is the instruction ("next_action" or "condition").
    """

    def __init__(self, instructor: Any, camera: str | None = "agentview", field: str = schema.KEY_NEXT_ACTION) -> None:
        self.instructor, self.camera, self.field = instructor, camera, field
        self.last_output: Any = None
        #: the Instructor's own next_action when a Reflector changed the last answer, else None
        self.revision: str | None = None

    def reset(self) -> None:
        pass

    @property
    def reflects(self) -> bool:
        """A Reflector refines this source's answers (`revision` says which ones it changed)."""
        return hasattr(self.instructor, "last_revisions")

    def __call__(self, obs: Mapping[str, np.ndarray], task: str) -> str:
        image = None
        if self.camera is not None:
            key = f"{self.camera}{schema.IMAGE_SUFFIX}"
            if key not in obs:
                raise KeyError(f"the Instructor reads {key!r}; the env gives {sorted(obs)}")
            image = np.asarray(obs[key])
        state = {k: np.asarray(obs[k]) for k in (schema.EEF_POS, schema.GRIPPER_QPOS) if k in obs}
        out = self.instructor.generate([image], [state], [task])[0]
        self.last_output = out
        revised = (getattr(self.instructor, "last_revisions", None) or [None])[0]
        self.revision = revised if self.field == schema.KEY_NEXT_ACTION else None
        text = getattr(out, self.field)
        # An unparsed answer still steers: use its raw text rather than an empty string.
        return text if text else out.raw


def load_instructor(options: Mapping[str, Any], device: str = "cpu") -> Any:
    """An Instructor from `{"checkpoint": folder | archive | zoo:NAME}`, or, with
    `{"zero_shot": true}`, the Instructor VLM without the motion fine-tune (`model_name_or_path`:
    a pre-trained VLM; None: the tiny offline VLM at its initialisation, seeded by `seed`)."""
    if options.get("zero_shot"):
        import torch

        from guides_pl.instructor.module import InstructorModule

        torch.manual_seed(int(options.get("seed", 0)))
        kwargs = {k: options[k] for k in ("model_name_or_path", "vocab_from", "image_size") if k in options}
        return InstructorModule(**kwargs).instructor()
    ckpt = options.get("checkpoint")
    if not ckpt:
        raise ValueError("instructor options need 'checkpoint' (a saved Instructor folder or zoo:NAME) or zero_shot: true")
    from guides_pl.instructor.inference import Instructor

    return Instructor.from_pretrained(str(ckpt), device=device)
