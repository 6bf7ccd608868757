"""Bad --config input: one clear line naming the file and key, exit code 2, nothing written."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from guides_pl.cli import main

BORING = """\
model:
  class_path: lightning.pytorch.demos.boring_classes.BoringModel
data:
  class_path: lightning.pytorch.demos.boring_classes.BoringDataModule
trainer:
  max_epochs: 1
  logger: false
  enable_checkpointing: false
  enable_progress_bar: false
"""


@pytest.fixture
def in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _run(capsys, *args: str) -> tuple[int, str]:
    rc = main(list(args))
    return rc, capsys.readouterr().err


@pytest.mark.parametrize(
    "extra, needle",
    [
        ("  bogus_key: 3\n", "trainer.bogus_key"),
        ('  max_epochs: "abc"\n', "trainer.max_epochs"),
    ],
)
def test_wrong_key_or_type_names_file_and_key(in_tmp, capsys, extra, needle):
    cfg = in_tmp / "bad.yaml"
    cfg.write_text(BORING.replace("  max_epochs: 1\n", "") + extra)
    rc, err = _run(capsys, "fit", "--config", str(cfg))
    assert rc == 2
    assert str(cfg) in err and needle in err
    assert sorted(os.listdir(in_tmp)) == ["bad.yaml"]


def test_malformed_yaml_names_file_and_line(in_tmp, capsys):
    cfg = in_tmp / "broken.yaml"
    cfg.write_text("model:\n  class_path: x\n bad: [\n")
    rc, err = _run(capsys, "fit", "--config", str(cfg))
    assert rc == 2 and str(cfg) in err and "line 3" in err
    assert sorted(os.listdir(in_tmp)) == ["broken.yaml"]


def test_missing_config_file(in_tmp, capsys):
    rc, err = _run(capsys, "fit", "--config", "nope.yaml")
    assert rc == 2 and "nope.yaml: config file not found" in err


def test_print_config_of_a_composed_config(in_tmp, capsys):
    a, b = in_tmp / "a.yaml", in_tmp / "b.yaml"
    a.write_text(BORING)
    b.write_text("trainer:\n  max_epochs: 7\n")
    rc = main(["fit", "--config", str(a), "--config", str(b), "--print_config"])
    out = capsys.readouterr().out
    assert rc == 0 and "max_epochs: 7" in out and "BoringModel" in out


SHIPPED = Path(__file__).resolve().parents[1] / "configs"

# (data, model, trainer) triples a user composes with repeated --config, as in the README.
COMPOSED = [
    ("data/lift_lowdim.yaml", "policy/bc_transformer_cpu.yaml", "trainer/cpu.yaml"),
    ("data/lift_lowdim.yaml", "policy/bc_transformer.yaml", "trainer/gpu.yaml"),
    ("data/lift_diffusion.yaml", "policy/diffusion_cpu.yaml", "trainer/cpu.yaml"),
    ("data/lift_diffusion.yaml", "policy/diffusion.yaml", "trainer/gpu.yaml"),
    ("data/lift_image.yaml", "policy/bc_transformer_cpu.yaml", "trainer/cpu.yaml"),
    ("data/lift_lowdim.yaml", "guidance/guides_bc_transformer_cpu.yaml", "trainer/cpu.yaml"),
    ("data/lift_lowdim.yaml", "guidance/control_bc_transformer_cpu.yaml", "trainer/cpu.yaml"),
    ("data/lift_lowdim.yaml", "guidance/no_task_bc_transformer_cpu.yaml", "trainer/cpu.yaml"),
    ("data/lift_lowdim.yaml", "guidance/guides_bc_transformer.yaml", "trainer/gpu.yaml"),
    ("data/lift_diffusion.yaml", "guidance/guides_diffusion_cpu.yaml", "trainer/cpu.yaml"),
]
SELF_CONTAINED = sorted(str(p.relative_to(SHIPPED)) for p in (SHIPPED / "instructor").glob("*.yaml"))


@pytest.mark.parametrize("configs", COMPOSED + [(c,) for c in SELF_CONTAINED], ids=lambda c: "+".join(c))
def test_print_config_of_shipped_configs(configs, capsys, in_tmp):
    args = ["fit"]
    for c in configs:
        args += ["--config", str(SHIPPED / c)]
    rc = main(args + ["--print_config"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "class_path" in captured.out
    assert sorted(os.listdir(in_tmp)) == []  # printing the config writes nothing
