"""Issue 20 item 1: every entry point that opens a checkpoint reads it weights-only, or refuses.

Each test hands an entry point a checkpoint whose unpickling would write a marker file — as a
local file, an http URL on a loopback server, and a checksummed `zoo:NAME` — and checks the
marker never appears and the error names the file."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from payloads import loopback_server, write_payload_checkpoint, zoo_manifest_for

from guides_pl.cli import main
from guides_pl.policies.checkpoint_io import CheckpointError

BORING = """\
model:
  class_path: lightning.pytorch.demos.boring_classes.BoringModel
data:
  class_path: lightning.pytorch.demos.boring_classes.BoringDataModule
trainer:
  max_epochs: 1
  logger: false
  enable_progress_bar: false
  enable_model_summary: false
  limit_train_batches: 2
  limit_val_batches: 0
  default_root_dir: run
"""


@pytest.fixture
def evil(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """(marker, payload checkpoint, its http URL, loopback base URL); cwd is tmp_path."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("GUIDES_PL_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch_home"))  # where torch.hub would download
    marker = tmp_path / "MARKER"
    served = tmp_path / "srv"
    served.mkdir()
    ckpt = write_payload_checkpoint(served / "evil.ckpt", marker)
    (tmp_path / "boring.yaml").write_text(BORING)
    with loopback_server(served) as base:
        yield marker, ckpt, f"{base}/evil.ckpt", base


def _fit(capsys, *args: str) -> tuple[int, str]:
    rc = main(["fit", "--config", "boring.yaml", *args])
    return rc, capsys.readouterr().err


def test_fit_ckpt_path_http_url_is_refused_and_the_payload_never_runs(evil, capsys) -> None:
    marker, _, url, _ = evil
    rc, err = _fit(capsys, "--ckpt_path", url)
    assert rc == 2 and not marker.exists()
    assert url in err and "URL" in err and "Traceback" not in err


def test_fit_ckpt_path_local_payload_is_refused(evil, capsys) -> None:
    marker, ckpt, _, _ = evil
    rc, err = _fit(capsys, f"--ckpt_path={ckpt}")
    assert rc == 2 and not marker.exists()
    assert f"{ckpt}: holds objects outside the weights-only allow-list" in err and "Traceback" not in err


def test_fit_ckpt_path_zoo_entry_is_checksummed_then_read_weights_only(evil, capsys, tmp_path, monkeypatch) -> None:
    marker, ckpt, url, _ = evil
    monkeypatch.setenv("GUIDES_PL_MANIFEST", str(zoo_manifest_for(ckpt, url, tmp_path / "manifest.yaml")))
    rc, err = _fit(capsys, "--ckpt_path", "zoo:evil-model")
    assert rc == 2 and not marker.exists()
    assert "model.ckpt: holds objects outside the weights-only allow-list" in err


def test_fit_resume_from_a_real_checkpoint_still_works(evil, capsys, tmp_path) -> None:
    rc, _ = _fit(capsys)
    assert rc == 0
    last = sorted((tmp_path / "run").rglob("*.ckpt"))[-1]
    rc, err = _fit(capsys, "--ckpt_path", str(last), "--trainer.max_epochs=2")
    assert rc == 0, err


def test_evaluate_refuses_payload_and_url_and_writes_nothing(evil, capsys, tmp_path) -> None:
    marker, ckpt, url, _ = evil
    for ref in (str(ckpt), url):
        out = tmp_path / "eval_out"
        rc = main(["evaluate", "--ckpt", ref, "--episodes", "1", "--workers", "0", "--out", str(out)])
        err = capsys.readouterr().err
        assert rc == 2 and not marker.exists(), err
        assert ref in err and not out.exists()


@pytest.mark.parametrize("via", ["local", "url"])
@pytest.mark.parametrize("entry", ["load_policy_module", "init_from", "base_ckpt", "guidance_module", "metadata"])
def test_every_loader_refuses(evil, entry: str, via: str) -> None:
    from guides_pl.evaluation.specs import read_checkpoint_metadata
    from guides_pl.guidance.loading import load_guidance_module
    from guides_pl.policies.base_checkpoint import read_base_checkpoint
    from guides_pl.policies.checkpoint import load_policy_module, load_weights_into
    from guides_pl.policies.lightning_modules import BCTransformerModule

    marker, ckpt, url, _ = evil
    ref = str(ckpt) if via == "local" else url
    calls = {
        "load_policy_module": lambda: load_policy_module(ref),
        "init_from": lambda: load_weights_into(BCTransformerModule(config={"embed_dim": 16}), ref),
        "base_ckpt": lambda: read_base_checkpoint(ref),
        "guidance_module": lambda: load_guidance_module(ref),
        "metadata": lambda: read_checkpoint_metadata(ref),
    }
    needle = "allow-list" if via == "local" else "is a URL"
    with pytest.raises(CheckpointError, match=needle) as info:
        calls[entry]()
    assert ref in str(info.value) and not marker.exists()


def test_zoo_entry_with_a_wrong_checksum_is_never_unpickled(evil, tmp_path, monkeypatch) -> None:
    from guides_pl.policies.checkpoint_io import read_checkpoint
    from guides_pl.zoo.download import ZooError

    marker, ckpt, url, _ = evil
    manifest = zoo_manifest_for(ckpt, url, tmp_path / "manifest.yaml", sha256="0" * 64)  # the published one
    monkeypatch.setenv("GUIDES_PL_MANIFEST", str(manifest))
    with pytest.raises(ZooError, match="does not match"):
        read_checkpoint("zoo:evil-model")
    assert not marker.exists() and not any((tmp_path / "cache").rglob("*.ckpt"))
    assert not os.path.exists(tmp_path / "torch_home")


@pytest.mark.parametrize("payload", [b"J", b"K", b"M\x00"], ids=["BININT", "BININT1", "BININT2"])
def test_a_pickle_cut_inside_an_integer_is_a_checkpoint_error(payload: bytes, tmp_path) -> None:
    """Found by the fuzz test: a file of one pickle opcode whose argument is missing made the
    legacy reader raise `struct.error` ("unpack requires a buffer of 4 bytes"), a traceback for
    the user instead of a one-line error naming the file."""
    from guides_pl.policies.checkpoint_io import read_checkpoint

    path = tmp_path / "cut.ckpt"
    path.write_bytes(payload)
    with pytest.raises(CheckpointError, match="cut.ckpt"):
        read_checkpoint(path)
    with pytest.raises(CheckpointError, match="cut.ckpt"):
        read_checkpoint(path, mmap=True)
