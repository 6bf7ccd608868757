"""Policies on the Hub: `save_pretrained` / `from_pretrained` / `push_to_hub` (huggingface_hub's
`ModelHubMixin`) for base and GUIDES policies, matching the golden windows
(tests/golden/zoo_actions.pt), served by and pushed to a loopback Hub (tests/hub_server.py)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from golden_match import assert_matches_golden

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "golden" / "zoo_actions.pt"
FILES = ROOT / "model_zoo" / "files"
TASK, INSTRUCTION = "lift the cube", "Move the gripper down."  # as tests/golden/make_zoo_actions.py
NAMES = ("lift-bct-base", "lift-bct-control", "lift-bct-guides")


def _load(name: str, ref: str):
    if name.endswith("base"):
        from guides_pl.policies.checkpoint import load_policy

        return load_policy(ref)
    from guides_pl.guidance.guided_model import load_guided_model

    return load_guided_model(ref)


def _act(model, name: str) -> torch.Tensor:
    """The golden recipe: the fixed windows, guidance for (TASK, INSTRUCTION), seed 0."""
    golden = torch.load(GOLDEN, weights_only=True)[name]
    g = None if name.endswith("base") else model.guidance_for([TASK] * 3, [INSTRUCTION] * 3)
    torch.manual_seed(0)
    return model.policy.act(golden["obs"], guidance=g)


@pytest.mark.parametrize("name", NAMES)
def test_save_pretrained_round_trip_is_bit_exact(name: str, tmp_path: Path) -> None:
    """A folder written by save_pretrained loads (from_pretrained, and the one loader given the
    folder as a checkpoint path) to the same actions, bit for bit, as the checkpoint it was saved
    from, and those match the golden file (written on another CPU: to float32 rounding)."""
    from guides_pl.guidance.guided_model import GuidedModel
    from guides_pl.policies.checkpoint import LoadedPolicy

    cls = LoadedPolicy if name.endswith("base") else GuidedModel
    want = torch.load(GOLDEN, weights_only=True)[name]["actions"]
    original = _load(name, str(FILES / f"{name}.ckpt"))
    acted = _act(original, name)
    assert_matches_golden(acted, want)
    original.save_pretrained(tmp_path / "saved")
    assert sorted(p.name for p in (tmp_path / "saved").iterdir()) == ["README.md", "config.json", "model.safetensors"]
    loaded = cls.from_pretrained(tmp_path / "saved")
    # the round trip itself is exact: the same actions as the checkpoint it was saved from
    assert type(loaded) is cls and torch.equal(_act(loaded, name), acted)
    assert torch.equal(_act(_load(name, str(tmp_path / "saved")), name), acted)
    # saved again from the loaded folder: the same bytes (weights and config), the card kept
    loaded.save_pretrained(tmp_path / "again")
    for f in ("config.json", "model.safetensors"):
        assert (tmp_path / "again" / f).read_bytes() == (tmp_path / "saved" / f).read_bytes()


def test_guides_folder_keeps_aem_and_guidance_settings(tmp_path: Path) -> None:
    """The GUIDES folder holds ψ_η's weights as safetensors and the AEM, schedule, injection point
    and instruction settings in config.json; the Lightning module rebuilds from the folder alone."""
    from safetensors.torch import load_file

    from guides_pl.guidance.loading import load_guidance_module

    _load("lift-bct-guides", "zoo:lift-bct-guides").save_pretrained(tmp_path)
    config = json.loads((tmp_path / "config.json").read_text())
    meta = config["guides_pl"]
    assert config["format"] == "guides-pl-pretrained" and meta["kind"] == "guidance"
    assert meta["aem"]["d_aem"] == 8 and meta["schedule"]["epochs"] == 5 and meta["text_encoder"]
    weights = load_file(str(tmp_path / "model.safetensors"))
    assert any(k.startswith("aem.") for k in weights) and any(k.startswith("policy.") for k in weights)
    module = load_guidance_module(str(tmp_path))
    assert module.schedule.epochs == 5
    g = module.guidance_for([TASK] * 3, [INSTRUCTION] * 3)
    torch.manual_seed(0)
    golden = torch.load(GOLDEN, weights_only=True)["lift-bct-guides"]
    assert_matches_golden(module.policy.act(golden["obs"], guidance=g), golden["actions"])


def test_model_card_comes_from_the_zoo_card(tmp_path: Path) -> None:
    """README.md: task, data, the measured success with its Wilson interval and the command."""
    _load("lift-bct-base", "zoo:lift-bct-base").save_pretrained(tmp_path)
    card = (tmp_path / "README.md").read_text()
    assert card.startswith("---\n") and "library_name: guides-pl" in card
    assert "**Task**: Lift" in card and "lift.hdf5" in card  # task, data
    assert "| success_rate | 0.90 | [0.70, 0.97] | 20 | 1000 |" in card
    assert "guides-pl evaluate --ckpt zoo:lift-bct-base --episodes 20" in card
    assert "## Zoo card" in card and "30 successful Lift demos" in card


def test_bad_folders_name_the_file_and_field(tmp_path: Path) -> None:
    from guides_pl.policies.checkpoint import CheckpointError, load_policy

    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match="without a config.json"):
        load_policy(tmp_path / "empty")
    _load("lift-bct-base", "zoo:lift-bct-base").save_pretrained(tmp_path / "ok")
    cfg = tmp_path / "ok" / "config.json"
    doc = json.loads(cfg.read_text())
    cfg.write_text(json.dumps({**doc, "format": "transformers"}))
    with pytest.raises(CheckpointError, match=r"config.json: field 'format' is 'transformers'"):
        load_policy(tmp_path / "ok")
    cfg.write_text(json.dumps(doc))
    weights = tmp_path / "ok" / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="model.safetensors: cannot be read"):
        load_policy(tmp_path / "ok")


def test_ckpt_path_refuses_a_pretrained_folder(tmp_path: Path) -> None:
    """`fit --ckpt_path FOLDER` stops before Lightning sees it: the folder holds no training state."""
    from guides_pl.lightning_cli import secure_ckpt_path
    from guides_pl.policies.checkpoint import CheckpointError

    _load("lift-bct-base", "zoo:lift-bct-base").save_pretrained(tmp_path / "saved")
    config = {"subcommand": "fit", "fit": {"ckpt_path": str(tmp_path / "saved")}}
    with pytest.raises(CheckpointError, match=r"is a pretrained folder .* --model.init_from"):
        secure_ckpt_path(config)


_CLIENT = """
import sys, torch
torch.set_num_threads(1)
sys.path.insert(0, {tests!r})
from test_policy_hub import _act, _load
from guides_pl.guidance.guided_model import GuidedModel
from guides_pl.policies.checkpoint import LoadedPolicy
mode, name, repo = sys.argv[1:4]
cls = LoadedPolicy if name.endswith("base") else GuidedModel
if mode == "push":
    print("COMMIT", _load(name, "zoo:" + name).push_to_hub(repo))
else:
    out = {{"from_pretrained": _act(cls.from_pretrained(repo), name)}}
    if mode == "pull-both":  # and the one loader given hf://owner/repo
        out["hf_ref"] = _act(_load(name, "hf://" + repo), name)
    torch.save(out, sys.argv[4])
"""


def _client(hub, tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    """The client in its own process: huggingface_hub reads HF_ENDPOINT / HF_HUB_OFFLINE at import."""
    script = tmp_path / "client.py"
    script.write_text(_CLIENT.format(tests=str(ROOT / "tests")))
    env = {k: v for k, v in os.environ.items() if k not in ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE", "HF_TOKEN")}
    env.update(HF_ENDPOINT=hub.endpoint, HF_HOME=str(tmp_path / "hf_home"), HF_TOKEN="hf_loopback",
               GUIDES_PL_CACHE=os.environ.get("GUIDES_PL_CACHE", str(tmp_path / "zoo_cache")), OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, str(script), *args], env=env, capture_output=True, text=True, timeout=1500)
    assert out.returncode == 0, out.stderr[-3000:]
    return out


@pytest.mark.parametrize("name", ["lift-bct-base", "lift-bct-guides"])
def test_from_pretrained_from_a_loopback_hub(name: str, tmp_path: Path) -> None:
    """A real HTTP server answers the Hub's file-resolution requests; from_pretrained("owner/repo")
    and the one loader given hf://owner/repo download into huggingface_hub's cache and act as the
    golden file says (to float32 rounding: tests/golden_match.py)."""
    from hub_server import HubServer

    _load(name, "zoo:" + name).save_pretrained(tmp_path / "repo")
    with HubServer() as hub:
        hub.add_folder("alice/policy", tmp_path / "repo")
        _client(hub, tmp_path, "pull-both", name, "alice/policy", str(tmp_path / "actions.pt"))
    want = torch.load(GOLDEN, weights_only=True)[name]["actions"]
    got = torch.load(tmp_path / "actions.pt", weights_only=True)
    assert torch.equal(got["from_pretrained"], got["hf_ref"])  # two loaders, one process: exact
    assert_matches_golden(got["from_pretrained"], want)
    assert ("GET", "/alice/policy/resolve/main/model.safetensors") in hub.requests
    snapshots = list((tmp_path / "hf_home" / "hub" / "models--alice--policy" / "snapshots").iterdir())
    assert len(snapshots) == 1 and (snapshots[0] / "model.safetensors").is_file()  # huggingface_hub's cache


def test_push_to_hub_then_from_pretrained(tmp_path: Path) -> None:
    """push_to_hub goes through the Hub's commit API (create repo, validate the card's YAML,
    preupload, commit) of the loopback server; what it stored loads to the golden actions."""
    from hub_server import HubServer

    with HubServer() as hub:
        pushed = _client(hub, tmp_path, "push", "lift-bct-guides", "alice/guides")
        assert "COMMIT " in pushed.stdout
        assert sorted(hub.repos["alice/guides"]) == ["README.md", "config.json", "model.safetensors"]
        assert any(p == "/api/models/alice/guides/commit/main" for m, p in hub.requests if m == "POST")
        assert "success_rate" in hub.repos["alice/guides"]["README.md"].decode()
        _client(hub, tmp_path, "pull", "lift-bct-guides", "alice/guides", str(tmp_path / "actions.pt"))
    want = torch.load(GOLDEN, weights_only=True)["lift-bct-guides"]["actions"]
    assert_matches_golden(torch.load(tmp_path / "actions.pt", weights_only=True)["from_pretrained"], want)


_ZOO_CLIENT = """
import sys, torch
torch.set_num_threads(1)
sys.path.insert(0, {tests!r})
from test_policy_hub import _act
from guides_pl.policies.checkpoint import load_policy
from guides_pl.policies.checkpoint_io import local_checkpoint
from guides_pl.zoo.download import ZooError
print("PATH", local_checkpoint("zoo:hub-base"))
torch.save({{"from_pretrained": _act(load_policy("zoo:hub-base"), "lift-bct-base")}}, sys.argv[1])
try:
    local_checkpoint("zoo:hub-wrong-sha")
except ZooError as err:
    print("REFUSED", err)
"""


def test_zoo_hf_entries_stay_in_huggingface_hubs_cache(tmp_path: Path) -> None:
    """A zoo entry whose file is `hf://owner/repo/file` is fetched by huggingface_hub into its own
    cache (HF_HOME), not copied into the zoo's; its sha256 is checked there and a mismatch refused."""
    import hashlib

    import yaml
    from hub_server import HubServer

    ckpt = FILES / "lift-bct-base.ckpt"
    data = ckpt.read_bytes()
    good = {"name": "lift-bct-base.ckpt", "url": "hf://alice/zoo/lift-bct-base.ckpt", "size": len(data),
            "sha256": hashlib.sha256(data).hexdigest()}
    entry = {"kind": "base-policy", "architecture": "bc_transformer", "tasks": ["Lift"]}
    manifest = tmp_path / "manifest.yaml"
    manifest.write_text(yaml.safe_dump({"schema_version": 1, "entries": [
        {"name": "hub-base", **entry, "files": [good]},
        {"name": "hub-wrong-sha", **entry, "files": [{**good, "sha256": "0" * 64}]}]}))
    (tmp_path / "repo").mkdir()
    (tmp_path / "repo" / "lift-bct-base.ckpt").write_bytes(data)
    script = tmp_path / "zoo_client.py"
    script.write_text(_ZOO_CLIENT.format(tests=str(ROOT / "tests")))
    with HubServer() as hub:
        hub.add_folder("alice/zoo", tmp_path / "repo")
        env = {k: v for k, v in os.environ.items() if k not in ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE")}
        env.update(HF_ENDPOINT=hub.endpoint, HF_HOME=str(tmp_path / "hf_home"), GUIDES_PL_MANIFEST=str(manifest),
                   GUIDES_PL_CACHE=str(tmp_path / "zoo_cache"), OMP_NUM_THREADS="1")
        out = subprocess.run([sys.executable, str(script), str(tmp_path / "actions.pt")], env=env,
                             capture_output=True, text=True, timeout=1500)
    assert out.returncode == 0, out.stderr[-3000:]
    path = Path(out.stdout.split("PATH ", 1)[1].splitlines()[0])
    assert (tmp_path / "hf_home") in path.parents and not (tmp_path / "zoo_cache" / "hub-base").exists()
    assert "REFUSED" in out.stdout and "does not match the manifest's" in out.stdout
    want = torch.load(GOLDEN, weights_only=True)["lift-bct-base"]["actions"]
    assert_matches_golden(torch.load(tmp_path / "actions.pt", weights_only=True)["from_pretrained"], want)
