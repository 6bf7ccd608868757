"""E_η = |η| / |θ| · E, with its clamps and overrides."""

from __future__ import annotations

import pytest

from guides_pl.guidance.schedule import GuidanceSchedule, compute_schedule


def test_pac_rule_rounds_up() -> None:
    s = compute_schedule(eta_params=160_000, theta_params=20_000_000, base_epochs=900)
    assert s.rule == "pac" and s.ratio == pytest.approx(0.008)
    assert s.raw_epochs == pytest.approx(7.2) and s.epochs == 8 and s.clamped is None
    exact = compute_schedule(eta_params=1, theta_params=100, base_epochs=900)
    assert exact.epochs == 9  # 9.000000000000002 in floating point is still 9


def test_clamps() -> None:
    low = compute_schedule(1_000, 1_000_000, 900, min_epochs=5)
    assert (low.raw_epochs, low.epochs, low.clamped) == (pytest.approx(0.9), 5, "min")
    high = compute_schedule(500_000, 1_000_000, 900, max_epochs=100)
    assert (high.epochs, high.clamped) == (100, "max")


def test_override_and_fraction() -> None:
    o = compute_schedule(1, 1_000, None, override=100, max_epochs=10)
    assert (o.rule, o.epochs, o.clamped) == ("override", 100, None)  # an explicit override is exact
    f = compute_schedule(1, 1_000, 900, fraction=0.1)
    assert (f.rule, f.epochs) == ("fraction", 90)
    both = compute_schedule(1, 1_000, 900, fraction=0.1, override=7)
    assert both.rule == "override" and both.epochs == 7


def test_errors_name_the_field() -> None:
    with pytest.raises(ValueError, match="epochs_trained"):
        compute_schedule(10, 1000, None)
    with pytest.raises(ValueError, match="fraction"):
        compute_schedule(10, 1000, 900, fraction=1.5)
    with pytest.raises(ValueError, match="positive"):
        compute_schedule(0, 1000, 900)
    with pytest.raises(ValueError, match="clamps"):
        compute_schedule(10, 1000, 900, min_epochs=10, max_epochs=5)


def test_round_trip_and_description() -> None:
    s = compute_schedule(2_000, 100_000, 300, min_epochs=2, max_epochs=50)
    assert GuidanceSchedule.from_dict(s.to_dict()) == s
    assert "2000/100000 * 300" in s.describe() and "E_eta = 6" in s.describe()
    with pytest.raises(ValueError, match="epochs"):
        GuidanceSchedule.from_dict({"rule": "pac"})
