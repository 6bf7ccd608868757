"""t-SNE of the guidance embeddings g_t = ψ_η(task, instruction), colored by task and by verb.

g_t depends only on the two texts, so the points are the distinct (task description, instruction)
pairs of the given labeled datasets, each drawn with a size that grows with how many frames carry
it. Colors: the task, and the instruction's phase verb (`guides_pl.instructor.labelers.action_verb`).
"""

from __future__ import annotations

import json
import os
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch

from guides_pl.data import schema
from guides_pl.instructor.labelers import action_verb


def read_pairs(paths: Sequence[str | Path], field: str = schema.KEY_NEXT_ACTION) -> Counter[tuple[str, str]]:
    """(task description, instruction) → number of frames, over every demo of the files."""
    pairs: Counter[tuple[str, str]] = Counter()
    for path in paths:
        with h5py.File(path, "r") as f:
            data = f[schema.DATA_GROUP]
            task = data.attrs.get(schema.ATTR_TASK_DESCRIPTION, "")
            task = task.decode() if isinstance(task, bytes) else str(task)
            labeled = [d for d in data if schema.INSTRUCTIONS_GROUP in data[d]]
            if not labeled:
                raise ValueError(f"{path}: no demo has 'instructions/{field}' (run `guides-pl label --data {path}`)")
            for demo in labeled:
                for s in data[demo][schema.INSTRUCTIONS_GROUP][field][()]:
                    text = s.decode() if isinstance(s, bytes) else str(s)
                    if text:
                        pairs[(task, text)] += 1
    return pairs


@torch.no_grad()
def guidance_embeddings(module: Any, pairs: Sequence[tuple[str, str]], batch_size: int = 256) -> np.ndarray:
    """(N, D) g for each (task, instruction) pair."""
    out = []
    for i in range(0, len(pairs), batch_size):
        chunk = pairs[i : i + batch_size]
        out.append(module.guidance_for([t for t, _ in chunk], [s for _, s in chunk]).float().cpu().numpy())
    return np.concatenate(out) if out else np.zeros((0, module.policy.latent_dim), np.float32)


def tsne_2d(x: np.ndarray, seed: int = 0, perplexity: float | None = None) -> np.ndarray:
    """(N, 2) t-SNE coordinates (sklearn); perplexity defaults to min(30, (N - 1) / 3)."""
    from guides_pl.extras import require

    require("sklearn")
    from sklearn.manifold import TSNE

    n = len(x)
    if n < 3:
        raise ValueError(f"t-SNE needs at least 3 distinct (task, instruction) pairs, got {n}")
    perp = perplexity if perplexity is not None else max(1.0, min(30.0, (n - 1) / 3))
    return TSNE(n_components=2, perplexity=perp, init="pca", random_state=seed).fit_transform(x.astype(np.float64))


def plot_tsne(coords: np.ndarray, tasks: Sequence[str], verbs: Sequence[str], counts: Sequence[int],
              path: str | Path, title: str = "t-SNE of g_t") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sizes = 12 + 60 * np.sqrt(np.asarray(counts) / max(1, max(counts)))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
    for ax, labels, name in ((axes[0], tasks, "task"), (axes[1], verbs, "instruction verb")):
        cats = sorted(set(labels))
        cmap = plt.get_cmap("tab10" if len(cats) <= 10 else "tab20")
        for i, c in enumerate(cats):
            m = np.array([lab == c for lab in labels])
            short = c if len(c) <= 40 else c[:37] + "..."
            ax.scatter(coords[m, 0], coords[m, 1], s=sizes[m], color=cmap(i % cmap.N), alpha=0.8, label=short,
                       edgecolors="none")
        ax.set_title(f"colored by {name}")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.legend(fontsize=7, loc="best", markerscale=0.6)
    fig.suptitle(title)
    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    os.replace(tmp, path)
    return path


def run_tsne(ckpt: str, data: Sequence[str], out: str | Path, seed: int = 0, perplexity: float | None = None) -> dict[str, Any]:
    """Load a guidance checkpoint, embed every labeled pair of `data`, write the PNG and a JSON
    of the coordinates next to it. Returns the JSON dict."""
    from guides_pl.guidance.loading import load_guidance_module

    module = load_guidance_module(ckpt)
    if module.aem is None:
        raise ValueError(f"{ckpt}: a control-arm checkpoint (guidance: none) has no g_t to plot")
    counter = read_pairs(data, module.hparams["instruction_field"])
    pairs = sorted(counter)
    g = guidance_embeddings(module, pairs)
    coords = tsne_2d(g, seed=seed, perplexity=perplexity)
    tasks = [t for t, _ in pairs]
    verbs = [action_verb(s) or "other" for _, s in pairs]
    counts = [counter[p] for p in pairs]
    png = plot_tsne(coords, tasks, verbs, counts, out, title=f"t-SNE of g_t ({Path(ckpt).name}, {len(pairs)} pairs)")
    record = {"checkpoint": str(ckpt), "data": list(map(str, data)), "png": str(png), "points": [
        {"task": t, "instruction": s, "verb": v, "frames": c, "x": float(x), "y": float(y)}
        for (t, s), v, c, (x, y) in zip(pairs, verbs, counts, coords, strict=True)
    ]}
    jpath = Path(out).with_suffix(".json")
    tmp = jpath.with_name(f".{jpath.name}.tmp")
    tmp.write_text(json.dumps(record, indent=2))
    os.replace(tmp, jpath)
    return record
