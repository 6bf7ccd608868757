"""Calibrating the Reflector's threshold τ: at which `Conf(a)` does it fire on a given share of answers?

With τ set by hand (0.9 in the first Lift experiments) the trigger fired on ~1% of the Instructor's
answers, so the Reflector arm was GUIDES with extra bookkeeping. Here the Instructor answers
held-out labeled frames with the prompt and inputs a rollout gives it (camera image, EEF position
and gripper, the file's task text), each answer is scored by `Instructor.generate` exactly as the
Reflector scores it, and τ for a target trigger rate r is the r-quantile of those confidences
under the Reflector's own test (`ConfidenceTrigger`: fire when `Conf(a) < τ`). For each τ the
answers' accuracy (phase verb equal to the label's, as `val/verb_acc`) is split into fired vs not
fired, so one sees whether low confidence is where the Instructor is wrong.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from guides_pl.data import schema
from guides_pl.instructor.dataset import InstructionDataset, split_demos
from guides_pl.instructor.labelers import action_verb
from guides_pl.reflector.confidence import ConfidenceTrigger

__all__ = ["calibrate_tau", "confidence_auroc", "held_out_frames", "resolve_tau", "score_frames", "tau_for_rate"]

# What the rollout's InstructorSource passes as the robot state (guides_pl.guidance.instructions).
ROLLOUT_STATE_KEYS = (schema.EEF_POS, schema.GRIPPER_QPOS)


def held_out_frames(paths: Sequence[str | Path], split: str = "valid", camera: str | None = "agentview",
                    stride: int = 1, max_frames: int | None = None) -> list[dict[str, Any]]:
    """Labeled frames of each file's held-out demos (`split="valid"`: `mask/valid`, else the
    last 20% of demos, as the Instructor's data module holds out) or of all demos (`"all"`).

    Each frame: `image` (H, W, 3) uint8 or None, `state` {eef_pos (3,), gripper_qpos (2,)},
    `task`, `next_action` and `condition` (the labels), `file`, `demo`, `t`. `max_frames` keeps an evenly spaced
    subset over all files."""
    if split not in ("valid", "all"):
        raise ValueError(f"split must be 'valid' or 'all', got {split!r}")
    _check_count("stride", stride)
    if max_frames is not None:
        _check_count("max_frames", max_frames)
    image_key = None if camera is None else f"{camera}{schema.IMAGE_SUFFIX}"
    frames: list[dict[str, Any]] = []
    for path in paths:
        if not Path(path).is_file():
            raise FileNotFoundError(f"{path}: no labeled HDF5 at this path")
        _check_labeled(path, image_key)
        demos = split_demos(path)[1] if split == "valid" else None
        if demos == []:
            raise ValueError(f"{path}: has a single demo, none to hold out; use split 'all'")
        for s in InstructionDataset(path, demos, image_key=image_key, stride=stride).samples:
            frames.append({"image": s["image"], "state": {k: s["state"][k] for k in ROLLOUT_STATE_KEYS if k in s["state"]},
                           "task": s["task"], "next_action": s["next_action"], "condition": s["condition"],
                           "file": str(path), "demo": s["demo"],
                           "t": s["t"]})
    if not frames:
        raise ValueError(f"no parsed labeled frames in {[str(p) for p in paths]} (split {split!r})")
    if max_frames is not None and len(frames) > max_frames:
        keep = np.linspace(0, len(frames) - 1, max_frames).round().astype(int)
        frames = [frames[i] for i in sorted(set(keep.tolist()))]
    return frames


def _check_labeled(path: str | Path, image_key: str | None) -> None:
    """`fit`'s validator on a labeled file (the state keys the Instructor reads, the camera, the
    labels) and the `parsed` flags `guides-pl label` writes: DatasetError naming file, demo, key."""
    from guides_pl.data.validate import DatasetError, open_readonly, validate_file

    meta = validate_file(path, obs_keys=list(ROLLOUT_STATE_KEYS), rgb_keys=[image_key] if image_key else [],
                         with_instructions=True)
    key = f"{schema.INSTRUCTIONS_GROUP}/{schema.KEY_PARSED}"
    with open_readonly(path) as f:
        for demo in meta.demos:
            g = f[schema.DATA_GROUP][demo]
            ds = g.get(key)
            n = g[schema.KEY_ACTIONS].shape[0]
            if not isinstance(ds, h5py.Dataset) or ds.shape != (n,) or ds.dtype.kind not in "biu":
                got = "missing" if ds is None else f"{type(ds).__name__} {getattr(ds, 'dtype', '')} {getattr(ds, 'shape', '')}"
                raise DatasetError(f"expected ({n},) flags as `guides-pl label` writes them, got {got}",
                                   file=path, demo=demo, key=key)


def _check_count(name: str, value: Any) -> None:
    """A whole number >= 1 (0 frames, a stride of 0 or empty batches gave a table of NaN)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a whole number >= 1, got {value!r}")


def score_frames(instructor: Any, frames: Sequence[dict[str, Any]], batch_size: int = 16) -> dict[str, np.ndarray]:
    """The Instructor's answers on `frames`: `confidence` (N,) float (NaN kept: the trigger fires
    on it), `correct` (N,) bool (phase verb of the answer = the label's), `parsed` (N,) bool."""
    _check_count("batch_size", batch_size)
    if not frames:
        raise ValueError("no frames to score")
    outs = instructor.generate([f["image"] for f in frames], [f["state"] for f in frames], [f["task"] for f in frames],
                               batch_size=batch_size)
    conf = np.array([math.nan if o.confidence is None else float(o.confidence) for o in outs], dtype=np.float64)
    correct = np.array([action_verb(o.next_action) is not None and action_verb(o.next_action) == action_verb(f["next_action"])
                        for o, f in zip(outs, frames, strict=True)], dtype=bool)
    return {"confidence": conf, "correct": correct, "parsed": np.array([bool(o.parsed) for o in outs], dtype=bool)}


def fired(confidence: np.ndarray, tau: float) -> np.ndarray:
    """(N,) bool: where the Reflector's own trigger fires at `tau`."""
    trigger = ConfidenceTrigger(tau)
    return np.array([trigger(c) for c in confidence.tolist()], dtype=bool)


def tau_for_rate(confidence: np.ndarray, rate: float) -> float:
    """The τ at which `Conf(a) < τ` (or NaN) holds for the share of answers nearest `rate`.

    With the confidences sorted (NaN first: they always fire), τ is the (round(rate·N)+1)-th
    value, so exactly round(rate·N) answers lie below it when there are no ties; rate 1 gives a
    τ just above the largest confidence (capped at 1)."""
    if not 0.0 <= rate <= 1.0:
        raise ValueError(f"a trigger rate must be in [0, 1], got {rate}")
    conf = np.asarray(confidence, dtype=np.float64)
    n_nan = int(np.isnan(conf).sum())
    vals = np.sort(conf[~np.isnan(conf)])
    k = int(round(rate * len(conf))) - n_nan  # answers with a number that must fire
    if len(vals) == 0 or k <= 0:
        return float(vals[0]) if len(vals) else 1.0
    if k >= len(vals):
        return float(min(1.0, np.nextafter(vals[-1], 2.0)))
    return float(vals[k])


def confidence_auroc(confidence: np.ndarray, correct: np.ndarray) -> float | None:
    """P(a right answer is more confident than a wrong one) (ties count half); None without both."""
    conf = np.nan_to_num(np.asarray(confidence, dtype=np.float64), nan=-1.0)  # NaN fires: least confident
    right, wrong = conf[correct], conf[~correct]
    if len(right) == 0 or len(wrong) == 0:
        return None
    greater = (right[:, None] > wrong[None, :]).sum() + 0.5 * (right[:, None] == wrong[None, :]).sum()
    return float(greater / (len(right) * len(wrong)))


def _acc(correct: np.ndarray) -> float | None:
    return float(correct.mean()) if len(correct) else None


def calibrate_tau(scores: dict[str, np.ndarray], rates: Sequence[float] = (0.1, 0.2, 0.3),
                  taus: Sequence[float] = ()) -> dict[str, Any]:
    """τ per target rate (and, for given `taus`, the rate they give), with the accuracy of the
    answers the trigger fires on vs the rest.

    Returns {"frames", "accuracy", "parsed", "confidence": {mean, min, quantiles}, "auroc",
    "thresholds": [{"target_rate" | None, "tau", "rate" (achieved on these frames), "fired",
    "accuracy_fired", "accuracy_kept"}]}."""
    conf, correct = scores["confidence"], scores["correct"]
    finite = conf[~np.isnan(conf)]
    rows = []
    for target, tau in [(float(r), tau_for_rate(conf, float(r))) for r in rates] + [(None, float(t)) for t in taus]:
        mask = fired(conf, tau)
        rows.append({"target_rate": target, "tau": tau, "rate": float(mask.mean()), "fired": int(mask.sum()),
                     "accuracy_fired": _acc(correct[mask]), "accuracy_kept": _acc(correct[~mask])})
    qs = (0.01, 0.05, 0.1, 0.25, 0.5, 0.75, 0.9)
    return {
        "frames": len(conf), "accuracy": _acc(correct), "parsed": float(scores["parsed"].mean()),
        "confidence": {"mean": float(finite.mean()) if len(finite) else None, "nan": int(np.isnan(conf).sum()),
                       "quantiles": {str(q): float(np.quantile(finite, q)) for q in qs} if len(finite) else {}},
        "auroc": confidence_auroc(conf, correct), "thresholds": rows,
    }


def format_calibration(result: dict[str, Any]) -> str:
    """The calibration as a few lines of text (what `guides-pl reflector calibrate` prints)."""
    def pct(x: float | None) -> str:
        return "n/a" if x is None else f"{100 * x:.1f}%"

    c = result["confidence"]
    lines = [f"frames {result['frames']}  accuracy (phase verb) {pct(result['accuracy'])}  parsed {pct(result['parsed'])}",
             "confidence quantiles  " + "  ".join(f"q{k} {v:.4f}" for k, v in c["quantiles"].items()),
             "AUROC of Conf(a) for a right answer: " + ("n/a" if result["auroc"] is None else f"{result['auroc']:.3f}"),
             "", f"{'target':>7} {'tau':>8} {'rate':>7} {'fired':>6} {'acc fired':>10} {'acc kept':>9}"]
    for r in result["thresholds"]:
        target = "—" if r["target_rate"] is None else f"{100 * r['target_rate']:.0f}%"
        lines.append(f"{target:>7} {r['tau']:>8.4f} {pct(r['rate']):>7} {r['fired']:>6} {pct(r['accuracy_fired']):>10} "
                     f"{pct(r['accuracy_kept']):>9}")
    return "\n".join(lines)


CALIBRATION_KEYS = {"quantile", "data", "split", "camera", "stride", "max_frames"}


def resolve_tau(spec: float | dict[str, Any], instructor: Any, source: str = "<reflector config>") -> tuple[float, dict[str, Any]]:
    """τ from a number (as is) or from `{"quantile": r, "data": [labeled HDF5, ...]}` (optional
    `split`, `camera`, `stride`, `max_frames` as in :func:`held_out_frames`): the τ at which the
    Reflector fires on a share r of `instructor`'s answers on those frames. Returns (τ, the
    calibration row: target/achieved rate, accuracy fired vs kept; {} for a number)."""
    if not isinstance(spec, dict):
        return float(spec), {}
    unknown = sorted(set(spec) - CALIBRATION_KEYS)
    if unknown or "quantile" not in spec or not spec.get("data"):
        raise ValueError(f"{source}: tau must be a number or {{quantile: r, data: [labeled .hdf5, ...]}} "
                         f"(optional {sorted(CALIBRATION_KEYS - {'quantile', 'data'})}); got {spec}")
    data = [spec["data"]] if isinstance(spec["data"], str | Path) else list(spec["data"])
    q = spec["quantile"]
    if isinstance(q, bool) or not isinstance(q, (int, float)) or not 0.0 <= q <= 1.0:
        raise ValueError(f"{source}: tau.quantile must be a number in [0, 1], got {q!r}")
    try:
        frames = held_out_frames(data, split=spec.get("split", "valid"), camera=spec.get("camera", "agentview"),
                                 stride=spec.get("stride", 1), max_frames=spec.get("max_frames"))
    except ValueError as err:
        raise ValueError(f"{source}: tau: {err}") from err
    result = calibrate_tau(score_frames(instructor, frames), rates=[float(q)])
    row = {**result["thresholds"][0], "frames": result["frames"], "auroc": result["auroc"]}
    return float(row["tau"]), row
