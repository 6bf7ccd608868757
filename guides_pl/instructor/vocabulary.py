"""The Instructor's text path, checked: every training label must come back out of the tokenizer.

The tiny offline Instructor has a word-level tokenizer: a word outside its vocabulary becomes
`<unk>` and decodes to nothing, so a label such as "Approach the cube with the gripper open,
moving forward and left." would train the model to say "... open, and." and no metric that
compares phase verbs only would notice. These functions are the invariant `fit` enforces:

* :func:`labels_corpus` — the label and task texts of labeled HDF5s (the tiny vocabulary's source
  with `vocab_from`);
* :func:`unsaid_words` — the words of a prompt text (a task description) the tokenizer lacks;
* :func:`round_trip` — what (Condition, Next Action) the Instructor's own decode-and-parse path
  returns for a training answer;
* :func:`check_round_trip` — raises :class:`LabelVocabularyError` (one line naming the file, the
  label and the lost word) when any training label does not come back unchanged, or when it
  does not fit the generation budget.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from guides_pl.instructor.parser import parse_instruction


class LabelVocabularyError(ValueError):
    """A training label the Instructor's tokenizer cannot reproduce exactly (an input error)."""


def labels_corpus(paths: Iterable[str | Path]) -> list[str]:
    """Per file of `paths`: its task description (the prompt's words), then the distinct Condition
    and Next Action texts of its labeled demos, sorted."""
    import h5py

    from guides_pl.instructor.demo_io import demo_names, env_name_and_task, read_labels

    texts: list[str] = []
    for p in paths:
        with h5py.File(p, "r") as f:
            names = demo_names(f)
            texts.append(env_name_and_task(f)[1])
        seen: set[str] = set()
        for n in names:
            lab = read_labels(p, n)
            if lab is not None:
                seen |= set(lab[0]) | set(lab[1])
        texts += sorted(seen)
    return texts


def round_trip(tokenizer: Any, answer: str) -> tuple[str, str, int]:
    """(condition, next_action, n_tokens) after `answer` is encoded and decoded the way the
    Instructor's `generate` decodes its output (`skip_special_tokens=True`), then parsed."""
    text, n_tokens = _decoded(tokenizer, answer)
    back = parse_instruction(text)
    return back.condition, back.next_action, n_tokens


def unsaid_words(tokenizer: Any, text: str) -> list[str]:
    """Words of `text` that do not come back out of `tokenizer` (empty when it round-trips)."""
    back, _ = _decoded(tokenizer, text)
    return [] if back == text else _lost_words(tokenizer, text, back)


def _decoded(tokenizer: Any, text: str) -> tuple[str, int]:
    """`text` encoded and decoded as `generate` decodes (`skip_special_tokens=True`), and its token count."""
    ids = tokenizer(text, add_special_tokens=False).input_ids
    return tokenizer.decode(ids, skip_special_tokens=True), len(ids)


def _lost_words(tokenizer: Any, text: str, back: str) -> list[str]:
    """Words of `text` missing from `back` (the unknown ones of a word-level vocabulary first)."""
    unk = getattr(tokenizer, "unk_token", None)
    lost = []
    if unk is not None:
        for word in text.replace(",", " ").replace(".", " ").split():
            if unk in tokenizer.tokenize(word):
                lost.append(word)
    if not lost:
        have = set(back.split())
        lost = [w for w in text.split() if w not in have]
    return lost


def check_round_trip(tokenizer: Any, answers_by_file: Mapping[str, Sequence[str]],
                     max_new_tokens: int | None = None) -> int:
    """Every training answer of every file must parse back to its own (Condition, Next Action).

    Args:
        tokenizer: the Instructor's tokenizer (a `PreTrainedTokenizer[Fast]`).
        answers_by_file: file -> the exact answer texts the model is trained to produce.
        max_new_tokens: the generation budget; an answer longer than it (+1 for the end token)
            could never be generated whole.

    Returns:
        the number of distinct answers checked.

    Raises:
        LabelVocabularyError: one line naming the first file, label and lost word.
    """
    n = 0
    for path, answers in answers_by_file.items():
        for answer in sorted(set(answers)):
            n += 1
            want = parse_instruction(answer)
            cond, action, n_tok = round_trip(tokenizer, answer)
            for field, got, exp in (("Next Action", action, want.next_action), ("Condition", cond, want.condition)):
                if got != exp:
                    lost = _lost_words(tokenizer, exp, got)
                    word = f"; the word {lost[0]!r} is not in its vocabulary" if lost else ""
                    raise LabelVocabularyError(
                        f"{path}: the Instructor's tokenizer cannot reproduce the {field} label {exp!r} "
                        f"(it comes back as {got!r}{word}); build the tiny vocabulary from the training "
                        "files (model.init_args.vocab_from: null) or use a tokenizer that knows the word")
            if max_new_tokens is not None and n_tok + 1 > max_new_tokens:
                raise LabelVocabularyError(
                    f"{path}: the label {answer!r} is {n_tok} tokens (+1 end token) but max_new_tokens is "
                    f"{max_new_tokens}: the Instructor could never say it whole; raise model.init_args.max_new_tokens")
    return n


def answers_by_file(datasets: Iterable[Any]) -> dict[str, list[str]]:
    """file -> training answers, from `InstructionDataset`s (their `path` and `samples`)."""
    out: dict[str, list[str]] = {}
    for ds in datasets:
        out.setdefault(str(ds.path), []).extend(s["answer"] for s in ds.samples)
    return out
