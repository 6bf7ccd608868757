"""A built wheel works without the source tree: its configs and zoo manifest are package data,
`guides-pl --version` answers, and the docs' `--config configs/...` paths find the shipped copies."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import yaml

from guides_pl import __version__, cli
from guides_pl.shipped import shipped_config, shipped_dir

ROOT = Path(__file__).resolve().parents[1]
# what a build reads (setup.py ships configs/ and model_zoo/ inside the package)
BUILD_INPUTS = ("pyproject.toml", "setup.py", "README.md", "guides_pl", "configs", "model_zoo")
SHIPPED_CONFIGS = ("data/lift_lowdim.yaml", "policy/bc_transformer_cpu.yaml", "trainer/cpu.yaml")


def test_a_checkout_reads_its_top_level_folders():
    assert shipped_dir("configs") == ROOT / "configs"
    assert shipped_dir("model_zoo") == ROOT / "model_zoo"
    assert shipped_config("configs/trainer/cpu.yaml") == ROOT / "configs" / "trainer" / "cpu.yaml"
    assert shipped_config("trainer/cpu.yaml") == ROOT / "configs" / "trainer" / "cpu.yaml"
    assert shipped_config("configs/../pyproject.toml") is None
    assert shipped_config("configs/trainer/nope.yaml") is None


def test_config_paths_fall_back_to_the_shipped_copy(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no configs/ here
    argv = ["fit", "--config", "configs/trainer/cpu.yaml", "--config=configs/policy/bc_transformer_cpu.yaml",
            "--config", "configs/nope.yaml", "--trainer.max_epochs", "1"]
    out = cli._shipped_configs(argv)
    assert out[2] == str(ROOT / "configs" / "trainer" / "cpu.yaml")
    assert out[3] == f"--config={ROOT / 'configs' / 'policy' / 'bc_transformer_cpu.yaml'}"
    assert out[4:] == argv[4:]  # a file that ships nowhere is left for the command to report
    (tmp_path / "configs" / "trainer").mkdir(parents=True)
    (tmp_path / "configs" / "trainer" / "cpu.yaml").write_text("trainer: {}\n")
    assert cli._shipped_configs(argv)[2] == "configs/trainer/cpu.yaml"  # the user's own file wins


def test_version_flag(capsys):
    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"guides-pl {__version__}"


def test_zoo_list_says_when_there_is_no_manifest(tmp_path, monkeypatch, capsys):
    """What an installed wheel without package data printed: an empty table, exit 0."""
    from guides_pl.zoo import cli as zoo_cli
    from guides_pl.zoo import manifest

    monkeypatch.setattr(manifest, "shipped_dir", lambda name: None)
    monkeypatch.delenv(manifest.MANIFEST_ENV, raising=False)
    assert zoo_cli.main(["list"]) == 1
    assert "no entries" in capsys.readouterr().err


def test_requirements_are_ranges_and_install_sh_pins_each_one():
    """pyproject.toml states ranges (no `==`); scripts/constraints.txt, which scripts/install.sh
    installs with, pins every requirement (extras too) to a version inside its range."""
    import tomllib
    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = [Requirement(r) for r in project["dependencies"]]
    reqs += [Requirement(r) for extra in project["optional-dependencies"].values() for r in extra]
    reqs = [r for r in reqs if canonicalize_name(r.name) != "guides-pl"]
    assert not [str(r) for r in reqs if any(s.operator in ("==", "===") for s in r.specifier)]
    pins = {}
    for line in (ROOT / "scripts" / "constraints.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, _, version = line.partition("==")
            pins[canonicalize_name(name)] = version.strip()
    unpinned = [r.name for r in reqs if canonicalize_name(r.name) not in pins]
    outside = [(str(r), pins[canonicalize_name(r.name)]) for r in reqs if r.name not in unpinned
               and not r.specifier.contains(pins[canonicalize_name(r.name)], prereleases=True)]
    assert not unpinned and not outside, (unpinned, outside)
    assert "-c scripts/constraints.txt" in (ROOT / "scripts" / "install.sh").read_text()


def _run(cmd: list[str], cwd: Path, env: dict, timeout: float = 600) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{cmd} -> {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


@pytest.mark.slow
def test_built_wheel_installs_and_runs_outside_the_source_tree(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "*_extracted")
    for name in BUILD_INPUTS:
        path = ROOT / name
        (shutil.copytree(path, src / name, ignore=ignore) if path.is_dir() else shutil.copy(path, src / name))
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "GUIDES_PL_MANIFEST")}
    env.update(GUIDES_PL_CACHE=str(tmp_path / "cache"), OMP_NUM_THREADS="1", PIP_DISABLE_PIP_VERSION_CHECK="1")
    pip = [sys.executable, "-m", "pip"]
    _run([*pip, "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-w", str(tmp_path / "dist"), str(src)],
         tmp_path, env)
    (wheel,) = (tmp_path / "dist").glob("guides_pl-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert "guides_pl/model_zoo/manifest.yaml" in names
    assert {f"guides_pl/configs/{c}" for c in SHIPPED_CONFIGS} <= names

    # a fresh venv that reuses the installed stack; its own pip is the system one (--without-pip)
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--system-site-packages", "--without-pip", str(venv)], tmp_path, env)
    py, exe = venv / "bin" / "python", venv / "bin" / "guides-pl"
    _run([str(py), "-m", "pip", "install", "--no-deps", "--no-index", "--ignore-installed", str(wheel)], tmp_path, env)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()

    where = _run([str(py), "-c", "import guides_pl, guides_pl.shipped as s; print(guides_pl.__file__); "
                  "print(s.shipped_dir('configs'))"], elsewhere, env).stdout.split()
    assert all(Path(p).is_relative_to(venv) for p in where), f"not the installed wheel: {where}"
    assert _run([str(exe), "--version"], elsewhere, env).stdout.strip() == f"guides-pl {__version__}"

    listing = _run([str(exe), "zoo", "list"], elsewhere, env).stdout
    assert "lift-bct-base" in listing and len(listing.strip().splitlines()) > 1

    configs = [a for c in SHIPPED_CONFIGS for a in ("--config", f"configs/{c}")]
    printed = _run([str(exe), "fit", *configs, "--print_config"], elsewhere, env).stdout
    for c in SHIPPED_CONFIGS[:2]:  # the data module and the model the shipped files name
        class_path = next(iter(yaml.safe_load((ROOT / "configs" / c).read_text()).values()))["class_path"]
        assert f"class_path: {class_path}" in printed, (c, class_path)

    out = elsewhere / "eval"
    _run([str(exe), "evaluate", "--ckpt", "zoo:lift-bct-base", "--episodes", "1", "--horizon", "20",
          "--workers", "0", "--out", str(out), "--quiet"], elsewhere, env)
    (run,) = json.loads((out / "result.json").read_text())["runs"]
    s = run["summary"]
    assert (s["episodes"], s["errors"], s["steps"] > 0) == (1, 0, True), s
