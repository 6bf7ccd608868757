"""The Instructor prompt 𝒫^t_str, shared by labeling, fine-tuning and inference (paper, Methods).

One builder produces chat messages in the content-part form that Hugging Face processors'
`apply_chat_template` and OpenAI-compatible servers both understand:
`[{"role": "user", "content": [{"type": "text", ...}, {"type": "image"}, ...]}]`.
Stage 1 (labeling) adds the ground-truth motion δM^t; training and inference never do. The
Reflector's retrieved examples go after the seed's "Here are some examples ..." sentence.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from guides_pl.data import schema

SYSTEM_INSTRUCTION = (
    "You are a helpful robot assistant. Based on the inputs, generate a two-part response describing "
    "the current situation and the best next action.\n"
    "1. Condition: Analyze the image and robot state to concisely describe only the key observations "
    "critical to task execution or potential hazards.\n"
    "2. Next Action: State the immediate next action the robot should perform."
)
OUTPUT_FORMAT = "Answer in exactly this format:\nCondition: <one sentence>\nNext Action: <one sentence>"
EXAMPLES_SENTENCE = (
    "Here are some examples to help you decide. Now, re-evaluate and provide the best next action."
)
MOTION_INSTRUCTION = (
    "Ground-Truth Motion of the end-effector over the next step (world frame): {motion}\n"
    "Write a Next Action that describes exactly this motion in task terms (for example, upward "
    "motion while holding the object is lifting it)."
)
# Open-gripper width above which the state text says "open" (Panda fully open ≈ 0.08 m).
OPEN_WIDTH = 0.06


def format_state(state: Mapping[str, np.ndarray]) -> str:
    """The Robot State line: EEF position and gripper state (what the paper's prompt shows).

    Args:
        state: obs dict with at least `robot0_eef_pos` (3,) and `robot0_gripper_qpos` (2,).
    """
    if schema.EEF_POS not in state:
        raise KeyError(f"robot state lacks {schema.EEF_POS!r} (has {sorted(state)})")
    x, y, z = (float(v) for v in np.asarray(state[schema.EEF_POS]).reshape(-1)[:3])
    text = f"EEF position x {x:.2f}, y {y:.2f}, z {z:.2f}"
    if schema.GRIPPER_QPOS in state:
        q = np.asarray(state[schema.GRIPPER_QPOS], dtype=np.float64).reshape(-1)
        width = abs(q[0] - q[1]) if q.size >= 2 else abs(q[0])
        text += f"; gripper {'open' if width > OPEN_WIDTH else 'closed'} (width {width:.2f})"
    return text + "."


PROMPT_STYLES = ("full", "compact")


def build_prompt_text(
    task: str,
    state: Mapping[str, np.ndarray],
    motion: str | None = None,
    extra_context: str | None = None,
    style: str = "full",
) -> tuple[str, str]:
    """The two text parts around the image: (before image, after image).

    `style="compact"` drops the constant system instruction and format lines (a model fine-tuned
    on the format does not need them, and they are ~60% of the tokens the tiny CPU model reads);
    a saved Instructor records its style so inference uses the prompt it was trained on."""
    if style not in PROMPT_STYLES:
        raise ValueError(f"prompt style must be one of {PROMPT_STYLES}, got {style!r}")
    before = f"Task: {task}\nRGB Observation:"
    after = [f"Robot State: {format_state(state)}"]
    if style == "full":
        after += ["", SYSTEM_INSTRUCTION]
    if motion is not None:
        after += ["", MOTION_INSTRUCTION.format(motion=motion)]
    if extra_context:
        after += ["", EXAMPLES_SENTENCE, extra_context.strip()]
    if style == "full":
        after += ["", OUTPUT_FORMAT]
    return before, "\n".join(after)


def build_messages(
    task: str,
    state: Mapping[str, np.ndarray],
    has_image: bool = True,
    motion: str | None = None,
    extra_context: str | None = None,
    style: str = "full",
) -> list[dict[str, Any]]:
    """Chat messages for one query; the image part is a placeholder `{"type": "image"}` that the
    backend fills (processor pixel values, or a data URL for an HTTP endpoint)."""
    before, after = build_prompt_text(task, state, motion=motion, extra_context=extra_context, style=style)
    if has_image:
        content: list[dict[str, Any]] = [
            {"type": "text", "text": before},
            {"type": "image"},
            {"type": "text", "text": "\n" + after},
        ]
    else:
        content = [{"type": "text", "text": before + " (none)\n" + after}]
    return [{"role": "user", "content": content}]


def format_examples_text(pairs: Sequence[tuple[str, str]]) -> str:
    """The retrieved-examples context, one line per (condition, action) pair, in the seed's
    wording; the Reflector's re-prompt and retrieval-augmented fine-tuning both use it, so the
    Instructor is trained on exactly the text it reads at inference."""
    return "\n".join(
        f"Retrieved Example {i}: (Condition: {c.strip().rstrip('.')}. Action: {a.strip().rstrip('.')}.)"
        for i, (c, a) in enumerate(pairs, 1)
    )


def format_answer(condition: str, next_action: str) -> str:
    """The target text the Instructor is trained to produce."""
    return f"Condition: {condition.strip()}\nNext Action: {next_action.strip()}"


def prompt_as_text(messages: list[dict[str, Any]], image_marker: str = "<image>") -> str:
    """Flatten messages to plain text (for cache keys, logs and text-only backends)."""
    parts: list[str] = []
    for m in messages:
        for c in m["content"] if isinstance(m["content"], list) else [{"type": "text", "text": m["content"]}]:
            parts.append(image_marker if c.get("type") in ("image", "image_url") else c.get("text", ""))
    return "".join(parts)
