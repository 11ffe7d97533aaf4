"""What importing costs: ``wamopd --help`` loads no torch, and lazy packages keep every name.

Each help runs in a fresh interpreter (``sys.modules`` of this test process already
holds torch), and checks modules loaded, not seconds, so it holds on a busy machine;
``benchmarks/cli_help.py`` gives the times.
"""

from __future__ import annotations

import importlib
import json
import subprocess
import sys

import pytest

from torchrl_wamopd.cli.parser import COMMANDS

HEAVY = ("torch", "torchrl", "tensordict", "mani_skill", "sapien", "gymnasium", "matplotlib")

_PROBE = """
import json, sys
heavy_names = sys.argv[1].split(",")
from torchrl_wamopd.cli import main
try:
    main(sys.argv[2:])
except SystemExit as stop:
    code = stop.code
else:
    code = None
heavy = [m for m in heavy_names if m in sys.modules]
print(json.dumps({"code": code, "heavy": heavy}))
"""


def _help(*argv: str) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", _PROBE, ",".join(HEAVY), *argv, "--help"],
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_top_level_help_imports_no_torch():
    result = _help()
    assert result == {"code": 0, "heavy": []}


@pytest.mark.parametrize("command", list(COMMANDS))
def test_command_help_imports_no_torch(command):
    result = _help(command)
    assert result == {"code": 0, "heavy": []}, (
        f"wamopd {command} --help imported {result['heavy']}: a module its parser reads "
        "(cli/flags.py, a config module or a package __init__) imports them at module level"
    )


LAZY_PACKAGES = (
    "torchrl_wamopd.baselines",
    "torchrl_wamopd.cli",
    "torchrl_wamopd.compare",
    "torchrl_wamopd.models",
    "torchrl_wamopd.objectives",
    "torchrl_wamopd.trainers",
)


@pytest.mark.parametrize("name", LAZY_PACKAGES)
def test_lazy_package_gives_every_public_name(name):
    package = importlib.import_module(name)
    lazy = package.__dict__["_lazy_names"]
    assert set(lazy) <= set(package.__all__), "a lazily loaded name is missing from __all__"
    for attr in package.__all__:
        assert getattr(package, attr) is not None, attr
        assert attr in dir(package)


def test_exported_name_that_is_also_a_submodule_stays_the_export():
    """``trainers.release`` is the function even after its module was imported."""
    importlib.import_module("torchrl_wamopd.trainers.release")
    from torchrl_wamopd.trainers import release

    assert callable(release) and not isinstance(release, type(sys))
