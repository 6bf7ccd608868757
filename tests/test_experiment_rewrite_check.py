"""An experiment's rollout `rewrite` rules are compiled when the config is parsed (issue 33.3): a
replacement naming a group the pattern lacks, or a pattern RE2 refuses, stops the config with one
line naming the file and the arm's option, before any arm trains (before, the first query raised)."""

from __future__ import annotations

import pytest
import yaml

from guides_pl.cli import main
from guides_pl.experiments.experiment import ExperimentConfigError, parse_experiment_config


def _raw(rewrite) -> dict:
    return {"name": "nodir", "base_ckpt": "base.ckpt", "data": {"class_path": "guides_pl.data.RobomimicDataModule",
                                               "init_args": {"paths": ["demos.hdf5"]}},
            "arms": [{"name": "control", "guidance": "none"},
                     {"name": "oracle_nodir", "train_from": "control",
                      "rollout": {"source": "expert_oracle", "rewrite": rewrite}}]}


@pytest.mark.parametrize("rewrite, says", [
    ([["(a)", "\\2"]], "arms[1].rollout.rewrite rule 0: replacement '\\\\2' refers to group 2"),
    ([["(?P<noun>cube)", "\\g<verb>"]], "refers to group 'verb'"),
    ([["(a+)+(?=b)", "x"]], "not valid for RE2"),
])
def test_bad_rules_stop_the_config_naming_file_and_option(tmp_path, rewrite, says):
    with pytest.raises(ExperimentConfigError) as err:
        parse_experiment_config(_raw(rewrite), source=tmp_path / "exp.yaml")
    assert str(tmp_path / "exp.yaml") in str(err.value) and says in str(err.value) and "\n" not in str(err.value)


def test_good_rules_parse():
    cfg = parse_experiment_config(_raw([[", moving [a-z]+( and [a-z]+)*\\.$", ", and."]]))
    assert cfg.arm("oracle_nodir").rollout["rewrite"]


def test_dry_run_refuses_them_in_one_line(tmp_path, capsys):
    path = tmp_path / "exp.yaml"
    path.write_text(yaml.safe_dump(_raw([["(a)", "\\2"]])))
    rc = main(["experiment", "--config", str(path), "--dry-run"])
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if ln]
    assert rc == 2 and len(err) == 1 and "arms[1].rollout.rewrite rule 0" in err[0], err
