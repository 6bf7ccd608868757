"""Exact snapshot / restore of a robosuite env: all of MuJoCo's `mjData` plus robosuite's Python state.

A look-ahead (the expert oracle runs the scripted expert k steps from the live state, then puts the
world back) must leave the episode exactly as it found it, so that the step after the restore is
bitwise the step it would have been. MuJoCo's part is one `mj_copyData` (qpos/qvel/act, the
solver's warm start, derived kinematics, contacts: everything). robosuite keeps more state in
Python: `timestep` / `cur_time`, the OSC controller's goals and interpolators, the gripper model's
command ramp (`current_action`), the robot's action / pose buffers, each observable's sample timer
and last value, the observation cache, RNGs. There is no list of those to keep in sync with
robosuite versions: :func:`snapshot` walks every object of a robosuite (or guides_pl) class
reachable from the env and keeps every plain value it holds (arrays, numbers, strings, containers
of them, RNG states), with the original objects, so :func:`restore` puts back contents *and*
identities (an array two objects share stays shared). `fingerprint` hashes the same state; a
restore is checked against the fingerprint taken at snapshot time.

Cameras: :func:`cameras_off` disables the image observables for the look-ahead (rendering was 5x
the cost of the look-ahead's physics in the pilot of issue #17); the restore re-enables them.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import random
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from guides_pl.envs.factory import RobosuiteEnv

_LEAF_SCALARS = (int, float, complex, bool, str, bytes, type(None), np.generic)
# robosuite classes that are not Python-side episode state: the simulator (copied as mjData) and
# render contexts (GL handles).
_SKIP_CLASSES = ("MjSim", "MjModel", "MjData", "MjRenderContext", "MjRenderContextOffscreen", "MjRenderContextWindow")
_DESCEND_MODULES = ("robosuite.", "guides_pl.")


def _is_leaf(value: Any) -> bool:
    """Plain data: scalars, arrays, RNGs, and lists / tuples / dicts / sets of plain data."""
    if isinstance(value, (*_LEAF_SCALARS, np.ndarray, np.random.Generator, np.random.RandomState)):
        return True
    if isinstance(value, (list, tuple, set, frozenset)):
        return all(_is_leaf(v) for v in value)
    if isinstance(value, dict):
        return all(_is_leaf(v) for v in value.values())
    return False


def _descend(value: Any) -> bool:
    cls = type(value)
    return (cls.__module__ or "").startswith(_DESCEND_MODULES) and cls.__name__ not in _SKIP_CLASSES \
        and hasattr(value, "__dict__")


# A memo is (original object, saved contents); restoring writes the contents back into the original.
def _capture(value: Any) -> tuple[Any, Any]:
    if isinstance(value, np.ndarray):
        return value, value.copy()
    if isinstance(value, np.random.Generator):
        return value, value.bit_generator.state
    if isinstance(value, np.random.RandomState):
        return value, value.get_state()
    if isinstance(value, list):
        return value, [_capture(v) for v in value]
    if isinstance(value, dict):
        return value, [(k, _capture(v)) for k, v in value.items()]
    if isinstance(value, set):
        return value, set(value)  # sets hold immutables only
    if isinstance(value, tuple):
        return value, tuple(_capture(v) for v in value)
    return value, None


def _put_back(memo: tuple[Any, Any]) -> Any:
    orig, saved = memo
    if isinstance(orig, np.ndarray):
        if orig.flags.writeable:
            orig[...] = saved
        return orig
    if isinstance(orig, np.random.Generator):
        orig.bit_generator.state = saved
        return orig
    if isinstance(orig, np.random.RandomState):
        orig.set_state(saved)
        return orig
    if isinstance(orig, list):
        orig[:] = [_put_back(m) for m in saved]
        return orig
    if isinstance(orig, dict):
        orig.clear()
        orig.update((k, _put_back(m)) for k, m in saved)
        return orig
    if isinstance(orig, set):
        orig.clear()
        orig.update(saved)
        return orig
    if isinstance(orig, tuple):
        for m in saved:  # a tuple's arrays / lists are mutable even if the tuple is not
            _put_back(m)
        return orig
    return orig


def _digest(h: Any, value: Any) -> None:
    if isinstance(value, np.ndarray):
        h.update(f"{value.dtype}{value.shape}".encode())
        h.update(np.ascontiguousarray(value).tobytes())
    elif isinstance(value, np.random.Generator):
        h.update(repr(value.bit_generator.state).encode())
    elif isinstance(value, np.random.RandomState):
        _digest(h, value.get_state()[1])
        h.update(repr(value.get_state()[2:]).encode())
    elif isinstance(value, (list, tuple)):
        h.update(f"[{len(value)}".encode())
        for v in value:
            _digest(h, v)
    elif isinstance(value, dict):
        h.update(f"{{{len(value)}".encode())
        for k, v in value.items():
            h.update(repr(k).encode())
            _digest(h, v)
    elif isinstance(value, (set, frozenset)):
        h.update(repr(sorted(map(repr, value))).encode())
    else:
        h.update(repr(value).encode())


def _python_state(root: Any, objects: list[Any] | None = None) -> list[tuple[Any, str | Any, bool]]:
    """(owner, attribute name or container key, is_attribute) of every plain value reachable from
    `root` through robosuite / guides_pl objects, in a deterministic order (`objects` collects the
    objects walked)."""
    out: list[tuple[Any, Any, bool]] = []
    seen: set[int] = set()
    stack: list[Any] = [root]
    while stack:
        obj = stack.pop()
        if id(obj) in seen:
            continue
        seen.add(id(obj))
        items: list[tuple[Any, Any, bool]] = []
        if isinstance(obj, dict):
            items = [(k, v, False) for k, v in obj.items()]
        elif isinstance(obj, (list, tuple)):
            items = [(i, v, False) for i, v in enumerate(obj)]
        else:
            items = [(k, v, True) for k, v in sorted(vars(obj).items())]
            if objects is not None:
                objects.append(obj)
        for key, value, is_attr in items:
            if _is_leaf(value):
                if is_attr or not isinstance(obj, tuple):
                    out.append((obj, key, is_attr))
            elif _descend(value) or (isinstance(value, (dict, list, tuple)) and not isinstance(value, str)):
                stack.append(value)
    return out


# efc_AR*: the constraint-space inverse inertia, left uninitialised unless a solver needs it
# (its values differ between twin envs and between copies): not state.
_SCRATCH = ("efc_AR",)


def _mjdata_arrays(data: Any) -> Iterator[tuple[str, np.ndarray]]:
    for name in sorted(dir(type(data))):
        if name.startswith("_") or name.startswith(_SCRATCH):
            continue
        try:
            value = getattr(data, name)
        except Exception:  # noqa: BLE001 - some accessors need arguments or are not data
            continue
        if isinstance(value, np.ndarray) and value.dtype != object:
            yield name, value


def _raw_data(env: RobosuiteEnv) -> Any:
    return env.env.sim.data._data


def state_digests(env: RobosuiteEnv) -> dict[str, str]:
    """SHA-256 per piece of the env's state: each numeric array of `mjData` that MuJoCo's own copy
    carries ("mjData.qpos", ...),
    each plain value of robosuite's Python objects ("Observable.robot0_eef_pos._time_since_last_sample"
    style names, numbered when repeated), the global numpy / random RNGs."""
    out: dict[str, str] = {}

    def put(name: str, value: Any) -> None:
        h = hashlib.sha256()
        _digest(h, value)
        n, i = name, 1
        while n in out:
            i += 1
            n = f"{name}#{i}"
        out[n] = h.hexdigest()

    raw = _raw_data(env)
    carried = dict(_mjdata_arrays(copy.copy(raw)))
    for name, arr in _mjdata_arrays(raw):
        # arena scratch that MuJoCo's own copy leaves out (efc_AR_* when unused) is not state
        if name in carried and carried[name].shape == arr.shape and np.array_equal(carried[name], arr, equal_nan=True):
            put(f"mjData.{name}", arr)
    for owner, key, is_attr in _python_state(env):
        label = getattr(owner, "name", None) if not isinstance(owner, (dict, list)) else None
        put(f"{type(owner).__name__}{'.' + str(label) if isinstance(label, str) else ''}.{key}",
            getattr(owner, key) if is_attr else owner[key])
    put("numpy.random", np.random.get_state())
    put("random", random.getstate())
    return out


def fingerprint(env: RobosuiteEnv) -> str:
    """One SHA-256 over :func:`state_digests`: equal fingerprints, bitwise equal state."""
    return _combine(state_digests(env))


def _combine(digests: dict[str, str]) -> str:
    h = hashlib.sha256()
    for name, d in digests.items():
        h.update(name.encode() + d.encode())
    return h.hexdigest()


@dataclass
class EnvSnapshot:
    """What :func:`restore` needs: a copy of mjData, the memos of robosuite's Python state, the
    global RNG states, and (with `check`) the fingerprint to verify against."""

    data: Any
    python: list[tuple[Any, Any, bool, tuple[Any, Any]]]
    np_random: Any
    py_random: Any
    fingerprint: str | None
    digests: dict[str, str] | None = None
    attributes: list[tuple[Any, frozenset[str]]] | None = None


def snapshot(env: RobosuiteEnv, check: bool = True) -> EnvSnapshot:
    """Save the env's whole state (`check`: also its fingerprint, for :func:`restore` to verify)."""
    data = copy.copy(_raw_data(env))  # mj_copyData: every buffer, derived quantities included
    objects: list[Any] = []
    python = [(owner, key, is_attr, _capture(getattr(owner, key) if is_attr else owner[key]))
              for owner, key, is_attr in _python_state(env, objects)]
    digests = state_digests(env) if check else None
    return EnvSnapshot(data, python, np.random.get_state(), random.getstate(),
                       _combine(digests) if digests is not None else None, digests,
                       [(o, frozenset(vars(o))) for o in objects])


def restore(env: RobosuiteEnv, snap: EnvSnapshot) -> None:
    """Put the env back exactly as it was at `snap`; raises RuntimeError when the state after the
    restore differs from the snapshot's fingerprint (a Python-side value the walk cannot reach)."""
    # robosuite reaches MuJoCo's data only through `sim.data._data` (no cached array views: the
    # restore check below and tests/test_expert_oracle.py would see them), so the restored state
    # is a fresh copy swapped in; the Python bindings have no copy-into (mj_copyData).
    env.env.sim.data._data = copy.copy(snap.data)
    for obj, names in snap.attributes or ():
        for extra in set(vars(obj)) - names:  # created during the look-ahead (e.g. a first run's buffers)
            delattr(obj, extra)
    for owner, key, is_attr, memo in snap.python:
        value = _put_back(memo)
        if is_attr:
            setattr(owner, key, value)
        else:
            owner[key] = value
    np.random.set_state(snap.np_random)
    random.setstate(snap.py_random)
    if snap.digests is not None:
        now = state_digests(env)
        # an mjData array missing on one side was scratch there (not carried by MuJoCo's copy)
        keys = {k for k in {*now, *snap.digests} if not k.startswith("mjData.") or (k in now and k in snap.digests)}
        diff = sorted(k for k in keys if now.get(k) != snap.digests.get(k))
        if diff:
            raise RuntimeError(f"{env.env_name}: the env state after restore differs from the snapshot in "
                               f"{len(diff)} values: {', '.join(diff[:12])}")


@contextlib.contextmanager
def cameras_off(env: RobosuiteEnv) -> Iterator[None]:
    """Disable the image observables (no rendering while stepping) and re-enable them after.

    The observables' timers change meanwhile: use inside a snapshot / restore pair."""
    observables = getattr(env.env, "_observables", {}) or {}
    off = [o for o in observables.values() if getattr(o, "modality", "") == "image" and o.is_enabled()]
    for o in off:
        o._enabled = False  # not set_enabled(): that resets the observable's value and delay
    try:
        yield
    finally:
        for o in off:
            o._enabled = True
