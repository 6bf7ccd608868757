"""The golden-file comparison allows float32 rounding and nothing more."""

from __future__ import annotations

import pytest
import torch
from golden_match import assert_matches_golden, matches_golden


def test_rounding_passes_and_a_real_difference_fails() -> None:
    want = torch.tensor([[-9.6702e-03, -6.6247e-04, 0.99992]])
    assert_matches_golden(want + 1e-7, want)
    with pytest.raises(AssertionError, match="differ from the golden file"):
        assert_matches_golden(want + 1e-4, want)
    with pytest.raises(AssertionError):
        assert_matches_golden(want.double(), want)  # dtype is part of the file


def test_nested_values_compare_floats_loosely_and_all_else_exactly() -> None:
    want = {"mean_similarity": 0.9988959615047162, "steps": [{"label": "Lift the cube.", "q": 3}], "ok": True}
    assert matches_golden({**want, "mean_similarity": 0.9988959523347708}, want)
    assert not matches_golden({**want, "mean_similarity": 0.9988}, want)
    assert not matches_golden({**want, "steps": [{"label": "Lift the can.", "q": 3}]}, want)
    assert not matches_golden({**want, "steps": [{"label": "Lift the cube.", "q": 4}]}, want)
    assert not matches_golden({k: v for k, v in want.items() if k != "ok"}, want)
