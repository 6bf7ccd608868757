"""A checkpoint as a Hugging Face Hub folder: `model.safetensors` + `config.json` (+ `README.md`).

The folder holds exactly what a rollout needs from one of our `.ckpt` files, without Lightning or
pickle: the weights (`policy.*`, and `aem.*` for a GUIDES fine-tune) as safetensors, and in
`config.json` the checkpoint's `guides_pl` metadata block and its `hyper_parameters`, as JSON.
:func:`read_pretrained` turns the folder back into the checkpoint dict `torch.load` would have
given (`{"guides_pl", "hyper_parameters", "state_dict"}`), so the one reader
(:func:`guides_pl.policies.checkpoint_io.read_checkpoint`) and every loader above it take a folder
wherever they take a file. :func:`hub_snapshot` fetches such a folder from the Hub (or the
`HF_ENDPOINT` server) into huggingface_hub's own cache. Imports torch, safetensors and the
standard library only (huggingface_hub lazily), like the reader it serves.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from guides_pl.policies.checkpoint_errors import CheckpointError

CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
CARD_NAME = "README.md"
FORMAT = "guides-pl-pretrained"
FORMAT_VERSION = 1
HF_PREFIX = "hf://"
_WEIGHT_PREFIXES = ("policy.", "aem.")


def is_pretrained_dir(path: str | Path) -> bool:
    """True when `path` is a folder holding a `config.json`."""
    p = Path(path)
    return p.is_dir() and (p / CONFIG_NAME).is_file()


def _jsonable(value: Any, where: str) -> Any:
    """`value` as JSON types (tuples as lists; Python's json gives floats, inf and nan included,
    back bit for bit); anything else (a tensor, an object) is refused, naming the field."""
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise TypeError(f"field {where!r} has a non-string key {k!r}")
            out[k] = _jsonable(v, f"{where}.{k}")
        return out
    if isinstance(value, (list, tuple)):
        return [_jsonable(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise TypeError(f"field {where!r} is a {type(value).__name__}, which config.json cannot hold")


def pretrained_config(metadata: Mapping[str, Any], hparams: Mapping[str, Any],
                      card: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The `config.json` document of a checkpoint's metadata block and hyper-parameters."""
    return {"format": FORMAT, "format_version": FORMAT_VERSION,
            "guides_pl": _jsonable(metadata, "guides_pl"),
            "hyper_parameters": _jsonable(hparams, "hyper_parameters"),
            "card": _jsonable(dict(card or {}), "card")}


def write_pretrained(directory: str | Path, metadata: Mapping[str, Any], hparams: Mapping[str, Any],
                     state_dict: Mapping[str, torch.Tensor], card: Mapping[str, Any] | None = None) -> Path:
    """Write `model.safetensors` and `config.json` into `directory` (each through a temp file and a
    rename). `state_dict` holds the module's `policy.*` (and `aem.*`) entries; anything else is
    refused, as the loaders would refuse it."""
    from safetensors.torch import save_file

    from guides_pl.atomic import atomic_output

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    stray = sorted({k.split(".")[0] for k in state_dict if not k.startswith(_WEIGHT_PREFIXES)})
    if stray:
        raise ValueError(f"state_dict has entries under {stray}; a pretrained folder holds 'policy.*' and 'aem.*'")
    # safetensors refuses tensors that share storage (tied buffers): each is written as its own copy
    tensors = {k: v.detach().to("cpu").contiguous().clone() for k, v in state_dict.items()}
    # key order kept: shape_meta["obs"] order is the order features are concatenated in
    config = json.dumps(pretrained_config(metadata, hparams, card), indent=2)
    with atomic_output(directory / WEIGHTS_NAME) as tmp:
        save_file(tensors, str(tmp), metadata={"format": FORMAT})
    with atomic_output(directory / CONFIG_NAME) as tmp:
        tmp.write_text(config + "\n", encoding="utf-8")
    return directory


def read_config(directory: str | Path) -> dict[str, Any]:
    """The checked `config.json` of a pretrained folder."""
    path = Path(directory) / CONFIG_NAME
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise CheckpointError(path, f"cannot be read as JSON ({err})") from err
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        found = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise CheckpointError(path, f"field 'format' is {found!r}, not {FORMAT!r} (not a guides-pl policy folder)")
    if not isinstance(doc.get("format_version"), int) or doc["format_version"] > FORMAT_VERSION:
        raise CheckpointError(path, f"field 'format_version' is {doc.get('format_version')!r}; this guides-pl "
                                    f"reads up to {FORMAT_VERSION}")
    for name in ("guides_pl", "hyper_parameters"):
        if not isinstance(doc.get(name), dict):
            raise CheckpointError(path, f"field {name!r} is missing or not an object")
    return doc


def read_pretrained(directory: str | Path, map_location: Any = "cpu") -> dict[str, Any]:
    """The checkpoint dict of a pretrained folder: `{"guides_pl", "hyper_parameters", "state_dict"}`."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    doc = read_config(directory)
    weights = Path(directory) / WEIGHTS_NAME
    if not weights.is_file():
        raise CheckpointError(weights, "is missing (a pretrained folder holds its weights there)")
    device = map_location if isinstance(map_location, (str, torch.device)) else "cpu"
    try:
        state_dict = load_file(str(weights), device=str(device))
    except (SafetensorError, OSError, ValueError) as err:
        raise CheckpointError(weights, f"cannot be read: truncated or not safetensors ({err})") from err
    return {"guides_pl": doc["guides_pl"], "hyper_parameters": doc["hyper_parameters"], "state_dict": state_dict,
            "guides_pl_card": doc.get("card") or {}}


def parse_hf_ref(ref: str) -> tuple[str, str | None]:
    """`hf://owner/repo[@revision]` → (`owner/repo`, revision or None)."""
    rest = ref[len(HF_PREFIX):] if ref.startswith(HF_PREFIX) else ref
    repo, _, revision = rest.partition("@")
    if repo.count("/") != 1 or not all(repo.split("/")):
        raise CheckpointError(ref, "a policy on the Hub is hf://<owner>/<repo> or hf://<owner>/<repo>@<revision>")
    return repo, revision or None


def hub_snapshot(repo_id: str, revision: str | None = None, **download_kwargs: Any) -> Path:
    """The folder of `repo_id`'s config and weights in huggingface_hub's cache (downloaded through
    `hf_hub_download` when missing; `HF_HUB_OFFLINE=1` uses the cache only). `download_kwargs`
    go to `hf_hub_download` (cache_dir, force_download, token, local_files_only)."""
    from huggingface_hub import hf_hub_download

    config = hf_hub_download(repo_id=repo_id, filename=CONFIG_NAME, revision=revision, **download_kwargs)
    read_config(Path(config).parent)  # a foreign repo stops here, before its weights are fetched
    weights = hf_hub_download(repo_id=repo_id, filename=WEIGHTS_NAME, revision=revision, **download_kwargs)
    if Path(weights).parent != Path(config).parent:  # the repo moved between the two requests
        raise CheckpointError(f"{HF_PREFIX}{repo_id}", "config.json and model.safetensors came from "
                                    "different commits; pass a revision")
    return Path(config).parent
