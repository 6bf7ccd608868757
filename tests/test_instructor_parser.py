"""Prompt builder and answer parser shared by labeling, training and inference."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from guides_pl.instructor.parser import ParsedInstruction, next_action_span, parse_instruction
from guides_pl.instructor.prompt import (
    EXAMPLES_SENTENCE,
    SYSTEM_INSTRUCTION,
    build_messages,
    format_answer,
    prompt_as_text,
)

STATE = {"robot0_eef_pos": np.array([0.1, -0.02, 1.01]), "robot0_gripper_qpos": np.array([0.04, -0.04])}


@settings(max_examples=300, deadline=None)
@given(st.text())
def test_parser_survives_any_text(text: str) -> None:
    p = parse_instruction(text)
    assert isinstance(p, ParsedInstruction)
    assert p.raw == text
    if p.parsed:
        assert p.condition and p.next_action


@settings(max_examples=100, deadline=None)
@given(st.one_of(st.none(), st.integers(), st.binary(), st.lists(st.text())))
def test_parser_survives_non_strings(obj: object) -> None:
    p = parse_instruction(obj)
    assert not p.parsed and p.next_action == ""


@settings(max_examples=200, deadline=None)
@given(
    cond=st.text(alphabet=st.characters(blacklist_categories=("Cc", "Cs")), min_size=1).filter(lambda s: s.strip()),
    act=st.text(alphabet=st.characters(blacklist_categories=("Cc", "Cs", "Zl", "Zp")), min_size=1).filter(lambda s: s.strip()),
)
def test_round_trip_of_formatted_answers(cond: str, act: str) -> None:
    cond = cond.replace("Next Action", "").replace("next action", "")
    if not cond.strip("*_`\"' \t\n") or not act.strip("*_`\"' \t"):
        return
    p = parse_instruction(format_answer(cond, act))
    assert p.parsed
    assert " ".join(act.split()).strip("*_`\"' \t").startswith(p.next_action[:10].strip("*_`\"' \t"))


def test_parser_variants() -> None:
    md = "Let me think: the cube is below.\n1. **Condition:** The gripper is open.\n2. **Next Action:** Lower the gripper."
    p = parse_instruction(md)
    assert p.parsed and p.condition == "The gripper is open." and p.next_action == "Lower the gripper."
    assert p.chain_of_thought.startswith("Let me think")
    looped = "Condition: open.\nNext Action: Lift the cube.\nNext Action: Lift the cube again."
    assert parse_instruction(looped).next_action == "Lift the cube."
    inline = "condition - gripper closed next action: lift"
    assert parse_instruction(inline).next_action == "lift"
    for bad in ["", "   ", "Condition: only a condition", "Next Action:", "garbage ☃ \x00"]:
        assert not parse_instruction(bad).parsed
    text = "Condition: a\nNext Action: Lift it.\nmore"
    s, e = next_action_span(text)
    assert text[s:e] == "Lift it."


def test_prompt_has_the_seed_sections_and_image_slot() -> None:
    msgs = build_messages("Lift the cube.", STATE)
    content = msgs[0]["content"]
    assert [c["type"] for c in content] == ["text", "image", "text"]
    text = prompt_as_text(msgs)
    assert "Task: Lift the cube.\nRGB Observation:<image>" in text
    assert "Robot State: EEF position x 0.10, y -0.02, z 1.01; gripper open (width 0.08)." in text
    assert SYSTEM_INSTRUCTION in text and "Condition:" in text and "Next Action:" in text
    assert "Ground-Truth Motion" not in text  # stage 2 / inference never sees δM^t


def test_stage1_motion_and_reflector_context_placement() -> None:
    text = prompt_as_text(build_messages("Lift", STATE, motion="dz +0.0100", extra_context="Example 1: ..."))
    assert "Ground-Truth Motion" in text and "dz +0.0100" in text
    i = text.index(EXAMPLES_SENTENCE)
    assert text.index("Example 1: ...") > i  # examples go after the seed's sentence
    compact = prompt_as_text(build_messages("Lift", STATE, has_image=False, style="compact"))
    assert SYSTEM_INSTRUCTION not in compact and "Robot State:" in compact and "<image>" not in compact
