"""Comparing outputs with a golden file written on another machine.

float32 matrix kernels differ in their last bits between CPUs (MKL's AVX2 and AVX-512 paths sum
in another order: 1e-7 on these actions), so a golden file is matched to float32 rounding, never
more loosely; comparisons between two results of the same run stay bit-exact (`torch.equal`)."""

from __future__ import annotations

import torch

RTOL, ATOL = 1e-5, 1e-6


def assert_matches_golden(got: torch.Tensor, want: torch.Tensor, what: str = "actions") -> None:
    """`got` equals the golden `want` up to float32 rounding (same shape and dtype)."""
    torch.testing.assert_close(got, want, rtol=RTOL, atol=ATOL, msg=lambda m: f"{what} differ from the golden file: {m}")


def matches_golden(got: object, want: object) -> bool:
    """Nested JSON-like values equal, floats to float32 rounding (`RTOL`, `ATOL`), all else exactly."""
    if isinstance(want, float) and isinstance(got, (int, float)) and not isinstance(got, bool):
        return abs(got - want) <= ATOL + RTOL * abs(want)
    if isinstance(want, dict):
        return isinstance(got, dict) and got.keys() == want.keys() and all(matches_golden(got[k], want[k]) for k in want)
    if isinstance(want, (list, tuple)):
        return (isinstance(got, (list, tuple)) and len(got) == len(want)
                and all(matches_golden(g, w) for g, w in zip(got, want, strict=True)))
    return got == want
