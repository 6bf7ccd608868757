"""The Instructor (paper, Methods): δM^t, stage-1 labelers, prompt/parser, stage-2 fine-tuning
(`InstructorModule`) and inference (`Instructor.generate`). Heavy modules load on first use."""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "MotionDeltas": "motion", "motion_deltas": "motion", "rotation_deltas": "motion",
    "ParsedInstruction": "parser", "parse_instruction": "parser",
    "build_messages": "prompt", "format_answer": "prompt",
    "Labeler": "labelers", "KinematicLabeler": "labelers", "action_verb": "labelers", "ACTION_VERBS": "labelers",
    "VLMLabeler": "vlm_labeler", "OpenAIChatClient": "guides_pl.openai_client",  # the shared client (bottom floor)
    "Instructor": "inference", "InstructorOutput": "inference",
    "InstructorModule": "module", "InstructorDataModule": "dataset", "InstructionDataset": "dataset",
    "build_tiny_vlm": "models", "build_tiny_tokenizer": "models", "load_vlm": "models",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        module = _EXPORTS[name]
        return getattr(importlib.import_module(module if "." in module else f"{__name__}.{module}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
