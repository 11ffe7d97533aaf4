"""The console script refuses bad input in one line; --debug and dependencies keep tracebacks."""

import os
import subprocess
import sys

import pytest

from torchrl_wamopd import cli


def _wamopd(*args, env=None):
    cmd = [sys.executable, "-c", "import sys; from torchrl_wamopd.cli import main; sys.exit(main())",
           *args]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120,
                          env={**os.environ, "OMP_NUM_THREADS": "1", **(env or {})})  # fmt: skip


def test_a_refusal_is_one_line_naming_the_flag(tmp_path):
    out = _wamopd("eval", "--seeds", "0", "--out", str(tmp_path / "e"))
    assert out.returncode == 2
    assert (
        out.stderr.strip()
        == "wamopd eval: error: EvalConfig.num_seeds (--seeds) must be >= 1, got 0"
    )
    assert not (tmp_path / "e").exists()  # refused before anything is written


def test_a_missing_config_file_is_named(tmp_path):
    out = _wamopd("release", "--config", str(tmp_path / "none.json"), "--out", str(tmp_path))
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert str(tmp_path / "none.json") in out.stderr and len(out.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("how", ["flag", "env"])
def test_debug_keeps_the_traceback(tmp_path, how):
    args = ["eval", "--seeds", "0", "--out", str(tmp_path / "e")]
    out = _wamopd(*args, "--debug") if how == "flag" else _wamopd(*args, env={"WAMOPD_DEBUG": "1"})
    assert out.returncode == 1
    assert (
        "Traceback" in out.stderr
        and "ValueError: EvalConfig.num_seeds (--seeds) must be >= 1, got 0" in out.stderr
    )


def test_an_error_raised_outside_the_project_keeps_its_traceback(monkeypatch, tmp_path):
    def broken(args):
        return int("not a number")  # raised by Python itself, not by the project

    monkeypatch.setattr(sys, "argv", ["wamopd", "smoke", "--out", str(tmp_path / "s")])
    monkeypatch.setitem(cli.COMMANDS, "smoke", cli.COMMANDS["smoke"])
    import torchrl_wamopd.cli.parser as parser

    real = parser.build_parser

    def build(*a, **k):
        p = real(*a, **k)
        for action in p._subparsers._group_actions:
            action.choices["smoke"].set_defaults(func=broken)
        return p

    monkeypatch.setattr(cli, "build_parser", build)
    with pytest.raises(ValueError, match="invalid literal"):
        cli.main()


def test_programmatic_calls_raise_as_before(tmp_path):
    with pytest.raises(ValueError, match="--seeds"):
        cli.main(["eval", "--seeds", "0", "--out", str(tmp_path / "e")])
