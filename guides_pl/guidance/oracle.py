"""The expert oracle: what the task's scripted expert would do next from the live rollout state,
labelled by the same labeler that made the training labels.

At each rollout step the oracle snapshots the simulator (`guides_pl.envs.snapshot`: MuJoCo's
whole mjData and robosuite's Python-side state), lets the scripted expert take over from that
state (`ScriptedExpert.resume`: its phase re-derived from the state) for k steps with the cameras
off, restores the state (bitwise-checked), and labels the episode so far plus those k steps with
the `KinematicLabeler`, k = its look-ahead window. The label at the current step is the
instruction: it means exactly what a training label means, because it is the same function of
the same quantities (the motion of the next k steps, the grasp history, the object's start).

The labeler reads the episode's grasp history (an object once grasped and then released stays
released: "Retreat" for every later move), which is right on a demo and wrong where a rollout
dropped the object and the expert starts over. With `recover=True` the oracle labels a fresh
attempt when the resumed expert's first phase is a pre-grasp one (`PRE_GRASP_PHASES`): the
labeler's grasp history then starts at the current step (`label_demo(attempt_start=t)`), so the
label says what the expert does next (approach, descend), not what the earlier attempt implies.

With `hindsight=True` there is no expert: the label is the labeler's label of the step k back,
from the policy's own motion since (`label_demo(history)[t - k]`, exactly a training label of
this rollout, k steps late). It answers "which phase was the hand in" where the look-ahead
answers "which phase would the expert start from here"; no env steps are taken.

Used two ways: as an instruction source (`rollout_policy: {source: expert_oracle}`, queried every
step), and, in an experiment, as a shadow labeler beside any other source
(`record_oracle_agreement: true`, `guides_pl.experiments.diagnostics.oracle_agreement`), which
measures how often the instruction the policy got agrees with the expert's (the Instructor's
on-policy accuracy).
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np

from guides_pl.data import schema
from guides_pl.envs.experts import get_expert
from guides_pl.envs.snapshot import cameras_off, restore, snapshot
from guides_pl.instructor.demo_io import DemoSteps
from guides_pl.instructor.labelers import KinematicLabeler, action_verb, kinematic_labeler_from_name
from guides_pl.instructor.parser import ParsedInstruction

#: the observation keys the kinematic labeler reads
LABEL_KEYS = (schema.EEF_POS, schema.EEF_QUAT, schema.GRIPPER_QPOS, schema.OBJECT)
#: the experts' phases before a grasp: a resumed expert in one of them starts a new attempt
PRE_GRASP_PHASES = ("approach", "descend", "reach")


class ExpertOracle:
    """Expert look-ahead labels at the live state of a bound env.

    Args:
        labeler: the labeler of the training labels (default: `KinematicLabeler()`, window 5).
        horizon: look-ahead steps k (default: the labeler's window, all the label at t reads).
        check_restore: verify every restore against the snapshot's per-value digests (raises
            RuntimeError on any difference).
        field: which part of the label `__call__` returns ("next_action" or "condition").
        recover: label a new attempt without the earlier grasp history when the resumed expert
            starts over (see the module docstring); False labels every step with the whole episode.
        hindsight: label the step `horizon` back from the rollout's own motion, no look-ahead.
        variety: the resumed expert's style variety, as the demos' experts had it (`collect
            --variety`, default 1.0; 0 is the nominal expert). Its style is drawn from the episode
            seed (`start_episode`), so within an episode every look-ahead is the same expert,
            and episodes differ as demos do.

    Use: `bind_env(env)` once per env, `reset()` per episode, `observe(obs)` at every step, then
    `label()` (or `oracle(obs, task)` as an instruction source) for the current step.
    """

    def __init__(self, labeler: KinematicLabeler | None = None, horizon: int | None = None,
                 check_restore: bool = True, field: str = schema.KEY_NEXT_ACTION, recover: bool = False,
                 hindsight: bool = False, variety: float = 1.0) -> None:
        self.labeler = labeler or KinematicLabeler()
        if not 0.0 <= float(variety) <= 1.0:
            raise ValueError(f"expert oracle: variety must be in [0, 1], got {variety}")
        self.variety = float(variety)
        self.style_seed = 0  # the episode seed (start_episode): the resumed expert's style
        self.horizon = int(horizon if horizon is not None else self.labeler.window)
        if self.horizon < 1:
            raise ValueError(f"expert oracle: horizon must be >= 1, got {self.horizon}")
        self.check_restore = check_restore
        self.field = field
        self.recover = bool(recover)
        self.hindsight = bool(hindsight)
        self.resumed_phase: str | None = None  # the expert's phase at the first look-ahead step
        self.n_recovered = 0  # answers a new attempt changed (recover), this episode
        self.env: Any = None
        self.expert: Any = None
        self.history: list[dict[str, np.ndarray]] = []
        self._label: ParsedInstruction | None = None
        self.time_s = 0.0
        self.n_queries = 0

    def bind_env(self, env: Any) -> None:
        """Attach the rollout's `RobosuiteEnv` (the expert of its task is built here)."""
        if env is not self.env:
            self.env = env
            self.expert = get_expert(env.env_name, variety=self.variety)

    def start_episode(self, index: int, seed: int) -> None:
        """The episode's expert style: drawn from its seed, as a demo's expert draws it."""
        self.style_seed = int(seed)

    def reset(self) -> None:
        self.history = []
        self._label = None
        self.time_s = 0.0
        self.n_queries = 0
        self.n_recovered = 0

    def observe(self, obs: Mapping[str, np.ndarray]) -> None:
        """Record the observation of a new step (before its action)."""
        missing = [k for k in LABEL_KEYS if k not in obs]
        if missing:
            raise KeyError(f"expert oracle: the observation lacks {missing} (has {sorted(obs)})")
        self.history.append({k: np.array(obs[k], dtype=np.float64) for k in LABEL_KEYS})
        self._label = None

    def lookahead(self) -> list[dict[str, np.ndarray]]:
        """The next `horizon` observations (label keys) of the expert resumed at the current state;
        the env is restored afterwards."""
        if self.env is None:
            raise RuntimeError("expert oracle: no env bound (the rollout runner calls bind_env(env))")
        snap = snapshot(self.env, check=self.check_restore)
        future = []
        try:
            with cameras_off(self.env):
                self.expert.resume(self.env, seed=self.style_seed)
                for i in range(self.horizon):
                    obs, *_ = self.env.step(self.expert.act())
                    if i == 0:
                        self.resumed_phase = self.expert.phase
                    future.append({k: np.array(obs[k], dtype=np.float64) for k in LABEL_KEYS})
        finally:
            restore(self.env, snap)
        return future

    def label(self) -> ParsedInstruction:
        """The labeler's label of the current (last observed) step, with the expert's next k steps."""
        if self._label is not None:
            return self._label
        if not self.history:
            raise RuntimeError("expert oracle: observe(obs) the current step first")
        t0 = time.perf_counter()
        if self.hindsight:  # the training label of the step `horizon` back: its window [t - k, t] is all seen
            steps, now, fresh = self.history, max(0, len(self.history) - 1 - self.horizon), False
        else:
            steps, now = self.history + self.lookahead(), len(self.history) - 1
            # a new attempt: the earlier grasp and release are not this one's (the gripper's open
            # width is still read from the whole episode)
            fresh = self.recover and now > 0 and self.resumed_phase in PRE_GRASP_PHASES
        if self.env is None:
            raise RuntimeError("expert oracle: no env bound (its task names the objects in the label)")
        demo = DemoSteps(name="expert_oracle", env_name=self.env.env_name, task="",
                         obs={k: np.stack([s[k] for s in steps]) for k in LABEL_KEYS})
        self._label = self.labeler.label_demo(demo, attempt_start=now if fresh else 0)[now]
        if fresh:  # counted where the new attempt changes the answer (before any grasp it does not)
            self.n_recovered += int(self._label.next_action != self.labeler.label_demo(demo)[now].next_action)
        self.time_s += time.perf_counter() - t0
        self.n_queries += 1
        return self._label

    def text(self) -> str:
        return getattr(self.label(), self.field)

    # -- as an instruction source (guides_pl.guidance.instructions.InstructionSource) ----------------
    #: the rollout policy queries this source at every planning step, past the similarity gate
    every_step = True

    def __call__(self, obs: Mapping[str, np.ndarray], task: str) -> str:
        if not self.history:
            self.observe(obs)
        return self.text()


def build_expert_oracle(options: Mapping[str, Any] | None, field: str,
                        dataset: str | Sequence[str] | None = None) -> ExpertOracle:
    """An `ExpertOracle` from `{"window": 5, "horizon": None, "check_restore": true, "labeler": ...,
    "every_step": true, "recover": false, "variety": 1.0}` (the window is the kinematic labeler's: the training
    labels' `guides-pl label --window`; the labeler id defaults to the one `dataset`'s labels
    record, so the oracle says what they say; `every_step: false` lets the gate decide when it is
    asked; `recover: true` labels a new attempt after a dropped object, `hindsight: true` the
    rollout's own step k back without look-ahead; `variety` the resumed expert's style variety,
    by default the one `dataset`'s demos were collected with: see `ExpertOracle`)."""
    opts = dict(options or {})
    known = ("window", "horizon", "check_restore", "labeler", "every_step", "recover", "hindsight", "variety")
    unknown = set(opts) - set(known)
    if unknown:
        raise ValueError(f"unknown expert oracle options {sorted(unknown)}; known: {', '.join(known)}")
    name = opts.get("labeler") or recorded_labeler(dataset) or KinematicLabeler.name
    oracle = ExpertOracle(kinematic_labeler_from_name(name, window=int(opts.get("window", 5))),
                          horizon=opts.get("horizon"), check_restore=bool(opts.get("check_restore", True)), field=field,
                          recover=bool(opts.get("recover", False)), hindsight=bool(opts.get("hindsight", False)),
                          variety=float(opts.get("variety", recorded_variety(dataset))))
    oracle.every_step = bool(opts.get("every_step", True))  # the class default: asked at every planning step
    return oracle


def recorded_variety(dataset: str | Sequence[str] | None) -> float:
    """The expert style variety the first file of `dataset` was collected with (its
    `data.attrs["expert_variety"]`), else collection's default, 1.0."""
    import h5py

    for path in [dataset] if isinstance(dataset, str) else list(dataset or []):
        with h5py.File(path, "r") as f:
            if schema.ATTR_EXPERT_VARIETY in f[schema.DATA_GROUP].attrs:
                return float(f[schema.DATA_GROUP].attrs[schema.ATTR_EXPERT_VARIETY])
    return 1.0


def recorded_labeler(dataset: str | Sequence[str] | None) -> str | None:
    """The labeler id of the first labeled demo of `dataset` (an HDF5 path or a list of them)."""
    import h5py

    from guides_pl.instructor.demo_io import existing_labeler

    for path in [dataset] if isinstance(dataset, str) else list(dataset or []):
        with h5py.File(path, "r") as f:
            for name in f[schema.DATA_GROUP]:
                found = existing_labeler(f, name)
                if found:
                    return found
    return None


def instructions_agree(instruction: str | None, oracle: str, field: str = schema.KEY_NEXT_ACTION) -> bool:
    """Whether an instruction says what the oracle's label says: the same phase verb for Next
    Actions (how the Instructor's accuracy is scored: `benchmarks/instructor_quality.py`), the
    same text for Conditions."""
    if instruction is None:
        return False
    if field == schema.KEY_NEXT_ACTION:
        verb = action_verb(oracle)
        return verb is not None and action_verb(instruction) == verb
    return instruction.strip().lower() == oracle.strip().lower()


def replay_with_oracle(env: Any, oracle: ExpertOracle, seed: int, n_steps: int) -> Iterator[tuple[int, dict, str]]:
    """Replay a collected demo (its task's scripted expert from its episode `seed`) in `env` with
    `oracle` bound to it; yields `(t, obs, answer)` for each of the first `n_steps` steps, the
    observation before step t's action and the oracle's answer there (how the oracle is checked
    against the stored training labels: `benchmarks/oracle_at_demos.py`, the slow test)."""
    oracle.bind_env(env)
    obs = env.reset(seed=seed)
    expert = get_expert(env.env_name)
    expert.reset(env, seed)
    oracle.reset()
    oracle.start_episode(0, seed)  # the demo's own expert style, as in a rollout of that seed
    for t in range(n_steps):
        oracle.observe(obs)
        yield t, obs, oracle.text()
        obs, *_ = env.step(expert.act())
