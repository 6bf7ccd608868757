"""The rollout backend's options (no Ray instance started): `--backend` / `--address` reach the
rollout config, are not part of an experiment's cache keys, and wrong or unusable values end in
one line before any work (a missing `ray` names the `guides-pl[ray]` extra)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import yaml

from guides_pl.cli import main as cli_main
from guides_pl.evaluation.rollout import RolloutConfig, run_rollouts
from guides_pl.evaluation.specs import PolicySpec
from guides_pl.experiments.cache import rollout_settings
from guides_pl.experiments.experiment_cli import build_parser, overrides_of
from guides_pl.experiments.experiment_config import load_experiment

DATA = {"class_path": "guides_pl.data.RobomimicDataModule", "init_args": {"paths": "d.hdf5"}}
CONFIG = {"name": "t", "base_ckpt": "b.ckpt", "data": DATA, "rollout": {"n_episodes": 2, "horizon": 10},
          "arms": [{"name": "control", "guidance": "none"}, {"name": "guides"}]}


@pytest.fixture
def config(tmp_path: Path) -> Path:
    path = tmp_path / "exp.yaml"
    path.write_text(yaml.safe_dump(CONFIG))
    return path


def _one_line(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    rc = cli_main(list(argv))
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith(("INFO", "WARNING"))]
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_experiment_backend_flags_set_the_rollout_config_and_keep_the_cache_keys(config: Path) -> None:
    args, rest = build_parser().parse_known_args(["--config", str(config), "--backend", "ray", "--address", "auto"])
    on_ray = load_experiment([str(config)], overrides_of(args, rest))
    local = load_experiment([str(config)], [])
    assert (on_ray.rollout["backend"], on_ray.rollout["address"]) == ("ray", "auto")
    assert "backend" not in local.rollout and RolloutConfig(**local.rollout).backend == "local"
    # a table rolled out on Ray is the local pool's: the same digest, so either run reuses the other's
    assert rollout_settings(on_ray.rollout) == rollout_settings(local.rollout)
    assert RolloutConfig(**on_ray.rollout).backend == "ray"


def test_bad_backend_options_are_one_line_errors(config: Path, capsys, monkeypatch) -> None:
    line = _one_line(capsys, "experiment", "--dry-run", "--config", str(config), "--address", "auto")
    assert "rollout.address" in line and "rollout.backend ray" in line
    line = _one_line(capsys, "experiment", "--dry-run", "--config", str(config), "--rollout.backend", "dask")
    assert "backend" in line and "dask" in line
    line = _one_line(capsys, "evaluate", "--ckpt", "missing.ckpt", "--address", "auto")
    assert "--address" in line and "--backend ray" in line
    with pytest.raises(ValueError, match="backend 'dask'"):
        run_rollouts(PolicySpec("replay"), {"env_name": "Lift"}, RolloutConfig(backend="dask"))  # type: ignore[arg-type]

    monkeypatch.setitem(sys.modules, "ray", None)  # ray not installed
    line = _one_line(capsys, "evaluate", "--ckpt", "missing.ckpt", "--backend", "ray")
    assert "guides-pl[ray]" in line and "pip install" in line
    line = _one_line(capsys, "experiment", "--dry-run", "--config", str(config), "--backend", "ray")
    assert line.startswith(f"guides-pl experiment: {config}: rollout.backend ray") and "guides-pl[ray]" in line
