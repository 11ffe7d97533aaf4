"""``EvalConfig`` / ``QuickstartConfig``: JSON round trips, ``--config`` under the typed flags."""

import json
import os
import subprocess
import sys

import pytest

from torchrl_wamopd.cli import build_parser, resolve_config
from torchrl_wamopd.utils.cliargs import explicit_dests
from torchrl_wamopd.workflow_config import SCHEMA_VERSION, EvalConfig, QuickstartConfig


def _resolved(argv):
    parser = build_parser(argv[:1])
    args = parser.parse_args(argv)
    args._explicit = explicit_dests(parser, argv)
    return resolve_config(args)


def _write(path, data):
    path.write_text(json.dumps(data))
    return str(path)


@pytest.mark.parametrize(
    "cfg",
    [
        EvalConfig(),
        EvalConfig(
            adapters=("opd=a.safetensors",),
            num_seeds=3,
            first_seed=4,
            split="screening",
            banks=(2,),
            max_macro_steps=30,
            noise_scales=(1.0, 0.0),
        ),  # fmt: skip
        QuickstartConfig(),
        QuickstartConfig(
            recipe="paper",
            mode="both",
            opd={"contexts": 40, "screening_banks": [0]},
            num_seeds=2,
            banks=(1, 3),
            max_macro_steps=9,
            screen=False,
        ),  # fmt: skip
    ],
    ids=["eval", "eval-full", "quickstart", "quickstart-full"],
)
def test_configs_round_trip_through_json_files(cfg, tmp_path):
    cls = type(cfg)
    assert cls.from_dict(cfg.to_dict()) == cfg
    assert cls.load(cfg.save(tmp_path / "cfg.json")) == cfg
    assert json.loads((tmp_path / "cfg.json").read_text())["schema_version"] == SCHEMA_VERSION


def test_a_file_without_a_schema_version_or_fields_loads_with_the_defaults(tmp_path):
    assert EvalConfig.load(_write(tmp_path / "e.json", {"num_seeds": 4})) == EvalConfig(num_seeds=4)
    assert QuickstartConfig.load(_write(tmp_path / "q.json", {})) == QuickstartConfig()
    with pytest.raises(ValueError, match="EvalConfig.schema_version must be <= 1, got 2"):
        EvalConfig.load(_write(tmp_path / "new.json", {"schema_version": 2}))


@pytest.mark.parametrize(
    "cls, fields, words",
    [
        (EvalConfig, {"num_seeds": 0}, "EvalConfig.num_seeds must be >= 1, got 0"),
        (EvalConfig, {"split": "test"}, "EvalConfig.split must be one of"),
        (EvalConfig, {"adapters": ("released=x",)}, "'released' is taken by a reference"),
        (EvalConfig, {"adapters": ("a=x", "a=y")}, "EvalConfig.adapters has repeated names"),
        (EvalConfig, {"noise_scales": (-1.0,)}, r"EvalConfig.noise_scales\[0\] must be >= 0.0"),
        (EvalConfig, {"banks": ()}, "EvalConfig.banks needs at least one noise bank"),
        (EvalConfig, {"first_seed": 99_999, "num_seeds": 2, "split": "screening"}, "outside"),
        (QuickstartConfig, {"mode": "both!"}, "QuickstartConfig.mode must be one of"),
        (QuickstartConfig, {"opd": {"lr": 0.0}}, "QuickstartConfig.opd.optim.lr must be > 0.0"),
        (QuickstartConfig, {"screen": "no"}, "QuickstartConfig.screen must be a bool"),
        (QuickstartConfig, {"max_macro_steps": 0}, "QuickstartConfig.max_macro_steps must be >= 1"),
    ],
)
def test_bad_values_are_refused_naming_the_field(cls, fields, words):
    with pytest.raises((TypeError, ValueError), match=words):
        cls(**fields)


def test_eval_config_file_under_the_typed_flags(tmp_path):
    path = _write(tmp_path / "e.json", {"num_seeds": 7, "banks": [3], "split": "screening"})
    cfg = _resolved(["eval", "--config", path, "--out", str(tmp_path / "o")])
    assert (cfg["num_seeds"], cfg["banks"], cfg["split"]) == (7, [3], "screening")
    cfg = _resolved(["eval", "--config", path, "--seeds", "2", "--banks", "0", "1", "--out", "x"])
    assert (cfg["num_seeds"], cfg["banks"], cfg["split"]) == (2, [0, 1], "screening")
    # the release card is the lowest layer: the episode length is the release's horizon
    assert cfg["max_macro_steps"] == 20
    cfg = _resolved(["eval", "--max-macro-steps", "5", "--out", "x"])
    assert cfg["max_macro_steps"] == 5 and cfg == {**EvalConfig(max_macro_steps=5).to_dict(),
                                                    "adapters": [], "banks": [0, 1],
                                                    "noise_scales": []}  # fmt: skip


def test_quickstart_config_file_opd_config_and_flags_in_order(tmp_path):
    path = _write(tmp_path / "q.json", {"recipe": "paper", "num_seeds": 3,
                                        "opd": {"epochs": 2, "contexts": 80, "lr": 1e-4}})  # fmt: skip
    opd = _write(tmp_path / "opd.json", {"contexts": 40, "label_draws": 1})
    cfg = _resolved(["quickstart", "--config", path])
    assert (cfg["recipe"], cfg["num_seeds"], cfg["max_macro_steps"]) == ("paper", 3, 20)
    assert cfg["opd"] == {"epochs": 2, "contexts": 80, "lr": 1e-4}
    cfg = _resolved(["quickstart", "--config", path, "--opd-config", opd, "--epochs", "1",
                     "--recipe", "default", "--no-screen"])  # fmt: skip
    assert cfg["opd"] == {"epochs": 1, "contexts": 40, "lr": 1e-4, "label_draws": 1}
    assert (cfg["recipe"], cfg["screen"]) == ("default", False)
    q = QuickstartConfig.from_dict(cfg)
    assert q.modes == ["fixed_package"]  # the default recipe's mode
    over = q.opd_overrides()
    assert (over["epochs"], over["contexts"], over["screening_seeds"]) == (1, 40, ())
    assert "num_trajectories" not in over  # other contexts: whole episodes of the horizon
    assert QuickstartConfig().opd_overrides()["num_trajectories"] == 48  # the recipe's own
    both = QuickstartConfig(mode="both", opd={"contexts": 40})
    assert both.modes == ["fixed_package", "iterative"]  # the iterative arm: ITERATIVE_ARM


def test_printed_configs_read_back_as_config_files(tmp_path, capsys):
    from torchrl_wamopd.cli import main

    for argv in (["eval", "--seeds", "3", "--noise-scales", "0.4", "--out", str(tmp_path / "e")],
                 ["quickstart", "--mode", "both", "--contexts", "40", "--no-screen"]):  # fmt: skip
        assert main([*argv, "--print-config"]) == 0
        printed = capsys.readouterr().out
        path = _write(tmp_path / "c.json", json.loads(printed))
        assert (
            main([argv[0], "--config", path, "--out", str(tmp_path / "o"), "--print-config"]) == 0
        )
        assert json.loads(capsys.readouterr().out) == json.loads(printed)


def test_an_opd_recipe_file_given_as_config_is_pointed_to_opd_config(tmp_path):
    path = _write(tmp_path / "recipe.json", {"mode": "iterative", "rounds": 6})
    with pytest.raises(KeyError, match="pass an OPD recipe file as --opd-config"):
        _resolved(["quickstart", "--config", path])
    with pytest.raises(KeyError, match="--opd-config .*unknown OPDConfig fields"):
        _resolved(["quickstart", "--opd-config", _write(tmp_path / "b.json", {"epochz": 1})])


def test_bad_values_name_the_field_and_where_they_came_from(tmp_path):
    with pytest.raises(ValueError, match=r"^QuickstartConfig.opd.epochs \(--epochs\) must be >= 1"):
        _resolved(["quickstart", "--epochs", "0"])
    path = _write(tmp_path / "e.json", {"banks": [1, 1]})
    with pytest.raises(ValueError, match=rf"EvalConfig.banks \(--config {path}\) has repeated"):
        _resolved(["eval", "--config", path, "--out", "x"])
    opd = _write(tmp_path / "opd.json", {"lr": -1.0})
    with pytest.raises(ValueError, match=rf"QuickstartConfig.opd.optim.lr \(--opd-config {opd}\)"):
        _resolved(["quickstart", "--opd-config", opd])


def test_the_console_script_refuses_a_bad_quickstart_value_in_one_line(tmp_path):
    cmd = [sys.executable, "-c", "import sys; from torchrl_wamopd.cli import main; sys.exit(main())",
           "quickstart", "--seeds", "0", "--out", str(tmp_path / "q")]  # fmt: skip
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=120,
                         env={**os.environ, "OMP_NUM_THREADS": "1"})  # fmt: skip
    assert out.returncode == 2
    assert out.stderr.strip() == (
        "wamopd quickstart: error: QuickstartConfig.num_seeds (--seeds) must be >= 1, got 0"
    )
    assert not (tmp_path / "q").exists()
