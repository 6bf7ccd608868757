"""The model card (`README.md`) of a policy folder, written from what the checkpoint and its zoo card say.

:func:`card_info` gathers, once, when a checkpoint is read: the task (env name and its description),
the data it was trained on (the data module's files and observation keys), its epochs and, for a
`zoo:NAME`, the zoo entry's description, card text and measured metrics (value, Wilson interval,
episodes, seed and the command that measured them). The dict travels in `config.json` (`card`), so
a folder saved again from a loaded folder keeps it. :func:`model_card` renders it with
huggingface_hub's `ModelCard` (YAML metadata: library, tags, metrics).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from guides_pl.policies.checkpoint_io import METADATA_KEY

LIBRARY = "guides-pl"
TAGS = ["robotics", "imitation-learning", "guides-pl", "robosuite", "robomimic"]

_TEMPLATE = """---
{{ card_data }}
---

# {{ title }}

{{ summary }}

- **Kind**: {{ kind }}{% if architecture %} ({{ architecture }}){% endif %}
- **Task**: {{ task }}{% if task_description %} — "{{ task_description }}"{% endif %}
- **Data**: {{ data }}
{% if epochs %}- **Epochs trained**: {{ epochs }}
{% endif %}{% if guidance %}- **Guidance**: {{ guidance }}
{% endif %}
## Measured

{% if metrics %}| metric | value | 95% interval | episodes | seed | command |
|---|---|---|---|---|---|
{% for m in metrics %}| {{ m.name }} | {{ m.value_text }} | {{ m.ci_text }} | {{ m.episodes or "" }} | {{ m.seed if m.seed is not none else "" }} | `{{ m.command }}` |
{% endfor %}{% else %}No measurement recorded with this checkpoint (it did not come from a zoo entry with metrics).
{% endif %}
## Use

```python
{{ usage }}
```

Any command that takes a checkpoint path takes this folder or `hf://<owner>/<repo>` too
(`guides-pl evaluate --ckpt hf://<owner>/<repo> ...`, `--model.init_from`, `--model.base_ckpt`).
{% if card_text %}
## Zoo card

{{ card_text }}
{% endif %}"""


def _zoo_part(ref: str) -> dict[str, Any]:
    from guides_pl.zoo.download import ZooError, get_entry
    from guides_pl.zoo.manifest import ManifestError

    try:
        entry = get_entry(ref[len("zoo:"):])
    except (ZooError, ManifestError):
        return {}
    return {"zoo": entry.name, "description": entry.description, "card_text": entry.card_text() or "",
            "epochs": entry.epochs, "tasks": list(entry.tasks),
            "metrics": [{"name": m.name, "value": m.value, "ci95": list(m.ci95) if m.ci95 else None,
                         "episodes": m.episodes, "seed": m.seed, "command": m.command} for m in entry.metrics]}


def card_info(ckpt: Mapping[str, Any], ref: str) -> dict[str, Any]:
    """What the model card says about the checkpoint `ckpt` read from `ref` (a `zoo:NAME` adds its
    entry's description, card and metrics); a pretrained folder's own `card` is kept as it is."""
    stored = ckpt.get("guides_pl_card")
    if isinstance(stored, Mapping) and stored:
        return dict(stored)
    stored_meta = ckpt.get(METADATA_KEY)
    meta = stored_meta if isinstance(stored_meta, Mapping) else {}
    base = meta.get("base") if isinstance(meta.get("base"), Mapping) else meta
    env_args = meta.get("env_args") or base.get("env_args") or {}
    dm = ckpt.get("datamodule_hyper_parameters") if isinstance(ckpt.get("datamodule_hyper_parameters"), Mapping) else {}
    paths = dm.get("paths") or dm.get("data_path")
    data = ""
    if paths:
        files = ", ".join(map(str, paths)) if isinstance(paths, (list, tuple)) else str(paths)
        keys = list(dm.get("obs_keys") or []) + list(dm.get("rgb_keys") or [])
        data = f"{files} (obs keys {', '.join(keys)})" if keys else files
    info: dict[str, Any] = {
        "kind": str(meta.get("kind") or ""), "architecture": str(meta.get("architecture") or base.get("architecture") or ""),
        "task": str(env_args.get("env_name") or ""), "task_description": "; ".join(base.get("task_descriptions") or []),
        "data": data, "epochs": meta.get("epochs_trained"), "source": ref,
    }
    if meta.get("kind") == "guidance":
        info["guidance"] = (f"{meta.get('guidance', 'aem')}, instructions from {meta.get('instruction_source')} "
                            f"({meta.get('instruction_field')}), text encoder {meta.get('text_encoder')}, "
                            f"injected at {meta.get('inject_at') or 'the default point'}")
        info["epochs"] = (base.get("epochs_trained") or 0) + (meta.get("epochs_trained") or 0) or None
    if isinstance(ref, str) and ref.startswith("zoo:"):
        info.update({k: v for k, v in _zoo_part(ref).items() if v not in (None, "", [])})
    return info


def _metric_rows(metrics: list[Mapping[str, Any]]) -> list[dict[str, Any]]:
    rows = []
    for m in metrics:
        ci = m.get("ci95")
        rows.append({**m, "value_text": f"{float(m['value']):.2f}",
                     "ci_text": f"[{float(ci[0]):.2f}, {float(ci[1]):.2f}]" if ci else ""})
    return rows


def model_card(info: Mapping[str, Any], class_name: str, module: str, **overrides: Any) -> Any:
    """A `huggingface_hub.ModelCard` of `info` (:func:`card_info`) for the class `module.class_name`
    (the usage snippet imports it from there); `overrides` replace its fields."""
    from huggingface_hub import ModelCard, ModelCardData

    info = {**info, **overrides}
    title = info.get("zoo") or f"guides-pl {info.get('architecture') or 'policy'} ({info.get('kind') or 'policy'})"
    tags = sorted({*TAGS, *(t for t in [info.get("architecture"), info.get("kind")] if t)})
    data = ModelCardData(library_name=LIBRARY, tags=tags, pipeline_tag="robotics")
    kind = info.get("kind") or "policy"
    summary = info.get("description") or (f"A {kind} checkpoint of guides-pl (GUIDES: semantic guidance for robot "
                                          "imitation-learning policies), saved with `save_pretrained`.")
    usage = (f"from {module} import {class_name}\n\n"
             f"model = {class_name}.from_pretrained(\"<owner>/<repo>\")  # or a local folder")
    return ModelCard.from_template(
        card_data=data, template_str=_TEMPLATE, title=title, summary=summary, kind=kind,
        architecture=info.get("architecture"), task=info.get("task") or "unknown",
        task_description=info.get("task_description"), data=info.get("data") or "not recorded in the checkpoint",
        epochs=info.get("epochs"), guidance=info.get("guidance"), metrics=_metric_rows(list(info.get("metrics") or [])),
        usage=usage, card_text=info.get("card_text"),
    )
