"""The one way guides-pl opens a checkpoint file: local, checksummed, weights only.

Every checkpoint the project reads — `--ckpt_path`, `init_from`, `base_ckpt`, `evaluate --ckpt`,
`zoo:NAME` — comes through :func:`read_checkpoint`:

* `zoo:NAME` is fetched by the zoo's downloader, which verifies the manifest's sha256;
* a folder written by `save_pretrained` (`config.json` + `model.safetensors`,
  :mod:`guides_pl.policies.hub_format`) is read as the checkpoint dict it stores, and
  `hf://owner/repo[@revision]` is such a folder fetched into huggingface_hub's cache;
* any other URL (`http://`, `https://`, `s3://`, `registry:` ...) is refused: a bare URL has no
  checksum, and Lightning would load an http `ckpt_path` with `weights_only=False`;
* the local file is read with `torch.load(weights_only=True)`, so no pickled code runs, whatever
  the file holds. :data:`SAFE_GLOBALS` is the explicit allow-list beyond tensors and plain Python.

This module sits at the bottom of `policies/`: it imports only torch and the standard library
(and the zoo's one resolver, :mod:`guides_pl.zoo.resolve`, for `zoo:NAME`). It also names the
checkpoint format's metadata block and its kinds (:data:`METADATA_KEY`, :data:`BASE_POLICY_KIND`,
:data:`GUIDANCE_KIND`), so readers above need not import the modules that write them.
"""

from __future__ import annotations

import pickle
import re
import struct
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from guides_pl.policies.checkpoint_errors import CheckpointError
from guides_pl.zoo.resolve import is_zoo_ref, resolve_path

# checkpoint[METADATA_KEY]["kind"] of a base policy (docs/architecture.md, "Policies").
METADATA_KEY = "guides_pl"
BASE_POLICY_KIND = "base-policy"
GUIDANCE_KIND = "guidance"  # a GUIDES fine-tune (guides_pl.guidance.finetune_checkpoint)
# Lightning's own `ckpt_path` keywords that name a local file chosen by its callbacks.
LIGHTNING_KEYWORDS = ("last", "best", "hpc")
# Objects a checkpoint may hold beyond tensors and builtins. Ours and Lightning's need none:
# hyper-parameters are plain dicts, RNG states plain tensors/lists (see policies/rng.py).
SAFE_GLOBALS: list[Any] = []
_URL = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://")


def is_url(ref: str | Path) -> bool:
    """True for `scheme://...` references and Lightning's `registry:` model registry."""
    text = str(ref)
    return bool(_URL.match(text)) or text.startswith("registry")


def local_checkpoint(ref: str | Path) -> Path:
    """The local file `ref` names: a path as is, `zoo:NAME` downloaded and sha256-verified.

    Raises:
        CheckpointError: `ref` is a URL other than `hf://` (never fetched without a checksum) or a
            directory that `save_pretrained` did not write.
        FileNotFoundError: no such file.
        guides_pl.zoo.download.ZooError: the zoo download or its checksum failed.
    """
    text = str(ref)
    if is_zoo_ref(text):
        return Path(resolve_path(text))
    if text.startswith("hf://"):
        from guides_pl.policies.hub_format import hub_snapshot, parse_hf_ref

        repo_id, revision = parse_hf_ref(text)
        return hub_snapshot(repo_id, revision)
    if is_url(text):
        raise CheckpointError(
            text, "is a URL; guides-pl does not load checkpoints from URLs (no checksum, and the file could run "
            "code). Download it, or add it to a zoo manifest with its sha256 and pass zoo:NAME"
        )
    path = Path(text).expanduser()
    if path.is_dir():
        from guides_pl.policies.hub_format import CONFIG_NAME, is_pretrained_dir

        if is_pretrained_dir(path):
            return path
        raise CheckpointError(path, f"is a directory without a {CONFIG_NAME}, neither a checkpoint file nor a "
                              "folder written by save_pretrained")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint file")
    return path


def read_checkpoint(ref: str | Path, map_location: Any = "cpu", mmap: bool = False) -> dict[str, Any]:
    """`torch.load(weights_only=True)` of the checkpoint `ref` names, as a dict (a pretrained
    folder's `config.json` and safetensors weights, for a folder or `hf://` reference).

    Args:
        ref: a local path, a pretrained folder, `zoo:NAME` or `hf://owner/repo[@revision]` (other
            URLs are refused, see :func:`local_checkpoint`).
        map_location: as for `torch.load`.
        mmap: memory-map the tensors (cheap metadata reads of large files; zip format only).

    Raises:
        CheckpointError: naming the file, for a truncated / foreign file, a pickle that holds
            anything outside the allow-list, or something other than a dict.
    """
    path = local_checkpoint(ref)
    if path.is_dir():
        from guides_pl.policies.hub_format import read_pretrained

        return read_pretrained(path, map_location)
    try:
        with torch.serialization.safe_globals(SAFE_GLOBALS):
            try:
                ckpt = torch.load(path, map_location=map_location, weights_only=True, mmap=mmap)
            except RuntimeError:
                if not mmap:
                    raise
                # legacy (non-zip) torch.save files cannot be memory-mapped
                ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as err:
        found = re.search(r"GLOBAL ([\w.]+)", str(err))
        if found is None:  # random bytes, a cut-off pickle: not something the allow-list refused
            detail = re.search(r"WeightsUnpickler error:\s*(.+)", str(err))
            raise CheckpointError(path, "cannot be read: truncated or not a torch checkpoint "
                                  f"({detail.group(1).strip() if detail else _first_line(err)})") from err
        raise CheckpointError(
            path, f"holds objects outside the weights-only allow-list ({found.group(1)}); refusing to unpickle it"
        ) from err
    except (RuntimeError, EOFError, zipfile.BadZipFile, ValueError, OSError, KeyError, AttributeError,
            UnicodeDecodeError, IndexError, TypeError, struct.error) as err:
        raise CheckpointError(path, f"cannot be read: truncated or not a torch checkpoint ({_first_line(err)})") from err
    if not isinstance(ckpt, Mapping):
        raise CheckpointError(path, f"holds a {type(ckpt).__name__}, not a checkpoint dict")
    return dict(ckpt)


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0][:200] if text else type(err).__name__


def epoch_from_filename(path: str | Path) -> int | None:
    """robomimic's `model_epoch_900.pth` (optionally with a suffix) → 900."""
    m = re.search(r"model_epoch_(\d+)", Path(path).name)
    return int(m.group(1)) if m else None


def read_checkpoint_metadata(path: str | Path) -> dict[str, Any]:
    """The `checkpoint["guides_pl"]` block of one of our checkpoints, or a robomimic
    `model_epoch_*.pth`'s `env_metadata` mapped onto `{"kind": "robomimic", "env_args": ...}`
    (`{}` for neither). Tensors are memory-mapped, so this stays cheap for large checkpoints."""
    ckpt = read_checkpoint(path, mmap=True)
    meta = ckpt.get(METADATA_KEY)
    if isinstance(meta, dict):
        return dict(meta)
    if isinstance(ckpt.get("env_metadata"), dict):  # robomimic
        env_meta = ckpt["env_metadata"]
        return {"kind": "robomimic", "env_args": {k: env_meta[k] for k in ("env_name", "type", "env_kwargs") if k in env_meta}}
    return {}
