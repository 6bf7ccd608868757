"""The experiment runner's rollout-policy builders: the method's guided policy (or GUIDES +
Reflector) with an experiment's diagnostics wrapped around its instruction source.

An arm's rollout options are the method's (`guides_pl.guidance.rollout_policy.from_spec`: source,
gate, ...; `reflector` for `guides_pl.reflector.rollout.from_spec`) plus the diagnostics, which
the method never sees:

* `corrupt_p`: each answer replaced by a wrong label with probability p (`corrupt.py`, the
  instruction-accuracy sweep);
* `rewrite`: `[[pattern, replacement], ...]` applied to every answer, after `corrupt_p`
  (`rewrite.py`);
* `record_oracle_agreement`, `agreement_every`: the expert oracle as a shadow labeler, every k-th
  step (`oracle_agreement.py`). An expert-oracle source always records its own agreement (a
  hindsight one, which is not the expert's, is shadowed by a look-ahead oracle when asked to).

`PolicySpec(entry=experiment_entry("guided"), ...)` (`entries.py`) names :func:`guided` (and
"reflective" :func:`reflective`) for a rollout worker, from this floor: the evaluation layer's
aliases stay the method's. The experiment's cached rollouts keep the alias ("guided",
"reflective") in their input digest.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

from guides_pl.experiments.diagnostics.corrupt import corrupt_source
from guides_pl.experiments.diagnostics.oracle_agreement import AgreementRecorder
from guides_pl.experiments.diagnostics.rewrite import rewrite_source
from guides_pl.guidance.instructions import InstructionSource
from guides_pl.guidance.oracle import ExpertOracle, build_expert_oracle
from guides_pl.guidance.rollout_policy import GuidedRolloutPolicy
from guides_pl.guidance.rollout_policy import from_spec as guided_from_spec


def diagnostics(field: str, dataset: str | Sequence[str] | None = None, seed: int = 0,
                oracle: Mapping[str, Any] | None = None, corrupt_p: float = 0.0,
                rewrite: Sequence[Sequence[str]] | Mapping[str, str] | None = None,
                record_oracle_agreement: bool = False,
                agreement_every: int = 1) -> Callable[[InstructionSource], InstructionSource]:
    """The wrapping of a built source, innermost first: corruption, rewriting, agreement recording.

    `field` is the checkpoint's instruction field; `dataset` the labeled demos (the corruption's
    vocabulary, the shadow oracle's labeler and style), `seed` the corruption's, `oracle` the
    expert oracle's options (`build_expert_oracle`)."""
    if int(agreement_every) < 1:
        raise ValueError(f"agreement_every must be >= 1, got {agreement_every}")

    def wrap(source: InstructionSource) -> InstructionSource:
        # A corrupted expert oracle still records the oracle's own label: the agreement rate is then
        # the instruction accuracy the sweep's x axis needs. A hindsight oracle is not the expert's:
        # the agreement is then measured by a look-ahead one, when asked for.
        shadow = source if isinstance(source, ExpertOracle) and not source.hindsight else None
        own = shadow is not None
        wrapped = corrupt_source(source, corrupt_p, dataset, seed)
        wrapped = rewrite_source(wrapped, rewrite)
        assert wrapped is not None
        if shadow is None and record_oracle_agreement:
            shadow = build_expert_oracle({**(oracle or {}), "hindsight": False}, field, dataset)
        if shadow is None and isinstance(wrapped, ExpertOracle):  # a bare hindsight source: its own labels
            shadow, own = wrapped, True
        return AgreementRecorder(wrapped, shadow, agreement_every, own=own) if shadow is not None else wrapped

    return wrap


def _wrap(policy: GuidedRolloutPolicy, options: Mapping[str, Any], **diag: Any) -> None:
    policy.wrap_source(diagnostics(policy.model.instruction_field, dataset=options.get("dataset"),
                                   seed=int(options.get("seed", 0)), oracle=options.get("oracle"), **diag))


def guided(checkpoint: str | None, corrupt_p: float = 0.0,
           rewrite: Sequence[Sequence[str]] | Mapping[str, str] | None = None,
           record_oracle_agreement: bool = False, agreement_every: int = 1, **options: Any) -> GuidedRolloutPolicy:
    """Builder for an experiment's guided arm: `options` are the method's
    (`guides_pl.guidance.rollout_policy.from_spec`), the rest the diagnostics (module docstring)."""
    policy = guided_from_spec(checkpoint, **options)
    _wrap(policy, options, corrupt_p=corrupt_p, rewrite=rewrite, record_oracle_agreement=record_oracle_agreement,
          agreement_every=agreement_every)
    return policy


def reflective(checkpoint: str | None, reflector: Mapping[str, Any] | str, corrupt_p: float = 0.0,
               rewrite: Sequence[Sequence[str]] | Mapping[str, str] | None = None,
               record_oracle_agreement: bool = False, agreement_every: int = 1, **options: Any) -> Any:
    """Builder for an experiment's GUIDES + Reflector arm: the Reflector refines the Instructor's
    answers (`guides_pl.reflector.rollout.from_spec`), the diagnostics wrap the refined source."""
    from guides_pl.reflector.rollout import from_spec as reflective_from_spec

    policy = reflective_from_spec(checkpoint, reflector, **options)
    _wrap(policy.guided, options, corrupt_p=corrupt_p, rewrite=rewrite,
          record_oracle_agreement=record_oracle_agreement, agreement_every=agreement_every)
    return policy
