"""Shared test set-up: headless CPU rendering, small thread counts."""

import os

# Under pytest-xdist (`make test` runs one worker per core) each worker gets one thread:
# two workers x two threads on two cores slowed torch ~10x here (oversubscription).
_THREADS = "1" if os.environ.get("PYTEST_XDIST_WORKER") else "2"
if not os.environ.get("OMP_NUM_THREADS"):
    os.environ["OMP_NUM_THREADS"] = _THREADS

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(int(_THREADS))

# ManiSkill runs a full gc.collect() at every env build, close and scene rebuild; with
# the imports frozen first each one walks only the objects the tests made (as the CLI).
from torchrl_wamopd.utils.gc_freeze import freeze_long_lived  # noqa: E402

freeze_long_lived()


@pytest.fixture
def tmp_out(tmp_path):
    """A fresh output folder."""
    return tmp_path / "out"
