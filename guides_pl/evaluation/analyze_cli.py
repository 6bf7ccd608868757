"""`guides-pl analyze`: the command `guides_pl.cli` registers here; the analyses themselves
(t-SNE of guidance embeddings) live with the guidance layer, `guides_pl.guidance.analyze_cli`."""

from __future__ import annotations


def main(argv: list[str] | None = None) -> int:
    from guides_pl.guidance.analyze_cli import main as analyze_main

    return int(analyze_main(argv) or 0)
