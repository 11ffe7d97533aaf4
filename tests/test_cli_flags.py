"""The command options derived from the config dataclasses (``torchrl_wamopd.cli.flags``)."""

import argparse
import dataclasses
import json
import operator

import pytest

from torchrl_wamopd.baselines import PPOConfig, StudentPPOConfig
from torchrl_wamopd.cli import build_parser, resolve_config
from torchrl_wamopd.cli import flags as cli_flags
from torchrl_wamopd.compare import CompareConfig
from torchrl_wamopd.trainers.release_config import ReleaseConfig
from torchrl_wamopd.utils.cliargs import Flag, add_config_flags, explicit_dests, field_docs

COMMANDS = {
    "compare": (CompareConfig, cli_flags.COMPARE_FLAGS),
    "ppo": (PPOConfig, cli_flags.PPO_FLAGS),
    "ppo-student": (StudentPPOConfig, cli_flags.STUDENT_PPO_FLAGS),
    "release": (ReleaseConfig, cli_flags.RELEASE_FLAGS),
}


def _resolved(argv):
    parser = build_parser()
    args = parser.parse_args(argv)
    args._explicit = explicit_dests(parser, argv)
    return resolve_config(args)


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_no_flags_resolve_to_the_dataclass_defaults(command, tmp_path):
    cls, _ = COMMANDS[command]
    cfg = _resolved([command, "--out", str(tmp_path / "o")])
    assert cfg == json.loads(json.dumps(cls().to_dict()))


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_flag_sets_its_field_with_the_field_type(command, tmp_path):
    cls, table = COMMANDS[command]
    default = cls()
    parser = build_parser()
    sub = parser._subparsers._group_actions[0].choices[command]
    options = {a.dest: a for a in sub._actions}
    for flag in table:
        action = options[flag.dest]
        assert flag.option_string in action.option_strings
        value = operator.attrgetter(flag.field)(default)  # a dotted path into a section
        if flag.negate:
            assert action.const is False and value is True
        elif isinstance(value, bool):
            assert isinstance(action, argparse.BooleanOptionalAction)
        elif isinstance(value, tuple):
            assert action.nargs in ("+", "*")
        elif value is not None:
            assert action.type is type(value), (flag, action.type)
        # the help names the dataclass default
        assert (
            flag.negate
            or f"(default: {list(value) if isinstance(value, tuple) else value})" in action.help
        )


def test_compare_config_file_wins_over_flags_not_given(tmp_path):
    path = tmp_path / "compare.json"
    path.write_text(json.dumps({"num_seeds": 7, "banks": [2], "opd_screen": False}))
    cfg = _resolved(["compare", "--config", str(path), "--out", str(tmp_path / "o")])
    assert (cfg["num_seeds"], cfg["banks"], cfg["opd"]["screening"]["screening_seeds"]) == (
        7,
        [2],
        [],
    )
    cfg = _resolved(["compare", "--config", str(path), "--seeds", "3", "--out", "x"])
    assert (cfg["num_seeds"], cfg["banks"]) == (3, [2])
    # the config is a real CompareConfig: tuples stay tuples
    args = build_parser().parse_args(["compare", "--banks", "0", "3", "--out", "x"])
    assert cli_flags.compare_config_from_args(args).banks == (0, 3)


def test_bad_flag_tables_and_values_are_refused():
    @dataclasses.dataclass
    class Cfg:
        screen: bool = False
        n: int = 1

    with pytest.raises(KeyError, match="Cfg has no field 'nope'"):
        add_config_flags(argparse.ArgumentParser(), Cfg, ["nope"])
    with pytest.raises(ValueError, match="negate needs a bool default True"):
        add_config_flags(
            argparse.ArgumentParser(), Cfg, [Flag("screen", "--no-screen", negate=True)]
        )
    p = argparse.ArgumentParser()
    add_config_flags(p, Cfg, ["n"])
    with pytest.raises(SystemExit):
        p.parse_args(["--n", "one"])


def test_field_docs_read_every_compare_field():
    docs = field_docs(CompareConfig)
    assert {f.name for f in dataclasses.fields(CompareConfig)} <= set(docs)
    assert docs["num_seeds"].startswith("held-out scene seeds")


def test_literal_fields_give_their_choices(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["opd", "--out", "x", "--label-mode", "bogus"])
    assert "exact_condition" in capsys.readouterr().err
    args = build_parser().parse_args(["opd", "--out", "x", "--label-mode", "exact_condition"])
    assert args.label_mode == "exact_condition"


def test_opd_trajectories_are_whole_episodes_of_the_release_horizon(tmp_path, capsys):
    """A release of 62 macro-steps: 3 whole episodes, unless trajectories are given or pinned."""
    import json
    import shutil

    from torchrl_wamopd.cli import main
    from torchrl_wamopd.releases import released_dir

    rel = tmp_path / "rel62"
    shutil.copytree(released_dir("PushCube-v1"), rel)
    card = json.loads((rel / "card.json").read_text())
    card["release_config"]["max_macro_steps"] = 62
    (rel / "card.json").write_text(json.dumps(card))

    def resolved(*extra):
        assert main(["opd", "--task", "PushCube-v1", "--release", str(rel), "--print-config",
                     "--out", str(tmp_path / "o"), *extra]) == 0  # fmt: skip
        out = json.loads(capsys.readouterr().out)
        return out["num_trajectories"], out["contexts"]

    assert resolved() == (48, 960)  # the default recipe pins its package on every horizon
    assert resolved("--recipe", "paper") == (3, 186)  # whole 62-step episodes
    assert resolved("--contexts", "160") == (3, 186)  # not the recipe's contexts: whole episodes
    assert resolved("--trajectories", "16") == (16, 960)
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"num_trajectories": 4, "contexts": 160}))
    assert resolved("--config", str(cfg)) == (4, 160)


def test_screening_episode_length_defaults_to_the_trajectory():
    from torchrl_wamopd.trainers.config import OPDConfig

    assert OPDConfig().screening_episode_steps == 20
    assert OPDConfig(screening_macro_steps=62).screening_episode_steps == 62
    with pytest.raises(ValueError, match="screening_macro_steps"):
        OPDConfig(screening_macro_steps=0)
