"""The shipped guidance configs are the headline's recipe: a fine-tune started from
`configs/guidance/*.yaml` gets the arguments the headline experiments gave their arms."""

from __future__ import annotations

import copy
import inspect
from pathlib import Path

import pytest
import yaml

from guides_pl.guidance.finetune import AEM_DEFAULTS, GuidanceFinetune

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
# The headlines whose GUIDES recipe selection episodes chose (issue 30) as the shipped one: Lift
# (headline_lift_selection.yaml) and the can (headline_can_selection.yaml). On the stack
# (headline_stack_selection.yaml) they chose the other: g at the tokens, psi at 10x D's rate.
HEADLINES = ("headline_lift", "headline_can")
TOKENS_RECIPE = ("headline_stack",)
# arm of the headline -> the shipped config that runs it
ARMS = {
    "guides": "guides_bc_transformer_cpu.yaml",
    "control": "control_bc_transformer_cpu.yaml",
    "control_frozen": "control_frozen_bc_transformer_cpu.yaml",
}
# Paths and task-sized values, not the recipe: the checkpoint, and the epoch clamp (the Stack
# base trains longer, so its 10% is more epochs).
NOT_RECIPE = {"base_ckpt", "min_epochs"}
# The recipe's keys that hold at any policy width (the full-size config has a bigger AEM).
WIDTH_FREE = ("inject_at", "trainable", "optimizer", "lr", "weight_decay", "aem_lr", "aem_weight_decay",
              "instruction_source", "instruction_field", "text_encoder", "epoch_every_n_steps", "guidance")


def _defaults() -> dict:
    return {name: p.default for name, p in inspect.signature(GuidanceFinetune.__init__).parameters.items()
            if p.default is not inspect.Parameter.empty and not name.startswith("_")}


def _effective(args: dict) -> dict:
    """GuidanceFinetune's arguments once its defaults fill in what `args` leaves out."""
    out = {**_defaults(), **copy.deepcopy(args)}
    out["aem"] = {**AEM_DEFAULTS, **(out.get("aem") or {})}
    return out


def _headline_arm(experiment: str, arm: str) -> dict:
    """The GuidanceFinetune arguments of one arm, as the experiment runner builds them
    (the shared `finetune:` block, composed with the config's `__base__`, the arm's own on top,
    its `guidance`)."""
    from guides_pl.experiments.ablations import merged
    from guides_pl.experiments.experiment import load_experiment_config

    cfg = load_experiment_config(CONFIGS / "experiments" / f"{experiment}.yaml")
    args = merged(cfg.finetune, cfg.arm(arm).finetune)
    args["guidance"] = cfg.arm(arm).guidance
    return _effective(args)


def _shipped(name: str) -> dict:
    init = yaml.safe_load((CONFIGS / "guidance" / name).read_text())["model"]["init_args"]
    return _effective(init)


def _differences(a: dict, b: dict, keys) -> dict:
    return {k: (a.get(k), b.get(k)) for k in keys if a.get(k) != b.get(k)}


@pytest.mark.parametrize("arm", sorted(ARMS))
def test_shipped_cpu_config_is_the_lift_headline_arm(arm):
    shipped, headline = _shipped(ARMS[arm]), _headline_arm("headline_lift", arm)
    keys = (set(shipped) | set(headline)) - NOT_RECIPE
    assert not _differences(shipped, headline, keys), (
        f"configs/guidance/{ARMS[arm]} drifted from headline_lift's {arm!r} arm (shipped, headline): "
        f"{_differences(shipped, headline, keys)}")


@pytest.mark.parametrize("experiment", HEADLINES)
def test_every_headline_uses_the_shipped_guides_recipe(experiment):
    shipped, headline = _shipped(ARMS["guides"]), _headline_arm(experiment, "guides")
    keys = (set(shipped) | set(headline)) - NOT_RECIPE
    assert not _differences(shipped, headline, keys), (experiment, _differences(shipped, headline, keys))


@pytest.mark.parametrize("name", ["guides_bc_transformer.yaml", "no_task_bc_transformer_cpu.yaml"])
def test_other_bc_transformer_guides_configs_share_the_recipe(name):
    """The full-size preset and the no-task ablation differ in the AEM only."""
    shipped, headline = _shipped(name), _headline_arm("headline_lift", "guides")
    assert not _differences(shipped, headline, WIDTH_FREE), (name, _differences(shipped, headline, WIDTH_FREE))



@pytest.mark.parametrize("experiment", TOKENS_RECIPE)
def test_a_headline_whose_selection_chose_the_tokens_runs_it_in_guides_and_control_frozen(experiment):
    arm = _headline_arm(experiment, "guides")
    assert (arm["inject_at"], arm["aem_lr"], arm["aem_weight_decay"]) == ("tokens", pytest.approx(1e-3), 0.0)
    assert _headline_arm(experiment, "control_frozen")["inject_at"] == "tokens"


def test_the_drift_check_has_teeth(tmp_path):
    """A shipped config with the other recipe (g at the tokens, psi at 10x) is caught."""
    shipped = _shipped(ARMS["guides"])
    other = {**shipped, "inject_at": "tokens", "aem_lr": 1e-3, "aem_weight_decay": 0.0}
    headline = _headline_arm("headline_lift", "guides")
    keys = (set(shipped) | set(headline)) - NOT_RECIPE
    assert not _differences(shipped, headline, keys)
    assert set(_differences(other, headline, keys)) == {"inject_at", "aem_lr", "aem_weight_decay"}
