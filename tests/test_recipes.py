"""OPD recipes are data: two named recipes, every other setting a JSON file for --config."""

import argparse
import json
from pathlib import Path

import pytest

from torchrl_wamopd.cli.flags import add_opd_arguments, opd_config_from_args
from torchrl_wamopd.trainers import DEFAULT_RECIPE, OPD_RECIPES, OPDConfig

RECIPES = Path(__file__).resolve().parents[1] / "experiments" / "recipes"

#: ``opd_recipe("long_iter_act", task="PushCube-v1").to_dict()`` of the code presets the
#: package had before recipes became data (no ``context_source`` field then).
OLD_LONG_ITER_ACT = {
    "task": "PushCube-v1", "mode": "iterative", "num_trajectories": 8, "contexts": 160,
    "epochs": 3, "batch_size": 4, "lr": 0.0003, "weight_decay": 0.0, "grad_clip": 1.0,
    "lora_rank": 8, "lora_alpha": 16.0, "video_coeff": 1.0, "action_coeff": 1.0,
    "flow_coeff": 0.2, "delta": 1.0, "penalty": "pseudo_huber", "action_only": False,
    "label_mode": "coherent", "label_batch_size": 32, "rounds": 6, "aggregate": True,
    "beta_schedule": "exponential", "beta0": 0.5, "beta_decay": 0.5,
    "screening_seeds": [900000 + i for i in range(10)], "screening_banks": [0, 1],
    "screening_macro_steps": None, "selection": "disagreement",
    "selection_includes_start": True, "disagreement_draws": 2,
    "disagreement_noise": "independent", "label_noise": "independent", "label_draws": 1,
    "ema_decay": 0.0, "label_noise_scale": 1.0, "act_noise_scale": 0.4,
    "calibration_trajectories": 2, "seed": 0, "logger": "csv", "grad_interaction_every": 10,
    "collector_backend": "local",
}  # fmt: skip


def _opd(argv):
    args = add_opd_arguments(argparse.ArgumentParser()).parse_args(["--out", "unused", *argv])
    return opd_config_from_args(args)


def test_two_named_recipes_and_the_default_for_every_task():
    assert sorted(OPD_RECIPES) == ["default", "paper"]
    assert OPD_RECIPES["default"] is DEFAULT_RECIPE and OPD_RECIPES["paper"] == {}
    cfg = OPDConfig(**DEFAULT_RECIPE)
    assert (cfg.mode, cfg.contexts, cfg.num_trajectories, cfg.epochs) == (
        "fixed_package",
        960,
        48,
        10,
    )
    assert (cfg.optim.lr, cfg.total_optim_steps, cfg.collect.beta_schedule) == (3e-4, 2400, "none")
    assert cfg.collect.act_noise_scale is None  # the release card's student temperature
    assert cfg.loss.action_only  # chosen on the second-generation screening units
    assert not cfg.screening.selection_includes_start  # OPD returns a trained epoch
    assert (
        _opd([]) == _opd(["--recipe", "default"]) == OPDConfig(**DEFAULT_RECIPE, task="PushCube-v1")
    )
    assert _opd(["--recipe", "paper"]) == OPDConfig(task="PushCube-v1")


def test_the_default_is_the_config_its_choice_measured():
    """OPD_PROTOCOL amendment 7: the candidate ran as the old default (now iterative.json)
    with controls/fixed_package_ao.json over it; the default is that config on every task,
    48 trajectories of 20 macro-steps on DrawSVG-v1's 62-step horizon too."""
    old = json.loads((RECIPES / "iterative.json").read_text())
    ctrl = RECIPES.parent / "releases_gen2" / "controls" / "fixed_package_ao.json"
    measured = OPDConfig.from_dict({**old, **json.loads(ctrl.read_text())})
    assert OPDConfig(**DEFAULT_RECIPE) == measured
    for task in ("PushCube-v1", "DrawSVG-v1", "PullCube-v1"):
        assert _opd(["--task", task]) == OPDConfig(**DEFAULT_RECIPE, task=task)
    # other contexts: whole episodes of the horizon again (62 macro-steps on DrawSVG-v1)
    small = _opd(["--task", "DrawSVG-v1", "--contexts", "160"])
    assert (small.num_trajectories, small.contexts) == (3, 186)


_GEN2 = RECIPES.parent / "releases_gen2"


@pytest.mark.parametrize(
    ("row", "task", "record"),
    [
        (
            "fixed_package_shared",
            "PushCube-v1",
            "PushCube-v1/controls/shared/opd_config_seed0.json",
        ),
        ("fixed_package_shared", "DrawSVG-v1", "DrawSVG-v1/controls/shared/opd_config_seed0.json"),
        (
            "fixed_package_ao",
            "PushCube-v1",
            "PushCube-v1/controls/opd_config_fixed_package_ao_seed0.json",
        ),
        (
            "fixed_package_joint",
            "PushCube-v1",
            "PushCube-v1/controls/joint_package/opd_config_seed0.json",
        ),
        ("fixed_package_wide", "DrawSVG-v1", "DrawSVG-v1/controls/wide/opd_config_seed0.json"),
        ("fixed_package_whole", "DrawSVG-v1", "DrawSVG-v1/controls/whole/opd_config_seed0.json"),
    ],
)
def test_each_package_control_reproduces_its_record(row, task, record):
    """``controls.sh``'s command (``--recipe default --config controls/ROW.json``) gives the config
    each package record ran with, once resolved as the trainer resolves it (the card temperature,
    the horizon)."""
    ctrl = _GEN2 / "controls" / f"{row}.json"
    got = _opd(["--task", task, "--recipe", "default", "--config", str(ctrl), "--seed", "0"])
    ran = OPDConfig.from_dict(json.loads((_GEN2 / record).read_text()))
    got = got.resolved(ran.collect.act_noise_scale).to_dict()
    assert got["screening"]["screening_macro_steps"] is None
    got["screening"]["screening_macro_steps"] = ran.screening.screening_macro_steps
    assert OPDConfig.from_dict(got) == ran
    # the iterative recipe the default replaced, as a file
    it = _opd(["--config", str(RECIPES / "iterative.json")])
    assert (it.mode, it.rounds, it.contexts, it.collect.beta_schedule) == (
        "iterative",
        6,
        160,
        "exponential",
    )
    assert it.loss.action_only and not it.screening.selection_includes_start


def test_recipe_flag_refuses_the_old_names(capsys):
    for name in ("long_iter", "long_iter_act", "shared_iter_k16", "fast"):
        with pytest.raises(SystemExit):
            _opd(["--recipe", name])
        assert "invalid choice" in capsys.readouterr().err


def test_config_file_reproduces_the_old_long_iter_act_preset():
    cfg = _opd(["--config", str(RECIPES / "long_iter_act.json")]).flat_dict()
    assert cfg.pop("context_source") == "student"
    assert cfg.pop("label_workers") == 0  # (the preset predates the labelling pool)
    assert cfg == OLD_LONG_ITER_ACT


@pytest.mark.parametrize("path", sorted(RECIPES.glob("*.json")), ids=lambda p: p.stem)
def test_every_recipe_file_gives_one_config_over_either_recipe(path):
    """Each file pins every field the default recipe sets, so --recipe does not change it."""
    data = json.loads(path.read_text())
    assert set(DEFAULT_RECIPE) <= set(data), sorted(set(DEFAULT_RECIPE) - set(data))
    over_default = _opd(["--config", str(path)])
    assert over_default == _opd(["--recipe", "paper", "--config", str(path)])
    assert over_default == OPDConfig(**{**data, "task": "PushCube-v1"})
    assert path.stem not in OPD_RECIPES


def test_quickstart_reads_a_recipe_file_under_its_flags(tmp_path, monkeypatch, capsys):
    """``wamopd quickstart --opd-config FILE`` runs the file's fields over the recipe; the
    flags typed still win."""
    import torchrl_wamopd.workflows as workflows
    from torchrl_wamopd.cli import main

    seen = {}

    def fake_quickstart(task, *, out_dir, opd_overrides, modes, **kw):
        seen.update(opd_overrides, modes=modes)
        (out_dir / "report").mkdir(parents=True)
        (out_dir / "report" / "paired.md").write_text("table\n")
        return {"gap_recovery": {}, "disagreement": {}, "wall_s": 0.0}

    monkeypatch.setattr(workflows, "quickstart", fake_quickstart)
    argv = ["quickstart", "--opd-config", str(RECIPES / "long_iter_act.json"), "--epochs", "1",
            "--out", str(tmp_path / "q")]  # fmt: skip
    assert main(argv) == 0
    assert (seen["act_noise_scale"], seen["rounds"], seen["epochs"]) == (0.4, 6, 1)
    assert seen["modes"] == ["iterative"]
