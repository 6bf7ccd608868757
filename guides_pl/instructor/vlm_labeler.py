"""The `vlm` labeler: the seed's stage-1 prompt (image + robot state + δM^t) sent to a VLM.

The backend is anything with `complete_many(messages, images) -> list[str | None]`: an
`OpenAIChatClient` (a vLLM / OpenAI-compatible server, bounded concurrency and retries) or a
local transformers model wrapped in `Instructor` (`Instructor.complete_many`). Answers go through
the shared parser; empty or garbage answers become `parsed=False` steps, which are counted and
stored as unparsed, never as labels. An optional re-ask retries unparsed steps once more.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from guides_pl.instructor.demo_io import DemoSteps
from guides_pl.instructor.labelers import Labeler
from guides_pl.instructor.parser import ParsedInstruction, parse_instruction
from guides_pl.instructor.prompt import build_messages


class ChatBackend(Protocol):
    def complete_many(
        self, messages: Sequence[list[dict[str, Any]]], images: Sequence[np.ndarray | None] | None = None
    ) -> list[str | None]: ...


class VLMLabeler(Labeler):
    """Label every `every`-th step with a VLM and hold the label until the next labeled step.

    Args:
        backend: the chat backend.
        name: labeler id stored in the HDF5 (include the model so re-runs resume correctly).
        every: query stride; 1 labels every step (the paper's setting).
        reask_unparsed: extra tries for steps whose answer did not parse.
        batch_size: queries handed to the backend at once (it bounds concurrency itself).
    """

    resumable = True

    def __init__(
        self,
        backend: ChatBackend,
        name: str = "vlm",
        every: int = 1,
        reask_unparsed: int = 1,
        batch_size: int = 64,
    ) -> None:
        self.backend = backend
        self.name = name
        self.every = max(1, int(every))
        self.reask_unparsed = max(0, int(reask_unparsed))
        self.batch_size = max(1, int(batch_size))

    def messages_for(self, demo: DemoSteps, steps: Sequence[int]) -> list[list[dict[str, Any]]]:
        motion = demo.motion()
        has_image = demo.images is not None
        return [
            build_messages(demo.task, demo.state(t), has_image=has_image, motion=motion.describe(t)) for t in steps
        ]

    def _query(self, demo: DemoSteps, steps: list[int]) -> list[ParsedInstruction]:
        msgs = self.messages_for(demo, steps)
        out: list[ParsedInstruction] = []
        for i in range(0, len(steps), self.batch_size):
            chunk = steps[i : i + self.batch_size]
            images = [demo.images[t] if demo.images is not None else None for t in chunk]
            answers = self.backend.complete_many(msgs[i : i + self.batch_size], images)
            out += [parse_instruction(a) for a in answers]
        return out

    def label_demo(self, demo: DemoSteps) -> list[ParsedInstruction]:
        n = len(demo)
        steps = list(range(0, n, self.every))
        results = dict(zip(steps, self._query(demo, steps), strict=True))
        for _ in range(self.reask_unparsed):
            bad = [t for t, r in results.items() if not r.parsed]
            if not bad:
                break
            for t, r in zip(bad, self._query(demo, bad), strict=True):
                if r.parsed:
                    results[t] = r
        labels: list[ParsedInstruction] = []
        for t in range(n):
            src = results[(t // self.every) * self.every]
            labels.append(src)
        return labels
