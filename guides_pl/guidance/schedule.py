"""The PAC-scaled fine-tune schedule E_η = |η| / |θ| · E (paper, "Guidance Awareness Training").

|η| counts the trainable guidance parameters (the AEM), |θ| all parameters of the base policy and E
is the base policy's training schedule in epochs (read from its checkpoint: `epochs_trained`).
Users may instead fix the schedule (`override`, e.g. the seed's 100 epochs), give it as a fraction
of E (`fraction`, e.g. 0.1), and clamp it (`min_epochs`, `max_epochs`). The result records how it
was obtained, so a run's log and checkpoint say exactly why it trained for that long.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Literal

ScheduleRule = Literal["pac", "fraction", "override"]


@dataclass(frozen=True)
class GuidanceSchedule:
    """A computed fine-tune schedule.

    Attributes:
        epochs: E_η after rounding and clamps: what the fine-tune trains for.
        raw_epochs: the unrounded, unclamped value of the rule (|η|/|θ|·E, fraction·E or override).
        rule: which rule produced it ("pac", "fraction" or "override").
        eta_params: |η|, trainable guidance parameters.
        theta_params: |θ|, base policy parameters.
        ratio: |η| / |θ|.
        base_epochs: E.
        clamped: "min", "max" or None, whichever clamp changed the value.
    """

    epochs: int
    raw_epochs: float
    rule: ScheduleRule
    eta_params: int
    theta_params: int
    ratio: float
    base_epochs: int | None
    min_epochs: int
    max_epochs: int | None
    fraction: float | None
    override: int | None
    clamped: str | None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GuidanceSchedule:
        try:
            return cls(**{k: d[k] for k in cls.__dataclass_fields__})
        except KeyError as err:
            raise ValueError(f"stored guidance schedule lacks field {err.args[0]!r}: {sorted(d)}") from err

    def describe(self) -> str:
        src = {
            "pac": f"|eta|/|theta| * E = {self.eta_params}/{self.theta_params} * {self.base_epochs} = {self.raw_epochs:.2f}",
            "fraction": f"fraction * E = {self.fraction} * {self.base_epochs} = {self.raw_epochs:.2f}",
            "override": f"fixed override {self.override}",
        }[self.rule]
        clamp = f", clamped to the {self.clamped} ({self.min_epochs if self.clamped == 'min' else self.max_epochs})" if self.clamped else ""
        return f"E_eta = {self.epochs} epochs ({src}{clamp}; |eta|/|theta| = {100 * self.ratio:.3f}%)"


def compute_schedule(
    eta_params: int,
    theta_params: int,
    base_epochs: int | None,
    *,
    override: int | None = None,
    fraction: float | None = None,
    min_epochs: int = 1,
    max_epochs: int | None = None,
) -> GuidanceSchedule:
    """E_η for a fine-tune.

    Precedence: `override` (a fixed number of epochs, not clamped: the user asked for exactly it),
    then `fraction` · E, then the PAC rule |η|/|θ| · E. Fractional epochs round up (a started
    epoch is a trained epoch), then `min_epochs` / `max_epochs` clamp.

    Raises:
        ValueError: on non-positive counts, or when E is needed but unknown.
    """
    if eta_params <= 0 or theta_params <= 0:
        raise ValueError(f"parameter counts must be positive: |eta|={eta_params}, |theta|={theta_params}")
    if min_epochs < 0 or (max_epochs is not None and max_epochs < min_epochs):
        raise ValueError(f"invalid clamps: min_epochs={min_epochs}, max_epochs={max_epochs}")
    ratio = eta_params / theta_params
    common = dict(
        eta_params=int(eta_params), theta_params=int(theta_params), ratio=ratio, base_epochs=base_epochs,
        min_epochs=min_epochs, max_epochs=max_epochs, fraction=fraction, override=override,
    )
    if override is not None:
        if override < 0:
            raise ValueError(f"schedule override must be >= 0 epochs, got {override}")
        return GuidanceSchedule(epochs=int(override), raw_epochs=float(override), rule="override", clamped=None, **common)
    if base_epochs is None or base_epochs <= 0:
        raise ValueError(
            "the PAC schedule needs the base schedule E: the checkpoint has no `epochs_trained`; "
            "pass schedule.base_epochs or schedule.override"
        )
    if fraction is not None:
        if not 0 < fraction <= 1:
            raise ValueError(f"schedule fraction must be in (0, 1], got {fraction}")
        raw, rule = fraction * base_epochs, "fraction"
    else:
        raw, rule = ratio * base_epochs, "pac"
    epochs = math.ceil(raw - 1e-9)
    clamped = None
    if epochs < min_epochs:
        epochs, clamped = min_epochs, "min"
    elif max_epochs is not None and epochs > max_epochs:
        epochs, clamped = max_epochs, "max"
    return GuidanceSchedule(epochs=epochs, raw_epochs=raw, rule=rule, clamped=clamped, **common)  # type: ignore[arg-type]
